"""Random Packing Location: `count` non-overlapping random points in a box — spheres of
`radius` that do not touch the box's walls or each other — for fills and pours that
must start without overlaps (a jittered lattice keeps its order; a random box location
overlaps, and the solver's push-apart then throws grains).

The points are placed once, on the host when the graph compiles, by random sequential
addition in batches: candidates uniform in the box, each kept unless it lies within
2 radius of a point kept before it or of an earlier candidate of its batch (a grid of
cells of 2 radius / sqrt 3 holds at most one point each, so a candidate checks the 117
cells within reach: the 27 nearest for all candidates at once, the rest only for those
still kept, the same points as one test of every cell, 7-13x sooner). The draws come
from `seed` alone, not from the graph's seed: the
packing is a fixed shape, as a mesh is, made when the graph loads. Random sequential addition
jams near a volume fraction of 0.38, and slows well before it, so count is limited to a
fraction of 0.3 of the box (a load problem beyond); a pour of such a cloud settles to a
random packing (0.60 in `benchmarks/physics.py`'s poured bed).

Particle k (its UniqueID, modulo count) takes point k, at `center` + the point's offset
(center may be edited live; size, radius, count and seed compile in).
"""

import math
from typing import Annotated

import numpy as np
from pydantic import Field

from ._rng import fnv1a32
from .api import INT, PARTICLE_SPAWN, VEC3, Lit, Module, ModuleInputs, Piece, Vec3, ti

MAX_FRACTION = 0.3
MAX_POINTS = 200_000  # placed once per process: at 0.3 of the box, 10k points in 0.28 s, 100k in 1.9 s


CHUNK = 2048  # candidates tested at once against all their cells (~4.6 MB of distances)
_PACKED: dict[tuple, np.ndarray] = {}


def packed(size, radius: float, count: int, seed: int) -> np.ndarray:
    """pack(), once per process for the same inputs (a preview's reloads reuse it)."""
    key = (tuple(size), radius, count, seed)
    if key not in _PACKED:
        _PACKED[key] = pack(size, radius, count, fnv1a32(f"random_packing_location#{seed}"))
    return _PACKED[key]


def dist2(p: np.ndarray, q: np.ndarray, at: np.ndarray) -> np.ndarray:
    """|p[i] - q[at[i, c]]|^2 for each point i and column c, summed x, y, z in that order
    (as numpy sums a row of three)."""
    out = None
    for d in range(3):
        t = p[:, d, None] - q[at, d]
        out = t * t if out is None else out + t * t
    return out


def pack(size, radius: float, count: int, seed: int) -> np.ndarray:
    """(count, 3) offsets from the box's centre, float32, pairwise at least 2 radius
    apart and radius inside the walls (module docstring); fewer where 50 batches in a
    row keep none (the box is jammed)."""
    rng = np.random.default_rng(seed)
    half = np.asarray(size, np.float64) / 2 - radius
    d2 = (2.0 * radius) ** 2
    cell = 2.0 * radius / math.sqrt(3.0)
    dims = np.maximum(np.ceil(2 * half / cell).astype(np.int64), 1)
    padded = dims + 4  # two empty cells around: neighbour indices need no bounds checks
    strides = np.array([padded[1] * padded[2], padded[2], 1])
    offsets = [(a, b, c) for a in range(-2, 3) for b in range(-2, 3) for c in range(-2, 3)
               if (max(abs(a) - 1, 0) ** 2 + max(abs(b) - 1, 0) ** 2
                   + max(abs(c) - 1, 0) ** 2) < 3]  # cells within 2 radius
    reach = np.array(offsets) @ strides
    inner = np.array([o for o in offsets if max(map(abs, o)) <= 1]) @ strides  # the 27 nearest
    outer = np.array([o for o in offsets if max(map(abs, o)) > 1]) @ strides
    owner = np.full(int(np.prod(padded)), -1, np.int64)  # the kept point in each cell
    first = np.full(len(owner), np.iinfo(np.int64).max, np.int64)  # per batch, reset after
    pts = np.empty((count + 1, 3), np.float64)
    pts[count] = np.inf  # what an empty cell's -1 reads: never near
    n, idle = 0, 0
    while n < count and idle < 50:
        m = int(min(max(2 * (count - n), 256), 65_536))
        cand = -half + rng.random((m, 3)) * (2 * half)
        lin = (np.minimum(((cand + half) / cell).astype(np.int64), dims - 1) + 2) @ strides
        ok = np.empty(m, bool)
        for a in range(0, m, CHUNK):  # against the points kept before: the 27 cells
            b = slice(a, a + CHUNK)  # around first (most candidates end there), then the rest
            ok[b] = (dist2(cand[b], pts, owner[lin[b, None] + inner]) >= d2).all(1)
        left = np.flatnonzero(ok)
        for a in range(0, len(left), CHUNK):
            b = left[a:a + CHUNK]
            ok[b] = (dist2(cand[b], pts, owner[lin[b, None] + outer]) >= d2).all(1)
        cand, lin = cand[ok], lin[ok]
        k = len(cand)
        idle = idle + 1 if k == 0 else 0
        if k == 0:
            continue
        order = np.arange(k)
        np.minimum.at(first, lin, order)  # the earliest candidate in each cell
        keep = first[lin] == order
        firsts = np.flatnonzero(keep)  # the others are out already
        for a in range(0, len(firsts), CHUNK):  # against earlier candidates of this batch
            b = firsts[a:a + CHUNK]
            j = first[lin[b, None] + reach]
            earlier = j < order[b, None]
            jj = np.where(earlier, j, 0)
            keep[b] &= ~(earlier & (dist2(cand[b], cand, jj) < d2)).any(1)
        first[lin] = np.iinfo(np.int64).max
        new = cand[keep][: count - n]
        owner[lin[keep][: len(new)]] = np.arange(n, n + len(new))
        pts[n:n + len(new)] = new
        n += len(new)
    return pts[:n].astype(np.float32)


