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


COMBINE = {"average": lambda a, b: 0.5 * (a + b), "min": min, "multiply": lambda a, b: a * b,
           "max": max}


def pbd_weight(mi, mj, ui, uj, upct):
    w = mi / (mi + mj)
    if uj and not ui:
        w = w + (0.0 - w) * upct
    elif ui and not uj:
        w = w + (1.0 - w) * upct
    return w


def candidates(x, r, in_grid, reach=1.0):
    """For each particle in the grid, in index order, the others in the grid that may lie
    closer than reach (ri + rj): a superset, vectorised (a margin of 1e-6 cm over the
    float64 distances); the loops below still test every candidate exactly as before, so
    the result is the all-pairs loop's, only faster."""
    d = np.linalg.norm(np.asarray(x, float)[:, None, :] - np.asarray(x, float)[None, :, :], axis=2)
    close = d < reach * (np.asarray(r)[:, None] + np.asarray(r)[None, :]) + 1e-6
    close &= np.asarray(in_grid)[:, None] & np.asarray(in_grid)[None, :]
    np.fill_diagonal(close, False)
    return [np.flatnonzero(row) for row in close]


def pbd_iteration(x, prev, r, m, u, dt, in_grid, relax=1.0, upct=1.0, mus=0.0, muk=0.0,
                  simulate=True, v=None, omega=1.0, kstack=0.0, cap=None, iterations=1,
                  combine="average", per=None, rolling=None, averaging="particle"):
    """One Jacobi iteration by brute force over all pairs (every pair closer than
    ri + rj must lie in adjacent cells: the tests size the grid so). Returns the new
    positions, velocities and Previous.Position, the contact count and deepest overlap.

    A pair's friction coefficients combine the two particles' (`combine`); the
    depenetration cap lets at most min(cap_i, cap_j) dt / iterations per iteration of the
    overlap a contact had before the step (from prev) make velocity, the rest moving x
    and Previous.Position together, new overlap in full; stack mass
    scaling splits the correction by scaled masses, the excess over the true-mass split
    moving x and Previous.Position together. `per` (a dict), if given, gets each
    particle's contact count ("count") and deepest overlap ("worst") of this iteration.
    `rolling` (a dict: spins "w", "inertia", "mu_r") makes friction act on the contact
    points' slip, shared with the spins, plus rolling resistance; its "w" is replaced
    by the new spins. `averaging` "pair": each contact's correction is divided by the
    larger contact count of its two particles instead of each particle's sum by its own."""
    n = len(x)
    near = candidates(x, r, in_grid)
    pairwise = averaging == "pair"
    counts = np.array([sum(1 for j in near[i] if np.linalg.norm(x[i] - x[j]) > 1e-5
                           and r[i] + r[j] - np.linalg.norm(x[i] - x[j]) > 1e-5)
                       for i in range(n)]) if pairwise else None
    if per is not None:
        per["count"], per["worst"], per["total"] = np.zeros(n, int), np.zeros(n), 0.0
    new_x, new_v = x.copy(), (v.copy() if v is not None else np.zeros_like(x))
    new_prev = prev.copy()
    contacts, worst = 0, 0.0
    mus_all, muk_all = np.broadcast_to(mus, n), np.broadcast_to(muk, n)
    cap_all = None if cap is None else np.broadcast_to(cap, n) * dt / iterations
    pair = COMBINE[combine]
    if rolling is not None:
        spin0 = np.asarray(rolling["w"], float)
        inv = np.where(rolling["inertia"] > 0, 1.0 / np.maximum(rolling["inertia"], 1e-30), 0.0)
        mur_all, new_w = np.broadcast_to(rolling.get("mu_r", 0.0), n), spin0.copy()
    for i in range(n):
        if not in_grid[i]:
            continue
        off, shift, cnt, spin = np.zeros(3), np.zeros(3), 0, np.zeros(3)
        for j in near[i]:
            delta = x[i] - x[j]
            d = np.linalg.norm(delta)
            o = r[i] + r[j] - d
            if d > 1e-5 and o > 1e-5:
                before_pair = (off.copy(), shift.copy(), spin.copy()) if pairwise else None
                w = pbd_weight(m[i], m[j], u[i], u[j], upct)
                nrm = delta / d
                oc = o
                if cap_all is not None:  # old overlap at most cap per iteration; new in full
                    before = max(r[i] + r[j] - np.linalg.norm(prev[i] - prev[j]), 0.0)
                    oc = min(o, max(o - before, 0.0) + min(cap_all[i], cap_all[j]))
                    shift += (1 - w) * (o - oc) * nrm  # resolved too, without velocity
                off += (1 - w) * oc * nrm
                if kstack:
                    ws = pbd_weight(m[i], m[j] * np.exp(-kstack * (x[j][2] - x[i][2])), u[i], u[j],
                                    upct)
                    shift += (w - ws) * o * nrm
                smu, kmu = pair(mus_all[i], mus_all[j]), pair(muk_all[i], muk_all[j])
                rel = (x[i] - prev[i]) - (x[j] - prev[j])
                dtan = rel - rel.dot(nrm) * nrm
                lt = np.linalg.norm(dtan)
                if rolling is not None:
                    fi = 1 - upct if u[i] and not u[j] else 1.0
                    fj = 1 - upct if u[j] and not u[i] else 1.0
                    a = 1 / m[i] + 1 / m[j]
                    total = a + fi * r[i] ** 2 * inv[i] + fj * r[j] ** 2 * inv[j]
                    pn = o / a
                    slip = dtan - dt * np.cross(r[i] * spin0[i] + r[j] * spin0[j], nrm)
                    ls = np.linalg.norm(slip)
                    if ls > 0:
                        p = -slip / total if ls < smu * pn * total else \
                            -slip * min(kmu * pn / ls, 1 / total)
                        off += (1 - w) * a * p
                        spin += fi * inv[i] * -r[i] * np.cross(nrm, p) / dt
                    rmu = pair(mur_all[i], mur_all[j])
                    relw = spin0[i] - spin0[j]
                    rolls = relw
                    sr, ci, cj = np.linalg.norm(rolls), fi * inv[i], fj * inv[j]
                    if rmu > 0 and sr > 0 and ci + cj > 0:
                        most = rmu * r[i] * r[j] / (r[i] + r[j]) * pn / dt
                        spin -= ci * min(sr / (ci + cj), most) * rolls / sr
                elif lt > 0 and (smu > 0 or kmu > 0):
                    if lt < smu * o:
                        off -= (1 - w) * dtan
                    else:
                        off -= (1 - w) * dtan * min(kmu * o / lt, 1.0)
                if pairwise:  # this contact's share of what it added
                    f = 1.0 / max(counts[i], counts[j])
                    off, shift, spin = (a + f * (b - a) for a, b in zip(before_pair, (off, shift, spin)))
                cnt += 1
                worst = max(worst, o)
                if per is not None:
                    per["total"] += o
        contacts += cnt
        if per is not None:
            per["count"][i] = cnt
            per["worst"][i] = max((r[i] + r[j] - np.linalg.norm(x[i] - x[j]) for j in near[i]
                                   if np.linalg.norm(x[i] - x[j]) > 1e-5),
                                  default=0.0) if cnt else 0.0  # cnt > 0: a contact's, near
        if cnt and simulate:
            scale = omega / ((1 if pairwise else cnt) * relax)
            new_x[i] = x[i] + scale * (off + shift)
            new_prev[i] = prev[i] + scale * shift
            new_v[i] = (new_x[i] - new_prev[i]) / dt
            if rolling is not None:
                new_w[i] = spin0[i] + scale * spin
        if u[i] and cnt and simulate:  # the seed: ConstraintCount > 0 && IsMobile
            new_v[i] = 0.0
    if rolling is not None:
        rolling["w"] = new_w
    return new_x, new_v, new_prev, contacts, worst


