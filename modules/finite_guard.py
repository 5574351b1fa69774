"""Finite Guard (built-in): a particle with a NaN or infinite float attribute among those
its stage wrote is removed and counted in `nan_count` (warned once), before any
neighbour reads it. takifx puts one after particle_spawn, one after particle_update and
one at the end of the frame for what the simulation stages wrote, so every attribute
is checked once after it changes.
"""

from .api import (
    END_OF_FRAME,
    FLOAT,
    INT,
    PARTICLE_SPAWN,
    PARTICLE_UPDATE,
    VEC3,
    VEC4,
    Module,
    ModuleInputs,
    Piece,
    Stat,
    nonfinite,
    nonfinite_vec,
    ti,
)


class FiniteGuard(Module):
    name = "finite_guard"
    stages = frozenset({PARTICLE_SPAWN, PARTICLE_UPDATE, END_OF_FRAME})
    summary = "remove and count particles with NaN/inf attributes"
    builtin = True
    builtin_at = ((PARTICLE_SPAWN, "last"), (PARTICLE_UPDATE, "last"), (END_OF_FRAME, "first"))
    sees_every_attribute = True
    stats = {"nan_count": Stat(INT, "sum", "particles killed for a NaN/inf attribute",
                               loss="particles became NaN/inf and were killed", reset="frame")}

    class Inputs(ModuleInputs):
        attributes: list[str] = []
        """the attributes to check (what the stage before it writes)"""

    def read_set(self) -> dict[str, str]:
        return {}

    @classmethod
    def builtin_inputs(cls, stage, covered, written):
        return {"attributes": list(dict.fromkeys(a for m in covered for a in m.write_set()))}

    def build(self, ctx) -> Piece:
        names = [n for n in self.inputs.attributes if ctx.has(n)]
        vecs = [ctx.attr(n) for n in names if ctx.kind_of(n) in (VEC3, VEC4)]
        scalars = [ctx.attr(n) for n in names if ctx.kind_of(n) == FLOAT]
        count, kill = ctx.stat("nan_count"), ctx.kill

        @ti.func
        def body(i):
            bad = False
            for s in ti.static(range(len(vecs))):
                bad = bad | nonfinite_vec(vecs[s][i])
            for s in ti.static(range(len(scalars))):
                bad = bad | nonfinite(scalars[s][i])
            if bad:
                kill(i)
                ti.atomic_add(count[None], 1)
        return Piece(body)
