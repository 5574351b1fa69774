"""Particle Defaults (built-in, first in particle_spawn): a newborn's attributes start at
their defaults (Niagara's table; 0 for custom ones) and it gets its UniqueID — the next
of the emitter's monotonic counter, never reused. The spawn stack then sets what it
sets. takifx inserts it; `explain` and the viewer's module graph show it.
"""

from .api import INT, PARTICLE_SPAWN, Module, ModuleInputs, Piece, constant, default_of, ti


class ParticleDefaults(Module):
    name = "particle_defaults"
    stages = frozenset({PARTICLE_SPAWN})
    summary = "a newborn's attributes at their defaults; its UniqueID"
    builtin = True
    builtin_at = ((PARTICLE_SPAWN, "first"),)
    writes = {"Particles.UniqueID": INT}
    sees_every_attribute = True

    class Inputs(ModuleInputs):
        pass

    def build(self, ctx) -> Piece:
        uid, newborn_id = ctx.attr("Particles.UniqueID"), ctx.newborn_id
        sets = [(ctx.attr(n), constant(k, default_of(n, k))) for n, k in ctx.attributes.items()
                if n != "Particles.UniqueID"]

        @ti.func
        def body(i):
            uid[i] = newborn_id(i)
            for s in ti.static(range(len(sets))):
                sets[s][0][i] = sets[s][1](i)
        return Piece(body)
