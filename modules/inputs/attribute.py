"""{"attribute": "Particles.X"}: another attribute's value (an int one reads as a float).

`{"attribute": "Leaders.Particles.Position"}` reads emitter Leaders' attribute (Niagara's
Particle Attribute Reader): by default the particle with the reader's own index;
with `"by": "unique_id"` the one whose UniqueID equals the reader's `of` attribute
(default Particles.UniqueID; an int, or a float holding one exactly), found by binary
search (an emitter's particles are in UniqueID order). A particle that is not there
(index past the other's count, or no such UniqueID) reads the attribute's default.
The value is the other emitter's as it is when the reader's kernel runs (README,
"Emitters that interact").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from .._base import FLOAT, INT, split_foreign
from . import InputKind, fail

BY = ("index", "unique_id")


@dataclass(frozen=True)
class AttrRef(InputKind):
    name: str
    by: str = "index"
    of: str = "Particles.UniqueID"

    key = "attribute"
    also = ("by", "of")
    value_schema = {"type": "string"}
    summary = ("the value of a particle attribute, or of another emitter's ('Leaders.Particles.X'; "
               "by: index or unique_id, of: the int attribute holding the UniqueID)")

    @classmethod
    def schema(cls, kind: str) -> dict:
        out = super().schema(kind)
        out["properties"].update(by={"enum": list(BY)}, of={"type": "string"})
        return out

    @classmethod
    def parse(cls, raw: dict, kind: str) -> "AttrRef":
        val = raw[cls.key]
        if not isinstance(val, str) or not val:
            fail("attribute takes a name")
        foreign = split_foreign(val) is not None
        by, of = raw.get("by", "index"), raw.get("of", "Particles.UniqueID")
        if ("by" in raw or "of" in raw) and not foreign:
            fail("by and of pick a particle of another emitter ('Emitter.Particles.X')")
        if by not in BY:
            fail(f"by is one of {', '.join(BY)}; got {by!r}")
        if "of" in raw and by != "unique_id":
            fail('of names the UniqueID to look up: it goes with "by": "unique_id"')
        if not isinstance(of, str) or not of.startswith("Particles."):
            fail(f"of names an int attribute of this emitter (Particles.X); got {of!r}")
        return cls(val, by, of)

    def reads(self, kind: str, kind_of, known=()) -> tuple[set[str], list[str]]:
        names = {self.name} | ({self.of} if self.by == "unique_id" else set())
        k = kind_of(self.name)
        if k is None:
            return names, [f"unknown attribute {self.name!r}"]
        if k != kind and not (k == INT and kind == FLOAT):
            return names, [f"{self.name} is a {k}, this input needs a {kind}"]
        if self.by == "unique_id" and kind_of(self.of) not in (None, INT, FLOAT):
            return names, [f"of: {self.of} is a {kind_of(self.of)}; a UniqueID is a number"]
        return names, []

    def kind_given(self, kind_of) -> str | None:
        return kind_of(self.name)

    def compile(self, kind: str, ctx: Any, path: str) -> Callable:
        if split_foreign(self.name) is None:
            return ctx.reader(self.name, kind)
        key = ctx.reader(self.of) if self.by == "unique_id" else None
        return ctx.foreign_reader(self.name, kind, key)