def pbd_restitution(x, v, v_before, r, m, u, e, in_grid, upct=1.0, simulate=True,
                    combine="average"):
    """The velocity pass after the last iteration: for each pair touching at the solved
    positions `x` (closer than 1.001 (ri + rj)) that was approaching, the relative normal
    velocity becomes -e times its value before the stage (Mueller et al. 2020, sec. 3.5),
    Jacobi-averaged."""
    n = len(x)
    e_all, pair = np.broadcast_to(e, n), COMBINE[combine]
    out = v.copy()
    near = candidates(x, r, in_grid, reach=1.001)
    for i in range(n):
        if not in_grid[i] or u[i] or not simulate:
            continue
        dv, cnt = np.zeros(3), 0
        for j in near[i]:
            delta = x[i] - x[j]
            d = np.linalg.norm(delta)
            if d > 1e-5 and d < (r[i] + r[j]) * 1.001:
                nrm = delta / d
                before = (v_before[i] - v_before[j]).dot(nrm)
                if before < 0:
                    w = pbd_weight(m[i], m[j], u[i], u[j], upct)
                    dv += (-pair(e_all[i], e_all[j]) * before - (v[i] - v[j]).dot(nrm)) * (1 - w) * nrm
                cnt += 1
        if cnt:
            out[i] = v[i] + dv / cnt
    return out


