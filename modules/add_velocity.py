"""Add Velocity: Velocity += velocity (in spawn: the initial velocity)."""

from .api import PARTICLE_SPAWN, PARTICLE_UPDATE, VEC3, Lit, Module, ModuleInputs, Piece, Vec3, ti


class AddVelocity(Module):
    name = "add_velocity"
    stages = frozenset({PARTICLE_SPAWN, PARTICLE_UPDATE})
    summary = "add to Velocity (use random_cone for a spray)"
    optional_reads = {"Particles.Velocity": VEC3}
    writes = {"Particles.Velocity": VEC3}

    class Inputs(ModuleInputs):
        velocity: Vec3 = Lit((0.0, 0.0, 0.0))
        """cm/s"""

    def build(self, ctx) -> Piece:
        vel = ctx.input("velocity")
        V = ctx.attr("Particles.Velocity")

        @ti.func
        def body(i):
            V[i] += vel(i)
        return Piece(body)
