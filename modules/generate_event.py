"""Generate Event: each particle for which `condition` is true sends an event (Niagara's
Generate Location / Collision / Death Event, as one module with a condition).

An event carries its source's Position, Velocity and UniqueID and the attributes named
in `payload`. Another emitter handles it with `"event_handlers": [{"source": <this
emitter>, "event": <name>, "spawn": K}]`: K newborns per event, whose particle_spawn
inputs read the payload as `{"event": "Position"}`. Events go into a buffer of
`capacity` per frame in the source's particle order (deterministic): a serial scan
gives each firing particle its slot; beyond capacity they are counted as
event_overflow (warned once). Every run of the module in a frame (substeps,
iterations) appends; the buffer empties when the source's frame starts. Conditions:
a collision from PBD outputs (`{"attribute": "Particles.Collided"}`), a location event
`true` (every frame) or `{"random_chance": p}` (a rate), a death about to happen
(`{"expr": "Particles.Age >= Particles.Lifetime"}` in particle_update: the built-in
particle_state has aged it, and the lifetime kill removes it at the end of the frame).
"""

from typing import Annotated

from pydantic import Field

from .api import (
    INT,
    PARTICLE_UPDATE,
    SIMULATION_STAGE,
    VEC3,
    Block,
    Bool,
    Lit,
    Module,
    ModuleInputs,
    Piece,
    Stat,
    ti,
)

CARRIED = {"Particles.Position": VEC3, "Particles.Velocity": VEC3, "Particles.UniqueID": INT}


class GenerateEvent(Module):
    name = "generate_event"
    stages = frozenset({PARTICLE_UPDATE, SIMULATION_STAGE})
    summary = "send an event per particle for which a condition holds (to another emitter)"
    optional_reads = {"Particles.Position": VEC3, "Particles.Velocity": VEC3}
    stats = {"events": Stat(INT, "sum", "events sent this frame", reset="frame"),
             "event_overflow": Stat(INT, "sum", "events beyond the buffer's capacity",
                                    reset="frame",
                                    loss="events beyond the event buffer's capacity were dropped")}

    class Inputs(ModuleInputs):
        event: str
        """the event's name (handlers name this emitter and it)"""
        condition: Bool = Lit(True)
        """true: the particle sends an event this run"""
        capacity: Annotated[int, Field(ge=1, le=2**24)] = 4096
        """most events a frame; the rest are counted as event_overflow"""
        payload: list[str] = []
        """attributes carried beyond Position, Velocity and UniqueID"""

    sees_every_attribute = True  # the payload's, whatever their kinds

    def infer_writes(self, kind_of) -> list[tuple[tuple, str]]:
        """(It writes nothing.) The payload names attributes written before it."""
        return [(("payload", k), f"no attribute {n} before this call to carry")
                for k, n in enumerate(self.inputs.payload) if kind_of(n) is None]

    def events(self) -> dict[str, tuple[int, tuple[str, ...]]]:
        return {self.inputs.event: (self.inputs.capacity,
                                    (*CARRIED, *(n for n in self.inputs.payload
                                                 if n not in CARRIED)))}

    def build(self, ctx) -> Piece:
        buf = ctx.event_buffer(self.inputs.event)
        cond = ctx.input("condition")
        sends, slot, alive = ctx.scratch(INT), ctx.scratch(INT), ctx.alive
        events, overflow = ctx.stat("events"), ctx.stat("event_overflow")
        names = list(buf.fields)
        readers = [ctx.reader(n) for n in names]
        outs = [buf.fields[n] for n in names]
        cap = buf.capacity

        @ti.func
        def body(i):
            sends[i] = ti.select(cond(i), 1, 0)

        @ti.func
        def scan(_):  # one thread, in particle order: deterministic slots
            k = buf.count[None]
            for i in range(alive[None]):
                slot[i] = -1
                if sends[i] != 0:
                    if k < cap:
                        slot[i] = k
                        k += 1
                    else:
                        overflow[None] += 1
                sends[i] = 0
            events[None] += k - buf.count[None]
            buf.count[None] = k

        @ti.func
        def scatter(i):
            s = slot[i]
            if s >= 0:
                for r in ti.static(range(len(names))):
                    outs[r][s] = readers[r](i)

        return Piece(body, post=[Block(scan, 1), Block(scatter)])