def triangle_distance(p, tris):
    """Distance from each point p (m, 3) to each triangle (n, 3, 3): (m, n), brute force
    over the closest point on the plane, the edges and the corners."""
    a, b, c = (tris[None, :, k] for k in range(3))
    q = p[:, None]
    n = np.cross(b - a, c - a)
    nn = np.maximum((n * n).sum(-1), 1e-300)
    foot = q - ((q - a) * n).sum(-1)[..., None] * n / nn[..., None]
    # the foot inside the triangle when its three sub-areas agree in sign with n
    inside = np.ones(foot.shape[:2], bool)
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= (np.cross(v - u, foot - u) * n).sum(-1) >= 0
    best = np.where(inside, np.linalg.norm(q - foot, axis=-1), np.inf)
    for u, v in ((a, b), (b, c), (c, a)):
        e = v - u
        t = np.clip(((q - u) * e).sum(-1) / np.maximum((e * e).sum(-1), 1e-300), 0, 1)
        best = np.minimum(best, np.linalg.norm(q - (u + t[..., None] * e), axis=-1))
    return best


def winding_number(p, tris):
    """The generalised winding number of the closed mesh at each point p (m, 3): the sum
    of its triangles' solid angles / 4 pi (Van Oosterom & Strackee 1983); 1 inside, 0
    outside an outward-wound mesh."""
    a, b, c = (tris[None, :, k] - p[:, None] for k in range(3))
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    det = (a * np.cross(b, c)).sum(-1)
    div = la * lb * lc + (a * b).sum(-1) * lc + (a * c).sum(-1) * lb + (b * c).sum(-1) * la
    return (2 * np.arctan2(det, div)).sum(1) / (4 * np.pi)


def mesh_sdf(p, tris):
    """Signed distance of points p (m, 3) to a closed mesh, negative inside."""
    d = np.concatenate([triangle_distance(p[s:s + 2048], tris).min(1)
                        for s in range(0, len(p), 2048)])
    w = np.concatenate([winding_number(p[s:s + 2048], tris) for s in range(0, len(p), 2048)])
    return np.where(np.abs(w) > 0.5, -d, d)


def trilinear(values, origin, h, x):
    """A voxel-centred grid (nx, ny, nz) at x (3,): value and gradient, the position
    clamped to the centres' box and the distance past it added (mesh colliders)."""
    dims = np.array(values.shape)
    u = (x - origin) / h - 0.5
    uc = np.clip(u, 0, dims - 1)
    base = np.minimum(np.floor(uc).astype(int), dims - 2)
    f = uc - base
    s, g = 0.0, np.zeros(3)
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                v = values[base[0] + dx, base[1] + dy, base[2] + dz]
                w = [f[0] if dx else 1 - f[0], f[1] if dy else 1 - f[1], f[2] if dz else 1 - f[2]]
                dw = [1 if dx else -1, 1 if dy else -1, 1 if dz else -1]
                s += w[0] * w[1] * w[2] * v
                g += v * np.array([dw[0] * w[1] * w[2], w[0] * dw[1] * w[2], w[0] * w[1] * dw[2]])
    out = (u - uc) * h
    if np.abs(out).max() > 0:
        return s + np.linalg.norm(out), out / np.linalg.norm(out)
    return s, g / max(np.linalg.norm(g), 1e-30)


