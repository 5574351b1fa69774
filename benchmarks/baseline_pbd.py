"""The baseline: the pbd_10k frame hand-written as Taichi kernels, no graph, no modules.

Same work as the compiled graph: attraction force + semi-implicit Euler, a
deterministic counting-sort neighbour grid (cells sorted by index), and 4 Jacobi PBD
iterations reading a cell-ordered snapshot and visiting particles in cell order. What a
Taichi programmer would write by hand for this one scene; takifx's generated kernels are
measured against it.
"""

import math

import numpy as np
import taichi as ti


class HandPBD:
    def __init__(self, n, cells, box, strength=400.0, att_radius=2000.0, dt=1.0 / 60.0,
                 iterations=4, spawn_radius=300.0, seed=1):
        self.n, self.dt, self.iterations = n, dt, iterations
        nx = ny = nz = cells
        n_cells = nx * ny * nz
        cs = box / cells
        origin = -box / 2
        f3 = lambda: ti.Vector.field(3, ti.f32, n)  # noqa: E731
        self.x, self.v, self.prev = f3(), f3(), f3()
        self.m, self.r = ti.field(ti.f32, n), ti.field(ti.f32, n)
        count, start, cursor = (ti.field(ti.i32, n_cells + (k == 1)) for k in range(3))
        srt, cell = ti.field(ti.i32, n), ti.field(ti.i32, n)
        sx, sp = f3(), f3()
        sr, sm = ti.field(ti.f32, n), ti.field(ti.f32, n)

        rng = np.random.default_rng(seed)
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        pos = d * spawn_radius * np.cbrt(rng.random(n))[:, None]
        mass = rng.uniform(1, 3, n)
        self.x.from_numpy(pos.astype(np.float32))
        self.m.from_numpy(mass.astype(np.float32))
        self.r.from_numpy(np.cbrt(3 * mass / (4 * math.pi * 0.001)).astype(np.float32))

        @ti.kernel
        def integrate(h: ti.f32):
            for i in range(n):
                delta = -self.x[i]
                dist = delta.norm()
                f = ti.Vector([0.0, 0.0, 0.0])
                if 1e-4 < dist and dist < att_radius:
                    f = strength * delta / dist
                self.prev[i] = self.x[i]
                self.v[i] += f / self.m[i] * h
                self.x[i] += self.v[i] * h

        @ti.kernel
        def build_grid():
            for c in range(n_cells):
                count[c] = 0
            for i in range(n):
                c = ti.cast(ti.floor((self.x[i] - origin) / cs), ti.i32)
                cell[i] = -1
                if (c >= 0).all() and (c < cells).all():
                    k = (c[2] * ny + c[1]) * nx + c[0]
                    cell[i] = k
                    ti.atomic_add(count[k], 1)
            for _ in range(1):
                start[0] = 0
                for c in range(n_cells):
                    start[c + 1] = start[c] + count[c]
                    cursor[c] = 0
            for i in range(n):
                k = cell[i]
                if k >= 0:
                    srt[start[k] + ti.atomic_add(cursor[k], 1)] = i
            for c in range(n_cells):
                lo, hi = start[c], start[c + 1]
                for a in range(lo + 1, hi):
                    val = srt[a]
                    b = a
                    while b > lo and srt[b - 1] > val:
                        srt[b] = srt[b - 1]
                        b -= 1
                    srt[b] = val

        @ti.kernel
        def pbd(h: ti.f32):
            for k in range(n):
                if k < start[n_cells]:
                    j = srt[k]
                    sx[k], sp[k], sr[k], sm[k] = self.x[j], self.prev[j], self.r[j], self.m[j]
            for q in range(n):  # in cell order: consecutive particles share neighbours
                c = -1
                i = 0
                if q < start[n_cells]:
                    i = srt[q]
                    c = cell[i]
                if c >= 0:
                    xi, ri, mi = self.x[i], self.r[i], self.m[i]
                    cc = ti.Vector([c % nx, (c // nx) % ny, c // (nx * ny)])
                    off = ti.Vector([0.0, 0.0, 0.0])
                    cnt = 0
                    x0, x1 = ti.max(cc[0] - 1, 0), ti.min(cc[0] + 1, nx - 1)
                    for dz in ti.static(range(-1, 2)):
                        for dy in ti.static(range(-1, 2)):
                            z, y = cc[2] + dz, cc[1] + dy
                            if 0 <= z and z < nz and 0 <= y and y < ny:
                                row = (z * ny + y) * nx
                                for k in range(start[row + x0], start[row + x1 + 1]):
                                    delta = xi - sx[k]
                                    dist = delta.norm()
                                    o = ri + sr[k] - dist
                                    if dist > 1e-5 and o > 1e-5:
                                        w = mi / (mi + sm[k])
                                        off += (1.0 - w) * o * delta / dist
                                        cnt += 1
                    if cnt > 0:
                        xi += off / cnt
                        self.x[i] = xi
                        self.v[i] = (xi - self.prev[i]) / h

        self._integrate, self._grid, self._pbd = integrate, build_grid, pbd

    def step(self):
        self._integrate(self.dt)
        self._grid()
        for _ in range(self.iterations):
            self._pbd(self.dt)
