"""Lifetime Kill (built-in, end of frame when the emitter has Age and Lifetime): a
particle with Age >= Lifetime is removed (Niagara's Particle State "kill when lifetime
has elapsed"). Removal keeps the survivors in UniqueID order (a stable compaction).
"""

from .api import END_OF_FRAME, FLOAT, Module, ModuleInputs, Piece, ti


class LifetimeKill(Module):
    name = "lifetime_kill"
    stages = frozenset({END_OF_FRAME})
    summary = "remove particles whose Age reached their Lifetime"
    builtin = True
    builtin_needs = frozenset({"Particles.Age", "Particles.Lifetime"})
    builtin_at = ((END_OF_FRAME, "last"),)
    reads = {"Particles.Age": FLOAT, "Particles.Lifetime": FLOAT}

    class Inputs(ModuleInputs):
        pass

    def build(self, ctx) -> Piece:
        A, L, kill = ctx.attr("Particles.Age"), ctx.attr("Particles.Lifetime"), ctx.kill

        @ti.func
        def body(i):
            if A[i] >= L[i]:
                kill(i)
        return Piece(body)
