"""Counter-based random numbers: a hash of (seed, stream, draw, UniqueID, frame).

No state, no `ti.random`: a particle's draws depend only on who it is and what asks,
so results are bitwise identical across runs and thread counts. The hash is
Wellons' `lowbias32` applied as a chain; `np_uniform` is the numpy twin for tests.

A *stream* names one module call by what does not move when the graph is edited:
the emitter's name, the stage, the module's name and its occurrence among calls of
that module in that stage (`stream_id`). A *draw* names one random number the call
asks for: a module's own draws are numbered 0, 1, ... by `ctx.next_draw()`; an
input's draws are keyed by the input's place within the call (`draw_id`, e.g.
"mass#0"), so adding an input or a module leaves every other draw unchanged.
"""

from __future__ import annotations

import numpy as np

from ._ti import func, ti

_M1 = 0x7FEB352D
_M2 = 0x846CA68B
_INV24 = 1.0 / 16777216.0


def fnv1a32(text: str) -> int:
    """32-bit FNV-1a of the UTF-8 text (host side, for stream and draw keys)."""
    h = 0x811C9DC5
    for b in text.encode("utf-8", "surrogatepass"):
        h = ((h ^ b) * 0x01000193) & 0xFFFFFFFF
    return h


def stream_id(emitter: str, stage: str, module: str, occurrence: int) -> int:
    """The stream of a module call: stable under edits elsewhere in the graph."""
    return fnv1a32(f"{emitter}\x1f{stage}\x1f{module}\x1f{occurrence}")


def draw_id(draw: int | str) -> int:
    """A module's own draw n -> n; an input's draw key -> a hash with the top bit set
    (so the two never meet)."""
    if isinstance(draw, int):
        return draw & 0x7FFFFFFF
    return fnv1a32(draw) | 0x80000000


@func
def lowbias32(x):
    x = ti.cast(x, ti.u32)
    x ^= x >> ti.u32(16)
    x *= ti.u32(_M1)
    x ^= x >> ti.u32(15)
    x *= ti.u32(_M2)
    x ^= x >> ti.u32(16)
    return x


@func
def hash5(seed, uid, stream, draw, frame):
    """lowbias32 chained over frame, stream, draw, uid and seed (the first on 0 ^ frame).
    A run-time loop over the five keys: Taichi's front end transforms an inlined
    function again at each call (~1 ms for lowbias32), so five calls in a row cost a
    kernel ~5 ms a draw; integer operations, the same bits (LLVM unrolls it)."""
    keys = ti.Vector([frame, stream, draw, uid, seed], ti.u32)
    h = ti.u32(0)
    for k in range(5):
        h = lowbias32(h ^ keys[k])
    return h


@func
def uniform(seed, uid, stream, draw, frame):
    """A float in [0, 1) with 24 random bits."""
    return ti.cast(hash5(seed, uid, stream, draw, frame) >> ti.u32(8), ti.f32) * _INV24


def _np_lowbias32(x: np.ndarray) -> np.ndarray:
    x = x.astype(np.uint32)
    with np.errstate(over="ignore"):
        x ^= x >> np.uint32(16)
        x *= np.uint32(_M1)
        x ^= x >> np.uint32(15)
        x *= np.uint32(_M2)
        x ^= x >> np.uint32(16)
    return x


def np_uniform(seed: int, uid: np.ndarray, stream: int, draw: int | str,
               frame: int = 0) -> np.ndarray:
    """The numpy twin of `uniform` (draw: a module's draw number or an input's key)."""
    u32 = np.uint32
    with np.errstate(over="ignore"):
        h = _np_lowbias32(np.full(np.shape(uid), frame, dtype=np.uint64).astype(u32))
        h = _np_lowbias32(h ^ u32(stream & 0xFFFFFFFF))
        h = _np_lowbias32(h ^ u32(draw_id(draw)))
        h = _np_lowbias32(h ^ np.asarray(uid).astype(np.int64).astype(u32))
        h = _np_lowbias32(h ^ u32(seed & 0xFFFFFFFF))
    return (h >> u32(8)).astype(np.float32) * np.float32(_INV24)
