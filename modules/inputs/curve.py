"""{"curve": [[t, v], ...], "of": "Particles.NormalizedAge"}: piecewise linear in `of`,
clamped to the first and last key. Key times and values live in the parameter field
(editable live); the number of keys is compiled in.

In emitter_update (a spawn rate or burst count over time) `of` is "Emitter.Age" (seconds
since the emitter started) or "Emitter.LoopedAge" (since its loop started, after an
emitter_state; its age otherwise), evaluated on the host at the start of the frame (of
each loop's piece of it)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from .._base import FLOAT, HOST_TIMES, VEC3, VEC4, WIDTH
from .._ti import ti
from . import KIND_WORDS, InputKind, fail, finite, flat, literal, vec_from


@dataclass(frozen=True)
class Curve(InputKind):
    keys: tuple  # ((t, v), ...) by increasing t
    of: str

    key = "curve"
    also = ("of",)
    gives = frozenset({FLOAT, VEC3, VEC4})
    summary = "piecewise-linear curve of an attribute (default Particles.NormalizedAge)"

    @classmethod
    def parse(cls, raw: dict, kind: str) -> "Curve":
        keys = raw[cls.key]
        if not isinstance(keys, list) or not keys:
            fail("curve takes a list of [t, value] keys")
        out = []
        for n, k in enumerate(keys):
            if not (isinstance(k, list) and len(k) == 2 and literal(k[0], FLOAT) is not None
                    and literal(k[1], kind) is not None):
                fail(f"curve key {n} must be [t, {KIND_WORDS[kind]}]")
            t, v = float(k[0]), literal(k[1], kind)
            finite([t, *flat(v)])
            out.append((t, v))
        if any(b[0] <= a[0] for a, b in zip(out, out[1:])):
            fail("curve keys must have increasing t")
        of = raw.get("of", "Particles.NormalizedAge")
        if not isinstance(of, str):
            fail("curve 'of' takes an attribute name")
        return cls(tuple(out), of)

    @classmethod
    def schema(cls, kind: str) -> dict:
        return {"type": "object", "properties": {cls.key: {"type": "array", "items": {
            "type": "array", "minItems": 2, "maxItems": 2}}, "of": {"type": "string"}},
            "required": [cls.key], "additionalProperties": False}

    @property
    def on_host(self) -> bool:  # type: ignore[override]
        return self.of in HOST_TIMES

    def host_value(self, user: dict[str, Any], ctx: Any = None) -> Any:
        t = ctx.age if self.of == "Emitter.Age" else ctx.time
        ts, vals = [k for k, _ in self.keys], [v for _, v in self.keys]
        if isinstance(vals[0], tuple):
            return tuple(float(np.interp(t, ts, [v[c] for v in vals])) for c in range(len(vals[0])))
        return float(np.interp(t, ts, vals))

    def reads(self, kind: str, kind_of, known=()) -> tuple[set[str], list[str]]:
        k = kind_of(self.of)
        if k is None:
            return {self.of}, [f"curve of unknown attribute {self.of!r}"]
        if k != FLOAT:
            return {self.of}, [f"curve of {self.of}, a {k}: it needs a float"]
        return {self.of}, []

    def kind_given(self, kind_of) -> str | None:
        return {1: FLOAT, 3: VEC3, 4: VEC4}[len(flat(self.keys[0][1]))]

    def numbers(self) -> list[float]:
        return [x for _, v in self.keys for x in flat(v)]

    def params(self, path: str) -> list[tuple[str, list[float]]]:
        return [(path + ".t", [t for t, _ in self.keys]),
                (path + ".v", [x for _, v in self.keys for x in flat(v)])]

    def compile(self, kind: str, ctx: Any, path: str) -> Callable:
        n, w = len(self.keys), WIDTH[kind]
        times = ctx.param([t for t, _ in self.keys], path + ".t")
        vals = ctx.param([x for _, v in self.keys for x in flat(v)], path + ".v")
        block = ctx.params
        of = ctx.reader(self.of, FLOAT)
        val = [vec_from(block, vals + k * w, w) for k in range(n)]

        @ti.func
        def curve(i):
            t = of(i)
            r = val[0]()
            for s in ti.static(range(1, n)):
                t0, t1 = block.field[times + s - 1], block.field[times + s]
                if t > t0:
                    a = ti.min((t - t0) / ti.max(t1 - t0, 1e-12), 1.0)
                    r = val[s - 1]() + (val[s]() - val[s - 1]()) * a
            return r
        return curve

    def shape(self) -> Any:
        return (self.key, len(self.keys), len(flat(self.keys[0][1])), self.of)
