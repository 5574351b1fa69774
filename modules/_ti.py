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


SCALAR_CHUNK = 256  # 0-d fields (scalar()) per chunk field


class ScalarSlot:
    """A 0-d field as slot `index` of a 1-D chunk field (`scalar`): `s[None]` in a kernel
    is `chunk[index]` (read, written, atomics), and in Python scope reads and writes it.
    Taichi compiles a host accessor kernel for each field read or written from Python,
    once per program (~2.5 ms each, from the offline cache): 0-d fields of their own
    made ~15-20 of them a Simulation (pbd_basic: 54 ms of its ~320 ms build and first
    frames); in chunks, one reader and one writer a dtype."""

    shape = ()

    def __init__(self, chunk, index: int):
        self.chunk, self.index, self.dtype = chunk, index, chunk.dtype

    def __getitem__(self, key):
        from taichi.lang import impl

        if impl.inside_kernel():
            return impl.subscript(None, self.chunk, self.index)
        return self.chunk[self.index]

    def __setitem__(self, key, value) -> None:
        self.chunk[self.index] = value

    def fill(self, value) -> None:
        self.chunk[self.index] = value

    def to_numpy(self):
        import numpy as np

        return np.array(self.chunk[self.index])


def scalar(dtype) -> ScalarSlot:
    """A 0-d field of `dtype` (zero), as a slot of this program's chunk field of it; a
    chunk is made where the last is full, as any field is (deterministic: a new
    program hands out the same slots in the same order, so kernels hit the offline
    cache). Slots are not given back: a program's rebuilds leak a few dozen each."""
    from taichi.lang import impl

    rt = impl.get_runtime()  # a new one for each program (ti.init, ti.reset)
    chunks = rt.__dict__.setdefault("_takifx_scalars", {})
    chunk, used = chunks.get(str(dtype), (None, SCALAR_CHUNK))
    if used == SCALAR_CHUNK:
        chunk, used = ti.field(dtype, SCALAR_CHUNK), 0
    chunks[str(dtype)] = (chunk, used + 1)
    return ScalarSlot(chunk, used)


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
