"""The literal: a number, bool, [x, y, z] or [r, g, b, a] written in place.

Its numbers live in the emitter's parameter field, so editing one needs no recompile.
A 3-vector given for a 4-vector input (a colour) gets alpha 1.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from .._base import BOOL
from . import KIND_WORDS, InputKind, fail, finite, flat, kinds_for, literal, param_reader, show


@dataclass(frozen=True)
class Lit(InputKind):
    value: Any  # float, int, bool, or tuple of floats

    key = None  # selected by a value that is not an object
    on_host = True
    summary = "a number, bool, [x, y, z] or [r, g, b, a]"

    @classmethod
    def parse_value(cls, raw: Any, kind: str) -> "Lit":
        value = literal(raw, kind)
        if value is None:
            keys = ", ".join("{" + c.key + ": ...}" for c in kinds_for(kind))
            fail(f"expected {KIND_WORDS[kind]} or a dynamic input ({keys}), got {show(raw)}")
        if kind != BOOL:
            finite(flat(value))
        return cls(value)

    def kind_given(self, kind_of) -> str | None:
        v = self.value
        if isinstance(v, bool):
            return BOOL
        if isinstance(v, (int, float)):
            return "float"
        return "vec3" if len(v) == 3 else "vec4"

    def numbers(self) -> list[float]:
        return [] if isinstance(self.value, bool) else flat(self.value)

    def params(self, path: str) -> list[tuple[str, list[float]]]:
        return [(path, flat(self.value))]

    def compile(self, kind: str, ctx: Any, path: str) -> Callable:
        return param_reader(ctx.params, ctx.param(flat(self.value), path), kind)

    def host_value(self, user: dict[str, Any], ctx: Any = None) -> Any:
        return self.value

    def shape(self) -> Any:
        return ("literal", len(flat(self.value)))
