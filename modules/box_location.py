"""Box Location: uniform in an axis-aligned box of `size` about `center`."""

from typing import Annotated

from .api import PARTICLE_SPAWN, VEC3, Lit, Module, ModuleInputs, Piece, Range, Vec3, ti


class BoxLocation(Module):
    name = "box_location"
    stages = frozenset({PARTICLE_SPAWN})
    summary = "Position uniform in a box"
    writes = {"Particles.Position": VEC3}

    class Inputs(ModuleInputs):
        size: Annotated[Vec3, Range(ge=0)] = Lit((100.0, 100.0, 100.0))
        """edge lengths, cm"""
        center: Vec3 = Lit((0.0, 0.0, 0.0))
        """cm"""

    def bounds(self):
        c, s = self.literal("center"), self.literal("size")
        return None if c is None or s is None else (
            tuple(x - h / 2 for x, h in zip(c, s)), tuple(x + h / 2 for x, h in zip(c, s)))

    def build(self, ctx) -> Piece:
        size, center = ctx.input("size"), ctx.input("center")
        u = [ctx.uniform(ctx.next_draw()) for _ in range(3)]
        P = ctx.attr("Particles.Position")

        @ti.func
        def body(i):
            r = ti.Vector([u[k](i) for k in ti.static(range(3))], dt=ti.f32) - 0.5
            P[i] = center(i) + r * size(i)
        return Piece(body)
