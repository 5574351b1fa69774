"""Linear Force: a constant force on every particle, PhysicsForce += force."""

from .api import PARTICLE_UPDATE, VEC3, Lit, Module, ModuleInputs, Piece, Vec3, ti


class LinearForce(Module):
    name = "linear_force"
    stages = frozenset({PARTICLE_UPDATE})
    summary = "a constant force (kg cm/s^2), whatever the mass"
    optional_reads = {"Particles.PhysicsForce": VEC3}
    writes = {"Particles.PhysicsForce": VEC3}

    class Inputs(ModuleInputs):
        force: Vec3 = Lit((0.0, 0.0, 0.0))
        """kg cm/s^2 (gravity_force is the mass-scaled one)"""

    def build(self, ctx) -> Piece:
        force, F = ctx.input("force"), ctx.attr("Particles.PhysicsForce")

        @ti.func
        def body(i):
            F[i] += force(i)
        return Piece(body)
