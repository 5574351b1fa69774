"""Particle State (built-in, first in particle_update when the emitter has Age and
Lifetime), as Niagara's module: Age += dt, NormalizedAge = Age / Lifetime. Particles
whose Age reaches their Lifetime die at the end of the frame (`lifetime_kill`).
"""

from .api import FLOAT, PARTICLE_UPDATE, Module, ModuleInputs, Piece, ti


class ParticleState(Module):
    name = "particle_state"
    stages = frozenset({PARTICLE_UPDATE})
    summary = "Age += dt, NormalizedAge = Age / Lifetime"
    builtin = True
    builtin_needs = frozenset({"Particles.Age", "Particles.Lifetime"})
    builtin_at = ((PARTICLE_UPDATE, "first"),)
    reads = {"Particles.Age": FLOAT, "Particles.Lifetime": FLOAT}
    writes = {"Particles.Age": FLOAT, "Particles.NormalizedAge": FLOAT}

    class Inputs(ModuleInputs):
        pass

    def build(self, ctx) -> Piece:
        A, L, N = (ctx.attr(n) for n in ("Particles.Age", "Particles.Lifetime",
                                          "Particles.NormalizedAge"))
        dt = ctx.reader("Engine.DeltaTime")

        @ti.func
        def body(i):
            A[i] += dt(i)
            N[i] = A[i] / ti.max(L[i], 1e-30)
        return Piece(body)