def collision_reference(x, v, r, normal, point, e, mus, muk, threshold=20.0, dt=1.0 / 60.0):
    """collision against one plane (unit normal through point), per particle."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    x, v = x.copy(), v.copy()
    for i in range(len(x)):
        depth = r[i] - (x[i] - point).dot(n)
        if depth > 0:
            x[i] += depth * n
            vn = v[i].dot(n)
            if vn < 0:
                vt = v[i] - vn * n
                ei = e if -vn >= threshold else 0.0  # slower approaches do not bounce
                dvn = -(1 + ei) * vn
                st = np.linalg.norm(vt)
                vt_new = np.zeros(3) if st < mus * dvn else vt * max(1 - muk * dvn / st, 0) if st > 0 else vt
                v[i] = vt_new - ei * vn * n
                x[i] += (vt_new - vt) * dt
    return x, v


def collision_in_faces(x0, v0, r, faces, e, mus, muk):
    """collision held in a container of planes: faces is a list of f(x, r) -> (depth,
    unit inward normal), taken in order, each a plane contact at the position the ones before
    it left (a box container's x, y, z faces; a cylinder's side, then its cap)."""
    xs, vs = x0.copy(), v0.copy()
    for i in range(len(x0)):
        for face in faces:
            depth, normal = face(xs[i], r[i])
            if depth > 0:
                point = xs[i] - normal * (r[i] - depth)
                xi, vi = collision_reference(xs[i:i + 1], vs[i:i + 1], r[i:i + 1], normal,
                                             point, e, mus, muk)
                xs[i], vs[i] = xi[0], vi[0]
    return xs, vs


def collision_at_sdf(x0, v0, r, sdf, inside, e, mus, muk):
    """collision against a shape given by sdf(x) -> (signed distance, unit world
    gradient): per particle, the plane reference on the tangent plane through its
    contact (depth = r - (x - q).n), pushed out of an obstacle or held in a container."""
    def face(x, ri):
        s, grad = sdf(x)
        return (s + ri, -grad) if inside else (ri - s, grad)
    return collision_in_faces(x0, v0, r, [face], e, mus, muk)


def gauss_seidel_order(x, cells, dims, gpu: bool = False):
    """The contacts' order of pbd_particle_collision's Gauss-Seidel solve (modules/pbd/gauss_seidel.py):
    pairs (i, j) of particles in the grid, colours x mod 2, in a colour its slabs of cells
    at one x (any order: they share no particle), each column by column (y), each bottom
    to top, a cell's particles by index, each with the later ones of its cell, then those
    of the cell above, then of (x + 1, y), (x, y + 1), (x + 1, y + 1), (x + 1, y - 1) at
    z - 1, z and z + 1. `gpu`: a GPU backend's sweep, six colours (x mod 2, y mod 3), in
    a colour its columns (any order), each bottom to top (docs/design.md)."""
    nx, ny, nz = dims
    by_cell = {}
    for i in np.flatnonzero(cells >= 0):
        by_cell.setdefault(int(cells[i]), []).append(int(i))
    shell = [(0, 0, 1)] + [(dx, dy, dz) for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1))
                           for dz in (-1, 0, 1)]
    out = []
    colours = [(a, b, 3) for a in range(2) for b in range(3)] if gpu else [(a, 0, 1) for a in range(2)]
    for a, b, step in colours:
        for cx in range(a, nx, 2):
            for cy in range(b, ny, step):
                for cz in range(nz):
                    mine = by_cell.get((cz * ny + cy) * nx + cx, [])
                    for n, i in enumerate(mine):
                        out += [(i, j) for j in mine[n + 1:]]
                        for dx, dy, dz in shell:
                            X, Y, Z = cx + dx, cy + dy, cz + dz
                            if 0 <= X < nx and 0 <= Y < ny and 0 <= Z < nz:
                                out += [(i, j) for j in by_cell.get((Z * ny + Y) * nx + X, [])]
    return out


def pbd_gauss_seidel_iteration(x, prev, r, m, u, dt, order, relax=1.0, upct=1.0, mus=0.0,
                               muk=0.0, simulate=True, v=None, omega=1.0, kstack=0.0, cap=None,
                               iterations=1, combine="average", per=None, rolling=None):
    """One Gauss-Seidel iteration: each contact of `order` resolved whole on both spheres
    from their current positions (and spins), in turn. For a pair with overlap o and
    normal n (from j to i), w as the Jacobi's with the mean of the two unyielding
    percentages, f the mean of omega / relax (times 0 for a sphere that does not
    simulate): xi += f (1 - w) o n, xj -= f w o n; friction (the Jacobi's formulas on
    the pair's relative displacement since Previous.Position) -f (1 - w) t on i and
    +f w t on j; the depenetration cap's rest and stack scaling's excess move x and
    Previous.Position together; rolling shares its impulse p as +p / mi, -p / mj and
    spins both (the Jacobi's formulas). Contacts count for both spheres; a sphere with a
    contact gets Velocity (x - prev) / dt, 0 if unyielding. Returns as pbd_iteration."""
    n = len(x)
    x, prev = x.copy(), prev.copy()
    new_v = v.copy() if v is not None else np.zeros_like(x)
    b = lambda a: np.broadcast_to(np.asarray(a, float), n)  # noqa: E731
    gain, sim = b(omega) / b(relax), b(simulate)
    pct_all, ks_all, mus_all, muk_all = b(upct), b(kstack), b(mus), b(muk)
    cap_all = None if cap is None else b(cap) * dt / iterations
    pair = COMBINE[combine]
    count, deepest, total = np.zeros(n, int), np.zeros(n), 0.0
    if rolling is not None:
        w_ = np.asarray(rolling["w"], float).copy()
        inv = np.where(rolling["inertia"] > 0, 1.0 / np.maximum(rolling["inertia"], 1e-30), 0.0)
        mur_all = b(rolling.get("mu_r", 0.0))
    for i, j in order:
        delta = x[i] - x[j]
        d = np.linalg.norm(delta)
        o = r[i] + r[j] - d
        if not (d > 1e-5 and o > 1e-5):
            continue
        nrm = delta / d
        pct = 0.5 * (pct_all[i] + pct_all[j])
        w = pbd_weight(m[i], m[j], u[i], u[j], pct)
        f = 0.5 * (gain[i] + gain[j])
        fa, fb = f * sim[i], f * sim[j]
        oc, shift = o, np.zeros(3)
        if cap_all is not None:
            before = max(r[i] + r[j] - np.linalg.norm(prev[i] - prev[j]), 0.0)
            oc = min(o, max(o - before, 0.0) + min(cap_all[i], cap_all[j]))
            for k, s in ((i, fa * (1 - w)), (j, -fb * w)):
                x[k] += s * (o - oc) * nrm
                prev[k] += s * (o - oc) * nrm
        dxi, dxj = (1 - w) * oc * nrm, -w * oc * nrm
        ks = 0.5 * (ks_all[i] + ks_all[j])
        if ks:
            ws = pbd_weight(m[i], m[j] * np.exp(-ks * (x[j][2] - x[i][2])), u[i], u[j], pct)
            shift = (w - ws) * o * nrm
        smu, kmu = pair(mus_all[i], mus_all[j]), pair(muk_all[i], muk_all[j])
        rel = (x[i] - prev[i]) - (x[j] - prev[j])
        dtan = rel - rel.dot(nrm) * nrm
        if rolling is not None:
            fi = 1 - pct if u[i] and not u[j] else 1.0
            fj = 1 - pct if u[j] and not u[i] else 1.0
            a = 1 / m[i] + 1 / m[j]
            ci, cj = fi * inv[i], fj * inv[j]
            pn = o / a
            slip = dtan - dt * np.cross(r[i] * w_[i] + r[j] * w_[j], nrm)
            ls = np.linalg.norm(slip)
            if ls > 0:
                total_w = a + r[i] ** 2 * ci + r[j] ** 2 * cj
                p = -slip / total_w if ls < smu * pn * total_w else \
                    -slip * min(kmu * pn / ls, 1 / total_w)
                dxi, dxj = dxi + (1 - w) * a * p, dxj - w * a * p
                w_[i] += fa * ci * -r[i] * np.cross(nrm, p) / dt
                w_[j] += fb * cj * -r[j] * np.cross(nrm, p) / dt
            rmu = pair(mur_all[i], mur_all[j])
            relw = w_[i] - w_[j]
            sr = np.linalg.norm(relw)
            if rmu > 0 and sr > 0 and ci + cj > 0:
                most = rmu * r[i] * r[j] / (r[i] + r[j]) * pn / dt
                turn = min(sr / (ci + cj), most) * relw / sr
                w_[i] -= fa * ci * turn
                w_[j] += fb * cj * turn
        else:
            lt = np.linalg.norm(dtan)
            if lt > 0 and (smu > 0 or kmu > 0):
                slide = dtan if lt < smu * o else dtan * min(kmu * o / lt, 1.0)
                dxi, dxj = dxi - (1 - w) * slide, dxj + w * slide
        x[i] += fa * (dxi + shift)
        prev[i] += fa * shift
        x[j] += fb * (dxj + shift)
        prev[j] += fb * shift
        for k in (i, j):
            count[k] += 1
            deepest[k] = max(deepest[k], o)
        total += 2 * o
    moved = (count > 0) & (sim > 0)
    new_v[moved] = (x[moved] - prev[moved]) / dt
    new_v[moved & np.asarray(u, bool)] = 0.0
    if per is not None:
        per["count"], per["worst"], per["total"] = count, deepest, total
    if rolling is not None:
        rolling["w"] = w_
    return x, new_v, prev, int(count.sum()), float(deepest.max(initial=0.0))


def rotate(q, x):
    """x turned by the unit quaternion q [x, y, z, w] (either may be a stack)."""
    qv, w = q[..., :3], q[..., 3:]
    t = 2.0 * np.cross(qv, x)
    return x + w * t + np.cross(qv, t)


def box_sdf(p, half):
    """Signed distance and unit gradient of a box of half extents `half` at the origin."""
    q = np.abs(p) - half
    out = np.maximum(q, 0.0)
    lo = np.linalg.norm(out)
    sign = np.where(p >= 0, 1.0, -1.0)
    if lo > 0:
        return lo, sign * out / lo
    a = int(np.argmax(q))
    g = np.zeros(3)
    g[a] = sign[a]
    return q[a], g


def cylinder_sdf(p, radius, half):
    """Signed distance and unit gradient of a z-axis cylinder at the origin."""
    rho = np.hypot(p[0], p[1])
    radial = np.array([p[0] / rho, p[1] / rho, 0.0]) if rho > 1e-9 else np.array([1.0, 0, 0])
    axial = np.array([0, 0, 1.0 if p[2] >= 0 else -1.0])
    q0, q1 = rho - radius, abs(p[2]) - half
    if q0 > 0 and q1 > 0:
        s = np.hypot(q0, q1)
        return s, (q0 * radial + q1 * axial) / s
    return max(q0, q1), axial if q1 > q0 else radial


def capsule_sdf(p, a, b, radius):
    """Signed distance and unit gradient of the capsule a-b of `radius`."""
    ab = b - a
    t = np.clip((p - a) @ ab / (ab @ ab), 0, 1)
    delta = p - (a + t * ab)
    d = np.linalg.norm(delta)
    return d - radius, delta / d


def sheet_point(kind, p, shape):
    """The point of a thin sheet (its frame) closest to p: "rectangles" (shape: half
    sizes), "discs" (radius, hole), "funnels" (bottom radius, top radius, half height)."""
    if kind == "rectangles":
        return np.array([np.clip(p[0], -shape[0], shape[0]), np.clip(p[1], -shape[1], shape[1]), 0])
    rho = np.hypot(p[0], p[1])
    radial = np.array([p[0] / rho, p[1] / rho, 0.0])
    if kind == "discs":
        return np.clip(rho, shape[1], shape[0]) * radial
    a, b = np.array([shape[0], -shape[2]]), np.array([shape[1], shape[2]])
    t = np.clip((np.array([rho, p[2]]) - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
    m = a + t * (b - a)
    return m[0] * radial + np.array([0, 0, m[1]])
