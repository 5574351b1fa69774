"""Drag: PhysicsDrag += drag (1/s); Solve Forces and Velocity applies it."""

from typing import Annotated

from .api import FLOAT, PARTICLE_UPDATE, Float, Lit, Module, ModuleInputs, Piece, Range, ti


class Drag(Module):
    name = "drag"
    stages = frozenset({PARTICLE_UPDATE})
    summary = "linear drag coefficient (1/s)"
    optional_reads = {"Particles.PhysicsDrag": FLOAT}
    writes = {"Particles.PhysicsDrag": FLOAT}

    class Inputs(ModuleInputs):
        drag: Annotated[Float, Range(ge=0)] = Lit(0.0)
        """1/s; velocity loses drag*dt of itself per step"""

    def build(self, ctx) -> Piece:
        drag = ctx.input("drag")
        D = ctx.attr("Particles.PhysicsDrag")

        @ti.func
        def body(i):
            D[i] += drag(i)
        return Piece(body)
