"""Limit Force: caps the accumulated force's magnitude, F *= min(1, max_force / |F|).

Place it after the forces it should limit and before solve_forces_and_velocity.
"""

from typing import Annotated

from .api import PARTICLE_UPDATE, VEC3, Float, Lit, Module, ModuleInputs, Piece, Range, ti


class LimitForce(Module):
    name = "limit_force"
    stages = frozenset({PARTICLE_UPDATE})
    summary = "cap |PhysicsForce| at max_force (the direction is kept)"
    optional_reads = {"Particles.PhysicsForce": VEC3}
    writes = {"Particles.PhysicsForce": VEC3}

    class Inputs(ModuleInputs):
        max_force: Annotated[Float, Range(ge=0)] = Lit(1000.0)
        """kg cm/s^2"""

    def build(self, ctx) -> Piece:
        limit, F = ctx.input("max_force"), ctx.attr("Particles.PhysicsForce")

        @ti.func
        def body(i):
            f, cap = F[i], limit(i)
            n = f.norm()
            if n > cap:
                F[i] = f * (cap / n)
        return Piece(body)
