"""Taichi, loaded on first use, so that the authoring side (load, validate, schema,
`takifx modules`) never pays Taichi's import.

`ti` stands for the `taichi` package: every attribute access goes to the real one, so
`ti.static`, `ti.Vector` and the rest resolve as Taichi expects inside kernels. A
module-level helper is decorated `@func` (a `ti.func` applied on first use);
`ti.func` closures made inside `build` need nothing special.
"""

from __future__ import annotations

import functools
from typing import Any, Callable


class _Taichi:
    """The taichi package, imported on first attribute access."""

    def __getattr__(self, name: str) -> Any:
        import taichi

        return getattr(taichi, name)

    def __repr__(self) -> str:
        return "<taichi, loaded on first use>"


ti: Any = _Taichi()


class func:
    """`@ti.func`, applied the first time a kernel calls it (defining one imports nothing)."""

    _is_taichi_function = True  # what Taichi's AST transformer looks for

    def __init__(self, fn: Callable):
        self._fn, self._real = fn, None
        functools.update_wrapper(self, fn)

    def _get(self) -> Callable:
        if self._real is None:
            self._real = ti.func(self._fn)
        return self._real

    def __call__(self, *args, **kwargs):
        return self._get()(*args, **kwargs)

    @property
    def func(self):  # Taichi reads `f.func` of the function it just called
        return self._get().func


def constant(kind: str, value: Any) -> Callable:
    """A ti.func(i) returning a compile-time constant of `kind` (defaults, absent reads)."""
    if kind in ("vec3", "vec4"):
        vals = tuple(float(x) for x in value)

        @ti.func
        def vec(i):
            return ti.Vector(vals, dt=ti.f32)
        return vec
    v = int(value) if kind in ("int", "bool") else float(value)

    @ti.func
    def scalar(i):
        return v
    return scalar


_EXP = 0x7F800000


@func
def nonfinite(x):
    """True for NaN or +-inf. Tests the exponent bits, which fast-math cannot fold away."""
    return (ti.bit_cast(ti.cast(x, ti.f32), ti.u32) & ti.u32(_EXP)) == ti.u32(_EXP)


@func
def nonfinite_vec(v):
    """nonfinite of any component, inlined here (not a call per component: Taichi's front
    end transforms a function again for each call, ~0.3 ms each)."""
    b = False
    for k in ti.static(range(v.n)):
        b = b | ((ti.bit_cast(ti.cast(v[k], ti.f32), ti.u32) & ti.u32(_EXP)) == ti.u32(_EXP))
    return b
