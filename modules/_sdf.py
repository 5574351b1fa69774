"""Signed distance fields baked from closed triangle meshes (for `collision`'s mesh
colliders), after Batty's SDFGen: exact distances near the surface, propagated outward,
and the sign from ray parity.

The grid covers the mesh's bounds padded by PAD voxels, with cubic voxels of
h = (longest side) / resolution; voxel (i, j, k) holds the value at its centre,
origin + (i + 1/2, j + 1/2, k + 1/2) h, flattened x-major.

1. Band: every voxel within BAND voxels of a triangle's bounding box takes its distance
   to that triangle (Ericson's closest point); the nearest wins, ties to the lower
   triangle index. Near the surface (within BAND h of it) the result is exact.
2. Jump flooding (Rong & Tan 2006) carries each voxel's nearest triangle to the voxels
   around it, at steps of half the grid down to 1 voxel, then once more at 1: each voxel
   keeps the nearest of its 27 neighbours' triangles. Far from the surface the distance
   is then that of a near-nearest triangle (a bound, off by well under a voxel).
3. Sign: a ray along +x from each voxel centre, moved off the centre by a small odd
   fraction of a voxel in y and z so that no ray meets an edge of a mesh aligned with
   the grid, crosses the surface an odd number of times inside. Each triangle adds its
   crossings to the columns it covers; a running count along x gives the parity.

Every step is a Taichi kernel over ndarrays (compiled once per process); integer and
min atomics only, so the bake is bitwise the same on any thread count.
"""


import math

import numpy as np

from ._ti import ti

PAD = 3  # voxels of margin around the mesh's bounds
BAND = 2  # voxels around each triangle's bounds where distances are exact
JITTER = (0.00137, 0.00291)  # of a voxel: the parity rays' offset in y and z


def grid_for(lo, hi, resolution: int) -> tuple[np.ndarray, float, tuple[int, int, int]]:
    """(origin, voxel size h, dims) of the grid around the bounds lo..hi."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    extent = hi - lo
    h = float(extent.max()) / resolution
    dims = tuple(int(math.ceil(x / h - 1e-9)) + 2 * PAD for x in extent)
    origin = (lo + hi) / 2 - np.asarray(dims) * h / 2
    return origin, h, dims


@ti.func
def _closest(p, a, b, c):
    """The point of triangle abc nearest p (Ericson, Real-Time Collision Detection 5.1.5)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = ab.dot(ap), ac.dot(ap)
    bp = p - b
    d3, d4 = ab.dot(bp), ac.dot(bp)
    cp = p - c
    d5, d6 = ab.dot(cp), ac.dot(cp)
    vc, vb, va = d1 * d4 - d3 * d2, d5 * d2 - d1 * d6, d3 * d6 - d5 * d4
    q = a
    if d1 <= 0.0 and d2 <= 0.0:
        q = a
    elif d3 >= 0.0 and d4 <= d3:
        q = b
    elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        q = a + d1 / (d1 - d3) * ab
    elif d6 >= 0.0 and d5 <= d6:
        q = c
    elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        q = a + d2 / (d2 - d6) * ac
    elif va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
        q = b + (d4 - d3) / ((d4 - d3) + (d5 - d6)) * (c - b)
    else:
        s = 1.0 / ti.max(va + vb + vc, 1e-30)
        q = a + ab * (vb * s) + ac * (vc * s)
    return q


@ti.func
def _corner(tris: ti.template(), t, c):
    return ti.Vector([tris[t, c, 0], tris[t, c, 1], tris[t, c, 2]])


@ti.func
def _distance(tris: ti.template(), t, p):
    return (p - _closest(p, _corner(tris, t, 0), _corner(tris, t, 1), _corner(tris, t, 2))).norm()


@ti.func
def _voxels(a, b, c, origin, h, pad, dims):
    """The voxel index range (lo, hi, inclusive) covering triangle abc's bounds, `pad`
    voxels wider, clamped to the grid of `dims`."""
    lo = ti.max(ti.cast(ti.floor((ti.min(a, b, c) - origin) / h - 0.5), ti.i32) - pad, 0)
    hi = ti.min(ti.cast(ti.ceil((ti.max(a, b, c) - origin) / h - 0.5), ti.i32) + pad, dims - 1)
    return lo, hi


@ti.func
def _centre(origin, h, i, j, k):
    return origin + (ti.Vector([i, j, k], dt=ti.f32) + 0.5) * h


@ti.kernel
def _band(tris: ti.types.ndarray(), origin: ti.math.vec3, h: ti.f32, dist: ti.types.ndarray(),
          nearest: ti.types.ndarray(), tie: ti.i32):
    """tie 0: each voxel near a triangle takes the least distance; tie 1: the least
    index among the triangles at that distance."""
    dims = ti.Vector([dist.shape[0], dist.shape[1], dist.shape[2]])
    for t in range(tris.shape[0]):
        a, b, c = _corner(tris, t, 0), _corner(tris, t, 1), _corner(tris, t, 2)
        lo, hi = _voxels(a, b, c, origin, h, BAND, dims)
        for i, j, k in ti.ndrange((lo[0], hi[0] + 1), (lo[1], hi[1] + 1), (lo[2], hi[2] + 1)):
            p = _centre(origin, h, i, j, k)
            d = (p - _closest(p, a, b, c)).norm()
            if tie == 0:
                ti.atomic_min(dist[i, j, k], d)
            elif d == dist[i, j, k]:
                ti.atomic_min(nearest[i, j, k], t)


