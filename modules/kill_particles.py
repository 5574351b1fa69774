"""Kill Particles: removes each particle for which `kill` is true (any bool input: an
expression, an attribute, random_chance …). Counted as `killed` (its cause) and in the
emitter's `died`; the particle goes at the end of the frame, later modules of this
stage and later stages no longer see it."""

from .api import PARTICLE_UPDATE, SIMULATION_STAGE, Bool, Lit, Module, ModuleInputs, Piece, Stat, ti


class KillParticles(Module):
    name = "kill_particles"
    stages = frozenset({PARTICLE_UPDATE, SIMULATION_STAGE})
    summary = "remove the particles for which a bool input is true"
    stats = {"killed": Stat(doc="particles this module removed", reset="frame")}

    class Inputs(ModuleInputs):
        kill: Bool = Lit(False)
        """true: the particle is removed (e.g. {"expr": "Particles.Position.z < -100"})"""

    def build(self, ctx) -> Piece:
        kill, remove, killed = ctx.input("kill"), ctx.kill, ctx.stat("killed")

        @ti.func
        def body(i):
            if kill(i):
                remove(i)
                ti.atomic_add(killed[None], 1)
        return Piece(body)
