"""{"event": "Position"}: the payload of the event that spawned the particle.

In particle_spawn of an emitter with `event_handlers`: the value the source particle
sent (Position, Velocity, UniqueID, or an attribute its generate_event carries); a
particle born otherwise (a spawn script) reads the attribute's default. Checked: the
emitter handles events and every handler's event carries the name.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from .._base import FLOAT, INT
from . import InputKind, fail


@dataclass(frozen=True)
class EventRef(InputKind):
    name: str  # "Particles.Position"

    key = "event"
    value_schema = {"type": "string"}
    summary = "the payload of the event that spawned the particle (particle_spawn)"

    @classmethod
    def parse(cls, raw: dict, kind: str) -> "EventRef":
        val = raw[cls.key]
        if not isinstance(val, str) or not val:
            fail("event takes a payload name (Position, Velocity, UniqueID or an attribute)")
        return cls(val if val.startswith("Particles.") else "Particles." + val)

    def reads(self, kind: str, kind_of, known=()) -> tuple[set[str], list[str]]:
        name = "Event." + self.name
        k = kind_of(name)
        if k is None:
            return {name}, []  # the check explains it (no handler, or not carried)
        if k != kind and not (k == INT and kind == FLOAT):
            return {name}, [f"the event's {self.name} is a {k}, this input needs a {kind}"]
        return {name}, []

    def kind_given(self, kind_of) -> str | None:
        return kind_of("Event." + self.name)

    def compile(self, kind: str, ctx: Any, path: str) -> Callable:
        return ctx.event_reader(self.name, kind)
