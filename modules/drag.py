"""Drag: PhysicsDrag += drag (1/s); Solve Forces and Velocity applies it."""

import taichi as ti

from ._base import FLOAT, PARTICLE_UPDATE, Module, ModuleInputs, Piece
from ._inputs import Float, Lit


class Drag(Module):
    name = "drag"
    stages = frozenset({PARTICLE_UPDATE})
    summary = "linear drag coefficient (1/s)"
    optional_reads = {"Particles.PhysicsDrag": FLOAT}
    writes = {"Particles.PhysicsDrag": FLOAT}

    class Inputs(ModuleInputs):
        drag: Float = Lit(0.0)
        """1/s; velocity loses drag*dt of itself per step"""

    def build(self, ctx) -> Piece:
        drag = ctx.input("drag")
        D = ctx.attr("Particles.PhysicsDrag")

        @ti.func
        def body(i):
            D[i] += drag(i)
        return Piece(body)
