"""Numpy references of the modules (float64), written from DESIGN.md, not from the code."""

import numpy as np


def solve_forces(x, v, force, mass, drag, dt, speed_limit=None):
    prev = x.copy()
    v = v + force / mass[:, None] * dt
    v = v * np.maximum(1.0 - drag * dt, 0.0)[:, None]
    if speed_limit is not None:
        s = np.linalg.norm(v, axis=1)
        scale = np.where(s > speed_limit, speed_limit / np.maximum(s, 1e-30), 1.0)
        v = v * scale[:, None]
    return prev, v, x + v * dt


def grid_cells(x, num_cells, size, center):
    dims = np.asarray(num_cells)
    origin = np.asarray(center, float) - np.asarray(size, float) / 2
    c = np.floor((x - origin) / (np.asarray(size, float) / dims)).astype(int)
    inside = np.all((c >= 0) & (c < dims), axis=1)
    lin = np.where(inside, (c[:, 2] * dims[1] + c[:, 1]) * dims[0] + c[:, 0], -1)
    return lin


def pbd_iteration(x, prev, r, m, u, dt, in_grid, relax=1.0, upct=1.0, mus=0.0, muk=0.0,
                  simulate=True, v=None, omega=1.0, kstack=0.0, cap=None, acc=None):
    """One Jacobi iteration by brute force over all pairs (every pair closer than
    ri + rj must lie in adjacent cells: the tests size the grid so)."""
    n = len(x)
    new_x, new_v = x.copy(), (v.copy() if v is not None else np.zeros_like(x))
    contacts, worst = 0, 0.0
    mus_all, muk_all = np.broadcast_to(mus, n), np.broadcast_to(muk, n)  # per particle i
    for i in range(n):
        if not in_grid[i]:
            continue
        mus, muk = mus_all[i], muk_all[i]
        off, cnt = np.zeros(3), 0
        for j in range(n):
            if not in_grid[j]:
                continue
            delta = x[i] - x[j]
            d = np.linalg.norm(delta)
            o = r[i] + r[j] - d
            if d > 1e-5 and o > 1e-5:
                w = m[i] / (m[i] + m[j] * np.exp(-kstack * (x[j][2] - x[i][2])))
                if u[j] and not u[i]:
                    w = w + (0.0 - w) * upct
                elif u[i] and not u[j]:
                    w = w + (1.0 - w) * upct
                nrm = delta / d
                off += (1 - w) * o * nrm
                rel = (x[i] - prev[i]) - (x[j] - prev[j])
                dtan = rel - rel.dot(nrm) * nrm
                lt = np.linalg.norm(dtan)
                if lt > 0:
                    if lt < mus * o:
                        off -= (1 - w) * dtan
                    else:
                        off -= (1 - w) * dtan * min(muk * o / lt, 1.0)
                cnt += 1
                worst = max(worst, o)
        contacts += cnt
        if cnt and simulate:
            step = omega * off / (cnt * relax)
            if cap is not None:  # acc: this step's correction so far, capped at cap * dt
                total = acc[i] + step
                if np.linalg.norm(total) > cap * dt:
                    total *= cap * dt / np.linalg.norm(total)
                step = total - acc[i]
                acc[i] = total
            new_x[i] = x[i] + step
            new_v[i] = (new_x[i] - prev[i]) / dt
        if u[i] and simulate:
            new_v[i] = 0.0
    return new_x, new_v, contacts, worst
