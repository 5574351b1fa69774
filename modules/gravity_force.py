"""Gravity Force: PhysicsForce += gravity * Mass (an acceleration, cm/s^2)."""

from .api import FLOAT, PARTICLE_UPDATE, VEC3, Lit, Module, ModuleInputs, Piece, Vec3, ti


class GravityForce(Module):
    name = "gravity_force"
    stages = frozenset({PARTICLE_UPDATE})
    summary = "constant acceleration (cm/s^2) as a force"
    optional_reads = {"Particles.Mass": FLOAT, "Particles.PhysicsForce": VEC3}
    writes = {"Particles.PhysicsForce": VEC3}

    class Inputs(ModuleInputs):
        gravity: Vec3 = Lit((0.0, 0.0, -980.0))
        """acceleration, cm/s^2"""

    def build(self, ctx) -> Piece:
        g = ctx.input("gravity")
        F, mass = ctx.attr("Particles.PhysicsForce"), ctx.reader("Particles.Mass")

        @ti.func
        def body(i):
            F[i] += g(i) * mass(i)
        return Piece(body)
