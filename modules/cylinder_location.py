"""Cylinder Location: Position uniform in a z-axis cylinder (or on its side surface)
of `radius` and `height` about `center`: r = radius * sqrt(u) (uniform by area),
angle 2 pi v, z = (w - 1/2) * height."""

import math
from typing import Annotated

from .api import PARTICLE_SPAWN, VEC3, Bool, Float, Lit, Module, ModuleInputs, Piece, Range, Vec3, ti


class CylinderLocation(Module):
    name = "cylinder_location"
    stages = frozenset({PARTICLE_SPAWN})
    summary = "Position uniform in a z-axis cylinder (volume or side surface)"
    writes = {"Particles.Position": VEC3}

    class Inputs(ModuleInputs):
        radius: Annotated[Float, Range(ge=0)] = Lit(50.0)
        """cm"""
        height: Annotated[Float, Range(ge=0)] = Lit(100.0)
        """along z, cm"""
        center: Vec3 = Lit((0.0, 0.0, 0.0))
        """centre of the cylinder, cm"""
        surface_only: Bool = Lit(False)
        """place on the side surface (r = radius) instead of in the volume"""

    def bounds(self):
        c, r, h = self.literal("center"), self.literal("radius"), self.literal("height")
        return None if None in (c, r, h) else (
            (c[0] - r, c[1] - r, c[2] - h / 2), (c[0] + r, c[1] + r, c[2] + h / 2))

    def build(self, ctx) -> Piece:
        radius, height = ctx.input("radius"), ctx.input("height")
        center, surface = ctx.input("center"), ctx.input("surface_only")
        u0, u1, u2 = (ctx.uniform(ctx.next_draw()) for _ in range(3))
        P = ctx.attr("Particles.Position")

        @ti.func
        def body(i):
            r = radius(i)
            if not surface(i):
                r *= ti.sqrt(u0(i))
            phi = 2.0 * math.pi * u1(i)
            P[i] = center(i) + ti.Vector([r * ti.cos(phi), r * ti.sin(phi),
                                          (u2(i) - 0.5) * height(i)], dt=ti.f32)
        return Piece(body)
