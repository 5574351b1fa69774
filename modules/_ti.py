"""Taichi, loaded on first use, so that the authoring side (load, validate, schema,
`takifx modules`) never pays Taichi's import.

`ti` stands for the `taichi` package: every attribute access goes to the real one, so
`ti.static`, `ti.Vector` and the rest resolve as Taichi expects inside kernels. A
module-level helper is decorated `@func` (a `ti.func` applied on first use);
`ti.func` closures made inside `build` need nothing special. A small helper without
Taichi control flow, called many times a kernel, is `traced` instead (plain Python the
front end runs as it is; docs/NOTES.md).
"""

from __future__ import annotations

import functools
import types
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
    """A kernel-side function (i) returning a compile-time constant of `kind` (defaults,
    absent reads); `traced`."""
    if kind in ("vec3", "vec4"):
        vals = tuple(float(x) for x in value)

        return traced(lambda i: vector(vals, ti.f32))
    v = int(value) if kind in ("int", "bool") else float(value)
    return traced(lambda i: v)


class traced:
    """A kernel-side helper written as plain Python, which the front end calls as it is
    (tracing the operations it builds), where a `ti.func` is parsed and transformed
    again at every call (~0.15 ms even for a one-line body; a kernel reads hundreds of
    parameters). Only for helpers without Taichi control flow (no `if`/`for` on values
    of the kernel), building their values with `element` and `vector`, not `[]` and
    `ti.Vector` (the front end's rewrites of those do not reach plain Python)."""

    _is_taichi_function = True  # the front end then calls it without a warning
    func = types.SimpleNamespace(has_print=False)  # and reads this of it (build_Call)

    def __init__(self, fn: Callable):
        self._fn = fn
        functools.update_wrapper(self, fn)

    def __call__(self, *args, **kwargs):
        return self._fn(*args, **kwargs)


def element(field: Any, *index: Any) -> Any:
    """`field[index]` in a `traced` helper, as the front end subscripts it."""
    from taichi.lang import impl

    return impl.subscript(None, field, *index)


def vector(values: Any, dt: Any = None) -> Any:
    """`ti.Vector(values, dt)` in a `traced` helper, as the front end builds it."""
    from taichi.lang import matrix

    return matrix.make_matrix(values, dt)


_EXP = 0x7F800000


def _u32(value: int) -> Any:
    """`ti.u32(value)` of a constant, as the front end makes it."""
    from taichi.lang import expr

    return expr.Expr(value, dtype=ti.u32)


@traced
def nonfinite(x):
    """True for NaN or +-inf. Tests the exponent bits, which fast-math cannot fold away."""
    from taichi.lang import impl

    x = impl.expr_init_func(x)  # the argument's copy, as a ti.func's
    return (ti.bit_cast(ti.cast(x, ti.f32), ti.u32) & _u32(_EXP)) == _u32(_EXP)


@traced
def nonfinite_vec(v):
    """nonfinite of any component (a guard tests every float attribute: ~1 ms a vector
    as a ti.func)."""
    from taichi.lang import impl

    v = impl.expr_init_func(v)
    b = False
    for k in range(v.n):
        b = b | nonfinite(element(v, k))
    return b
