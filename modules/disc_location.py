"""Disc Location: Position uniform by area on a disc (or ring, with inner_radius) in the
plane z = center.z: r = sqrt(inner^2 + u (radius^2 - inner^2)), angle 2 pi v."""

import math
from typing import Annotated

from .api import PARTICLE_SPAWN, VEC3, Float, Lit, Module, ModuleInputs, Piece, Range, Vec3, ti


class DiscLocation(Module):
    name = "disc_location"
    stages = frozenset({PARTICLE_SPAWN})
    summary = "Position uniform on a horizontal disc or ring"
    writes = {"Particles.Position": VEC3}

    class Inputs(ModuleInputs):
        radius: Annotated[Float, Range(ge=0)] = Lit(50.0)
        """outer radius, cm"""
        inner_radius: Annotated[Float, Range(ge=0)] = Lit(0.0)
        """a ring's inner radius, cm (at most radius)"""
        center: Vec3 = Lit((0.0, 0.0, 0.0))
        """cm"""

    def bounds(self):
        c, r = self.literal("center"), self.literal("radius")
        return None if c is None or r is None else (
            (c[0] - r, c[1] - r, c[2]), (c[0] + r, c[1] + r, c[2]))

    def build(self, ctx) -> Piece:
        radius, inner, center = ctx.input("radius"), ctx.input("inner_radius"), ctx.input("center")
        u0, u1 = (ctx.uniform(ctx.next_draw()) for _ in range(2))
        P = ctx.attr("Particles.Position")

        @ti.func
        def body(i):
            ro, ri = radius(i), ti.min(inner(i), radius(i))
            r = ti.sqrt(ri * ri + u0(i) * (ro * ro - ri * ri))
            phi = 2.0 * math.pi * u1(i)
            P[i] = center(i) + ti.Vector([r * ti.cos(phi), r * ti.sin(phi), 0.0], dt=ti.f32)
        return Piece(body)
