"""Counter-based random numbers: a hash of (seed, UniqueID, module slot, draw, frame).

No state, no `ti.random`: a particle's draws depend only on who it is and what asks,
so results are bitwise identical across runs and thread counts. The hash is
Wellons' `lowbias32` applied as a chain; `np_uniform` is the numpy twin for tests.
"""

from __future__ import annotations

import numpy as np
import taichi as ti

_M1 = 0x7FEB352D
_M2 = 0x846CA68B
_INV24 = 1.0 / 16777216.0


@ti.func
def lowbias32(x):
    x = ti.cast(x, ti.u32)
    x ^= x >> ti.u32(16)
    x *= ti.u32(_M1)
    x ^= x >> ti.u32(15)
    x *= ti.u32(_M2)
    x ^= x >> ti.u32(16)
    return x


@ti.func
def hash5(seed, uid, slot, draw, frame):
    h = lowbias32(ti.cast(frame, ti.u32))
    h = lowbias32(h ^ (ti.cast(slot, ti.u32) * ti.u32(0x10001) + ti.cast(draw, ti.u32)))
    h = lowbias32(h ^ ti.cast(uid, ti.u32))
    return lowbias32(h ^ ti.cast(seed, ti.u32))


@ti.func
def uniform(seed, uid, slot, draw, frame):
    """A float in [0, 1) with 24 random bits."""
    return ti.cast(hash5(seed, uid, slot, draw, frame) >> ti.u32(8), ti.f32) * _INV24


def _np_lowbias32(x: np.ndarray) -> np.ndarray:
    x = x.astype(np.uint32)
    with np.errstate(over="ignore"):
        x ^= x >> np.uint32(16)
        x *= np.uint32(_M1)
        x ^= x >> np.uint32(15)
        x *= np.uint32(_M2)
        x ^= x >> np.uint32(16)
    return x


def np_uniform(seed: int, uid: np.ndarray, slot: int, draw: int, frame: int = 0) -> np.ndarray:
    u32 = np.uint32
    with np.errstate(over="ignore"):
        h = _np_lowbias32(np.full(np.shape(uid), frame, dtype=np.uint64).astype(u32))
        h = _np_lowbias32(h ^ (u32(slot) * u32(0x10001) + u32(draw)))
        h = _np_lowbias32(h ^ np.asarray(uid).astype(np.int64).astype(u32))
        h = _np_lowbias32(h ^ u32(seed & 0xFFFFFFFF))
    return (h >> u32(8)).astype(np.float32) * np.float32(_INV24)