@ti.kernel
def _flood(tris: ti.types.ndarray(), origin: ti.math.vec3, h: ti.f32, src: ti.types.ndarray(),
           dst: ti.types.ndarray(), step: ti.i32):
    """Each voxel keeps the nearest of the triangles its 27 neighbours at `step` hold."""
    for i, j, k in ti.ndrange(src.shape[0], src.shape[1], src.shape[2]):
        p = _centre(origin, h, i, j, k)
        best_t, best_d = -1, 0.0
        for n in range(27):  # a runtime loop: one copy of the distance code
            u = i + (n // 9 - 1) * step
            v = j + (n // 3 % 3 - 1) * step
            w = k + (n % 3 - 1) * step
            if 0 <= u < src.shape[0] and 0 <= v < src.shape[1] and 0 <= w < src.shape[2]:
                t = src[u, v, w]
                if t >= 0:
                    d = _distance(tris, t, p)
                    if best_t < 0 or d < best_d or (d == best_d and t < best_t):
                        best_t, best_d = t, d
        dst[i, j, k] = best_t


@ti.kernel
def _crossings(tris: ti.types.ndarray(), origin: ti.math.vec3, h: ti.f32,
               cross: ti.types.ndarray()):
    """cross[i, j, k]: the surface's crossings of column (j, k)'s ray between voxel
    centres i - 1 and i."""
    for t in range(tris.shape[0]):
        a, b, c = _corner(tris, t, 0), _corner(tris, t, 1), _corner(tris, t, 2)
        lo, hi = _voxels(a, b, c, origin, h, 0,
                         ti.Vector([cross.shape[0], cross.shape[1], cross.shape[2]]))
        for j, k in ti.ndrange((lo[1], hi[1] + 1), (lo[2], hi[2] + 1)):
            y = origin[1] + (ti.cast(j, ti.f32) + 0.5 + JITTER[0]) * h
            z = origin[2] + (ti.cast(k, ti.f32) + 0.5 + JITTER[1]) * h
            # barycentric weights of (y, z) in the triangle's projection
            wa = (b[1] - y) * (c[2] - z) - (c[1] - y) * (b[2] - z)
            wb = (c[1] - y) * (a[2] - z) - (a[1] - y) * (c[2] - z)
            wc = (a[1] - y) * (b[2] - z) - (b[1] - y) * (a[2] - z)
            area = wa + wb + wc
            if area != 0.0 and ((wa >= 0.0 and wb >= 0.0 and wc >= 0.0) or
                                (wa <= 0.0 and wb <= 0.0 and wc <= 0.0)):
                x = (wa * a[0] + wb * b[0] + wc * c[0]) / area
                i = ti.max(ti.cast(ti.ceil((x - origin[0]) / h - 0.5), ti.i32), 0)
                if i < cross.shape[0]:
                    ti.atomic_add(cross[i, j, k], 1)


@ti.kernel
def _signed(tris: ti.types.ndarray(), origin: ti.math.vec3, h: ti.f32,
            nearest: ti.types.ndarray(), cross: ti.types.ndarray(), out: ti.types.ndarray()):
    for j, k in ti.ndrange(cross.shape[1], cross.shape[2]):
        run = 0
        for i in range(cross.shape[0]):
            run += cross[i, j, k]
            d = _distance(tris, nearest[i, j, k], _centre(origin, h, i, j, k))
            out[i, j, k] = -d if run % 2 == 1 else d


def bake(tris: np.ndarray, resolution: int) -> tuple[np.ndarray, np.ndarray, float]:
    """The signed distance field of the closed mesh whose triangles are tris
    (n, 3 corners, 3), negative inside: (values (nx, ny, nz) float32, origin, h)."""
    tris = np.ascontiguousarray(tris, dtype=np.float32)
    origin, h, dims = grid_for(tris.reshape(-1, 3).min(0), tris.reshape(-1, 3).max(0), resolution)
    o = ti.math.vec3(*origin.astype(np.float32).tolist())
    tri = ti.ndarray(ti.f32, tris.shape)
    tri.from_numpy(tris)
    dist = ti.ndarray(ti.f32, dims)
    dist.from_numpy(np.full(dims, np.inf, np.float32))
    near = [ti.ndarray(ti.i32, dims), ti.ndarray(ti.i32, dims)]
    near[0].from_numpy(np.full(dims, np.iinfo(np.int32).max, np.int32))
    _band(tri, o, h, dist, near[0], 0)
    _band(tri, o, h, dist, near[0], 1)
    seeded = near[0].to_numpy()
    seeded[seeded == np.iinfo(np.int32).max] = -1
    near[0].from_numpy(seeded)
    steps, s = [], 1
    while s * 2 < max(dims):
        s *= 2
    while s >= 1:
        steps.append(s)
        s //= 2
    for n, step in enumerate([*steps, 1]):
        _flood(tri, o, h, near[n % 2], near[1 - n % 2], step)
    final = near[(len(steps) + 1) % 2]
    cross = ti.ndarray(ti.i32, dims)
    cross.from_numpy(np.zeros(dims, np.int32))
    _crossings(tri, o, h, cross)
    out = ti.ndarray(ti.f32, dims)
    _signed(tri, o, h, final, cross, out)
    return out.to_numpy(), origin, h
