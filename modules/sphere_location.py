"""Sphere Location: uniform in a ball (or on its surface) of `radius` about `center`."""

import math
from typing import Annotated

from .api import PARTICLE_SPAWN, VEC3, Bool, Float, Lit, Module, ModuleInputs, Piece, Range, Vec3, ti


class SphereLocation(Module):
    name = "sphere_location"
    stages = frozenset({PARTICLE_SPAWN})
    summary = "Position uniform in a sphere (volume or surface)"
    writes = {"Particles.Position": VEC3}

    class Inputs(ModuleInputs):
        radius: Annotated[Float, Range(ge=0)] = Lit(50.0)
        """cm"""
        center: Vec3 = Lit((0.0, 0.0, 0.0))
        """cm"""
        surface_only: Bool = Lit(False)
        """place on the surface instead of in the volume"""

    def bounds(self):
        c, r = self.literal("center"), self.literal("radius")
        return None if c is None or r is None else (
            tuple(x - r for x in c), tuple(x + r for x in c))

    def build(self, ctx) -> Piece:
        radius, center, surface = ctx.input("radius"), ctx.input("center"), ctx.input("surface_only")
        u0, u1, u2 = (ctx.uniform(ctx.next_draw()) for _ in range(3))
        P = ctx.attr("Particles.Position")

        @ti.func
        def body(i):
            # Archimedes: z uniform in [-1, 1] and an angle give a uniform direction.
            z = 1.0 - 2.0 * u0(i)
            phi = 2.0 * math.pi * u1(i)
            s = ti.sqrt(ti.max(1.0 - z * z, 0.0))
            d = ti.Vector([s * ti.cos(phi), s * ti.sin(phi), z], dt=ti.f32)
            r = radius(i)
            if not surface(i):
                r *= ti.pow(u2(i), 1.0 / 3.0)
            P[i] = center(i) + r * d
        return Piece(body)
