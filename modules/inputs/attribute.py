"""{"attribute": "Particles.X"}: another attribute's value (an int one reads as a float)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from .._base import FLOAT, INT
from . import InputKind, fail


@dataclass(frozen=True)
class AttrRef(InputKind):
    name: str

    key = "attribute"
    value_schema = {"type": "string"}
    summary = "the value of a particle attribute"

    @classmethod
    def parse(cls, raw: dict, kind: str) -> "AttrRef":
        val = raw[cls.key]
        if not isinstance(val, str) or not val:
            fail("attribute takes a name")
        return cls(val)

    def reads(self, kind: str, kind_of, known=()) -> tuple[set[str], list[str]]:
        k = kind_of(self.name)
        if k is None:
            return {self.name}, [f"unknown attribute {self.name!r}"]
        if k != kind and not (k == INT and kind == FLOAT):
            return {self.name}, [f"{self.name} is a {k}, this input needs a {kind}"]
        return {self.name}, []

    def kind_given(self, kind_of) -> str | None:
        return kind_of(self.name)

    def compile(self, kind: str, ctx: Any, path: str) -> Callable:
        return ctx.reader(self.name, kind)
