"""Cone Location: Position uniform in a solid cone with its apex at `apex`, opening along
+z to a base of `radius` at `height` (or on its side surface): the depth below the apex
is height * u^(1/3) in the volume (area grows as depth²; sqrt(u) on the surface), the
distance from the axis radius * depth / height * sqrt(v) (1 on the surface), angle 2 pi w."""

import math
from typing import Annotated

from .api import PARTICLE_SPAWN, VEC3, Bool, Float, Lit, Module, ModuleInputs, Piece, Range, Vec3, ti


class ConeLocation(Module):
    name = "cone_location"
    stages = frozenset({PARTICLE_SPAWN})
    summary = "Position uniform in a z-axis cone (volume or side surface)"
    writes = {"Particles.Position": VEC3}

    class Inputs(ModuleInputs):
        radius: Annotated[Float, Range(ge=0)] = Lit(50.0)
        """radius of the base, cm"""
        height: Annotated[Float, Range(ge=0)] = Lit(100.0)
        """apex to base, along +z, cm"""
        apex: Vec3 = Lit((0.0, 0.0, 0.0))
        """the tip, cm"""
        surface_only: Bool = Lit(False)
        """place on the side surface instead of in the volume"""

    def bounds(self):
        a, r, h = self.literal("apex"), self.literal("radius"), self.literal("height")
        return None if None in (a, r, h) else (
            (a[0] - r, a[1] - r, a[2]), (a[0] + r, a[1] + r, a[2] + h))

    def build(self, ctx) -> Piece:
        radius, height = ctx.input("radius"), ctx.input("height")
        apex, surface = ctx.input("apex"), ctx.input("surface_only")
        u0, u1, u2 = (ctx.uniform(ctx.next_draw()) for _ in range(3))
        P = ctx.attr("Particles.Position")

        @ti.func
        def body(i):
            t = ti.pow(u0(i), 1.0 / 3.0)  # depth / height
            s = 1.0
            if surface(i):
                t = ti.sqrt(u0(i))
            else:
                s = ti.sqrt(u1(i))
            r = radius(i) * t * s
            phi = 2.0 * math.pi * u2(i)
            P[i] = apex(i) + ti.Vector([r * ti.cos(phi), r * ti.sin(phi), t * height(i)],
                                       dt=ti.f32)
        return Piece(body)
