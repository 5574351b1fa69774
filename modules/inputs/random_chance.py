"""{"random_chance": p}: a bool per particle, true with probability p."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from .._base import BOOL
from .._ti import ti
from . import InputKind, fail, vec_from


@dataclass(frozen=True)
class RandomChance(InputKind):
    p: float

    key = "random_chance"
    gives = frozenset({BOOL})
    value_schema = {"type": "number", "minimum": 0, "maximum": 1}
    summary = "true with probability p, per particle"

    @classmethod
    def parse(cls, raw: dict, kind: str) -> "RandomChance":
        val = raw[cls.key]
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not 0 <= val <= 1:
            fail("random_chance takes a probability between 0 and 1")
        return cls(float(val))

    def kind_given(self, kind_of) -> str | None:
        return BOOL

    def params(self, path: str) -> list[tuple[str, list[float]]]:
        return [(path, [self.p])]

    def compile(self, kind: str, ctx: Any, path: str) -> Callable:
        p = vec_from(ctx.params, ctx.param([self.p], path), 1)
        u = ctx.uniform(f"{path}#0")

        @ti.func
        def chance(i):
            return u(i) < p()
        return chance

    def shape(self) -> Any:
        return (self.key,)
