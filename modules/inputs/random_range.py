"""{"random_range": [lo, hi]}: uniform per particle in [lo, hi) (each component of a vector).

Each component is its own draw, keyed by the input's place in its module call, so the
numbers do not change when other inputs or modules are added.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from .._base import FLOAT, VEC3, VEC4, WIDTH
from .._ti import ti
from . import KIND_WORDS, InputKind, fail, finite, flat, literal, literal_schema, vec_from


@dataclass(frozen=True)
class RandomRange(InputKind):
    lo: Any
    hi: Any

    key = "random_range"
    gives = frozenset({FLOAT, VEC3, VEC4})
    hint = " (use random_chance for a bool)"
    summary = "uniform per particle in [lo, hi); vectors per component"

    @classmethod
    def parse(cls, raw: dict, kind: str) -> "RandomRange":
        val = raw[cls.key]
        if not (isinstance(val, list) and len(val) == 2):
            fail("random_range takes [lo, hi]")
        lo, hi = literal(val[0], kind), literal(val[1], kind)
        if lo is None or hi is None:
            fail(f"random_range bounds must each be {KIND_WORDS[kind]}")
        finite(flat(lo) + flat(hi))
        return cls(lo, hi)

    @classmethod
    def schema(cls, kind: str) -> dict:
        return {"type": "object", "properties": {cls.key: {
            "type": "array", "items": literal_schema(kind), "minItems": 2, "maxItems": 2}},
            "required": [cls.key], "additionalProperties": False}

    def kind_given(self, kind_of) -> str | None:
        return {1: FLOAT, 3: VEC3, 4: VEC4}[len(flat(self.lo))]

    def numbers(self) -> list[float]:
        return flat(self.lo) + flat(self.hi)

    def params(self, path: str) -> list[tuple[str, list[float]]]:
        return [(path, flat(self.lo) + flat(self.hi))]

    def compile(self, kind: str, ctx: Any, path: str) -> Callable:
        n = WIDTH[kind]
        base = ctx.param(flat(self.lo) + flat(self.hi), path)
        lo, hi = vec_from(ctx.params, base, n), vec_from(ctx.params, base + n, n)
        draws = [ctx.uniform(f"{path}#{k}") for k in range(n)]
        if n == 1:
            u0 = draws[0]

            @ti.func
            def rr1(i):
                return lo() + (hi() - lo()) * u0(i)
            return rr1

        @ti.func
        def rrn(i):
            u = ti.Vector([draws[k](i) for k in ti.static(range(n))], dt=ti.f32)
            return lo() + (hi() - lo()) * u
        return rrn

    def shape(self) -> Any:
        return (self.key, len(flat(self.lo)))