class RandomPackingLocation(Module):
    name = "random_packing_location"
    stages = frozenset({PARTICLE_SPAWN})
    summary = "non-overlapping random points in a box (random sequential addition), for fills and pours"
    reads = {"Particles.UniqueID": INT}
    writes = {"Particles.Position": VEC3}

    class Inputs(ModuleInputs):
        size: tuple[Annotated[float, Field(gt=0)], Annotated[float, Field(gt=0)],
                    Annotated[float, Field(gt=0)]] = (100.0, 100.0, 100.0)
        """box edge lengths, cm (compiled in)"""
        center: Vec3 = Lit((0.0, 0.0, 0.0))
        """cm"""
        radius: float = Field(1.0, gt=0)
        """of the spheres: points at least 2 radius apart and radius inside the walls, cm"""
        count: int = Field(1000, ge=1, le=MAX_POINTS)
        """points (the spheres' volume at most 0.3 of the box's)"""
        seed: int = Field(0, ge=0)
        """which packing (with the call's place)"""

    @classmethod
    def parse(cls, raw):
        inputs, errors = super().parse(raw)
        if inputs is None:
            return inputs, errors
        inner = [s - 2 * inputs.radius for s in inputs.size]
        if min(inner) < 0:
            return None, [(("radius",), f"a sphere of radius {inputs.radius:g} cm does not fit "
                           f"in a box of {min(inputs.size):g} cm", "takifx")]
        fraction = inputs.count * 4 / 3 * math.pi * inputs.radius ** 3 / math.prod(inputs.size)
        if fraction > MAX_FRACTION:
            most = int(MAX_FRACTION * math.prod(inputs.size) / (4 / 3 * math.pi * inputs.radius ** 3))
            return None, [(("count",), f"{inputs.count} spheres fill {fraction:.2f} of the box; "
                           f"random sequential addition places at most {MAX_FRACTION} "
                           f"({most}): enlarge size or lower count", "takifx")]
        placed = len(packed(inputs.size, inputs.radius, inputs.count, inputs.seed))
        if placed < inputs.count:
            return None, [(("count",), f"only {placed} of {inputs.count} spheres fit without "
                           "touching (the box is jammed): enlarge size or lower count", "takifx")]
        return inputs, errors

    def structure(self):
        i = self.inputs
        return (tuple(i.size), i.radius, i.count, i.seed)

    def bounds(self):
        c = self.literal("center")
        return None if c is None else (tuple(x - h / 2 for x, h in zip(c, self.inputs.size)),
                                       tuple(x + h / 2 for x, h in zip(c, self.inputs.size)))

    def build(self, ctx) -> Piece:
        i = self.inputs
        points = ctx.table(packed(i.size, i.radius, i.count, i.seed))
        n, center = i.count, ctx.input("center")
        P, uid = ctx.attr("Particles.Position"), ctx.attr("Particles.UniqueID")

        @ti.func
        def body(k):
            P[k] = center(k) + points[uid[k] % n]
        return Piece(body)
