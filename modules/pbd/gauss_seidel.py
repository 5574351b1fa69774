"""The Gauss-Seidel solve (solver "gauss_seidel"): each contact resolved once per
iteration, whole, on both spheres, from their current positions, in a fixed sweep of
the grid's cells over the snapshot (then written back to the particles).

xi += f (1 - w) o n, xj -= f w o n; friction's correction t as -f (1 - w) t on i and
+f w t on j, rolling's impulse p as +p / mi and -p / mj with both spins turned (the
laws, with the pair's mean unyielding percentage); the cap's rest and stack scaling's
excess move x and Previous.Position of both; f is the mean of the two spheres' omega /
relaxation_amount (0 for a sphere that does not simulate).

The sweep: a particle with the later ones of its cell and of 13 cells around it (a half
shell: the cell above, and at z - 1 .. z + 1 the cells (x + 1, y), (x, y + 1),
(x + 1, y + 1), (x + 1, y - 1)). On the CPU in slabs of one x, each column of cells (y)
bottom up, the even slabs in parallel, then the odd ones (a slab writes itself and the
next); on a GPU by columns (x, y) in six colours (x mod 2, y mod 3). No two threads of a
colour write one particle, so the result does not depend on the thread count. Nothing
is averaged and a stack's correction climbs its whole column in one sweep, keeping each
contact's momentum. The grid is stored z fastest (columns) where every call on it
allows: the half shell is then 5 runs of places, the same contacts in the same order as
14 cells of a grid in rows, bitwise.
"""

import math

from ..api import FLOAT, INT, Block, Piece, ti
from . import followups, laws, snapshot


def per_place(s, names, kind, value):
    """ti.func(k): value(j) of the particle j at place k — from the parameter block where
    every input it reads is a literal (one value for all), else snapshotted per place
    each iteration (returned as (field, value) for the gather)."""
    if all(s.module.literal(n) is not None for n in names):
        @ti.func
        def same(k):
            return value(0)
        return same, None
    field = s.snap(kind)

    @ti.func
    def placed(k):
        return field[k]
    return placed, (field, value)


class Places:
    """The Gauss-Seidel solve's inputs per place, its contact counts and deepest
    overlaps (gathered with the snapshot)."""

    def __init__(self, s):
        omega, relax, simulate = s.omega, s.relax, s.simulate

        @ti.func
        def gain_of(j):  # a contact's correction is scaled by its spheres' mean gain
            return omega(j) / relax(j)

        @ti.func
        def simulates(j):
            return ti.cast(simulate(j), ti.i32)

        self.gain, gain_s = per_place(s, ("sor_omega", "relaxation_amount"), FLOAT, gain_of)
        self.gpct, gpct_s = per_place(s, ("unyielding_mass_percentage",), FLOAT, s.upct)
        self.gks, gks_s = per_place(s, ("stack_mass_scaling",), FLOAT, s.kstack)
        self.gsim, gsim_s = per_place(s, ("simulate",), INT, simulates)
        self.snapped = [x for x in (gain_s, gpct_s, gks_s, gsim_s) if x is not None]
        self.gcount = s.snap(INT)  # contacts this iteration, and the deepest (if an output)
        self.gworst = s.snap(FLOAT) if s.deepest else None
        # Previous.Position moves only with the depenetration cap or stack scaling
        self.shifts = s.capped_speed or (s.general and s.module.literal("stack_mass_scaling") != 0.0)


def make_pair(s, p):
    """ti.func(ka, kb, xi, previ, wi, h, tally): contact (ka, kb), resolved whole on both
    spheres: xi, previ, wi are ka's (kept in registers by its cell's walk), kb's are
    updated in place. tally: its slab's touching pairs, deepest and summed overlap."""
    sx, sr, sm, su, sprev, scap, smus, smuk, sw, sinv, smur = (
        s.sx, s.sr, s.sm, s.su, s.sprev, s.scap, s.smus, s.smuk, s.sw, s.sinv, s.smur)
    capped_speed, general, rolling, deepest = s.capped_speed, s.general, s.rolling, s.deepest
    any_friction, fcombine = s.any_friction, s.fcombine
    gain, gpct, gks, gsim, gcount, gworst, shifts = p.gain, p.gpct, p.gks, p.gsim, p.gcount, \
        p.gworst, p.shifts
    weight = snapshot.weight(s)
    correction, overlap_at, capped_overlap = laws.correction, laws.overlap_at, laws.capped_overlap
    tangential, coulomb = laws.tangential, laws.coulomb

    @ti.func
    def gs_pair(ka, kb, xi, previ, wi, h, tally):
        xj = sx[kb]
        delta = xi - xj
        ri, rj = sr[ka], sr[kb]
        d, o = 0.0, -1.0  # the sqrt for candidates within reach only: one past
        if delta.norm_sqr() < (ri + rj) * (ri + rj) * 1.001:  # it (d > ri + rj by
            d = delta.norm()  # far more than rounding) fails the test anyway
            o = ri + rj - d
        if d > 1e-5 and o > 1e-5:
            n = delta / d
            mi, mj, ui, uj = sm[ka], sm[kb], su[ka] != 0, su[kb] != 0
            pct = 0.5 * (gpct(ka) + gpct(kb))
            w = weight(mi, mj, ui, kb, pct)
            f = 0.5 * (gain(ka) + gain(kb))
            fa, fb = f * ti.cast(gsim(ka), ti.f32), f * ti.cast(gsim(kb), ti.f32)
            oc = o
            shift = ti.Vector([0.0, 0.0, 0.0])  # moves x and Prev of both alike
            if ti.static(capped_speed):  # as the Jacobi contact's cap; the rest
                before = overlap_at(ri, rj, previ, sprev[kb])  # moves x and Prev
                oc = capped_overlap(o, before, scap[ka], scap[kb])
                previ += fa * (1.0 - w) * (o - oc) * n
                sprev[kb] = sprev[kb] - fb * w * (o - oc) * n
                xi += fa * (1.0 - w) * (o - oc) * n
                xj -= fb * w * (o - oc) * n
            dxi, dxj = correction(w, oc, n), -w * oc * n
            if ti.static(general):
                ks = 0.5 * (gks(ka) + gks(kb))
                if ks != 0.0:  # the scaled split's excess: the pair shifted
                    ws = weight(mi, mj * ti.exp(-ks * (xj[2] - xi[2])), ui, kb, pct)
                    shift = (w - ws) * o * n
                if ti.static(rolling) or any_friction[None] != 0:
                    smu, kmu = fcombine(smus[ka], smus[kb]), fcombine(smuk[ka], smuk[kb])
                    dt_ = tangential((xi - previ) - (xj - sprev[kb]), n)
                    if ti.static(rolling):
                        wj = sw[kb]
                        dxi, dxj, wi, wj = pair_rolling(
                            n, dt_, o, w, ri, rj, mi, mj, ui, uj, pct, fa, fb, sinv[ka],
                            sinv[kb], wi, wj, h, smu, kmu, fcombine(smur[ka], smur[kb]),
                            dxi, dxj)
                        sw[kb] = wj
                    else:
                        lt = dt_.norm()
                        if lt > 0.0:
                            slide = coulomb(dt_, lt, smu, kmu, o)
                            dxi -= (1.0 - w) * slide
                            dxj += w * slide
            xi += fa * (dxi + shift)
            sx[kb] = xj + fb * (dxj + shift)
            if ti.static(shifts):
                previ += fa * shift
                sprev[kb] = sprev[kb] + fb * shift
            # plain read-modify-writes, not atomics: no other thread writes these
            # places (the slabs' colours), and Mesa's lavapipe miscompiles an
            # atomic inside a loop of a task (docs/NOTES.md)
            gcount[ka] = gcount[ka] + 1
            gcount[kb] = gcount[kb] + 1
            if ti.static(deepest):
                gworst[ka] = ti.max(gworst[ka], o)
                gworst[kb] = ti.max(gworst[kb], o)
            tally = ti.Vector([tally[0] + 1.0, ti.max(tally[1], o), tally[2] + o])
        return xi, previ, wi, tally
    return gs_pair


@ti.func
def pair_rolling(n, dt_, o, w, ri, rj, mi, mj, ui, uj, pct, fa, fb, inv_i, inv_j, wi, wj, h,
                 smu, kmu, rmu, dxi, dxj):
    """laws.rolling_friction for a pair resolved whole: the impulse p on both spheres'
    positions (+(1 - w) A p on i, -w A p on j) and spins (scaled by their gains fa, fb),
    then rolling resistance on both."""
    fi, fj = 1.0, 1.0  # an unyielding sphere turns as little
    if uj and not ui:
        fj = 1.0 - pct
    elif ui and not uj:
        fi = 1.0 - pct
    a = 1.0 / mi + 1.0 / mj
    ci, cj = fi * inv_i, fj * inv_j
    pn = o / a
    slip = dt_ - h * (ri * wi + rj * wj).cross(n)
    ls = slip.norm()
    if ls > 0.0:
        total = a + ri * ri * ci + rj * rj * cj
        pimp = -slip / total
        if ls >= smu * pn * total:
            pimp = -slip * ti.min(kmu * pn / ls, 1.0 / total)
        dxi += (1.0 - w) * a * pimp
        dxj -= w * a * pimp
        wi += fa * ci * (-ri) * n.cross(pimp) / h
        wj += fb * cj * (-rj) * n.cross(pimp) / h
    if rmu > 0.0:
        relw = wi - wj
        sr_ = relw.norm()
        if sr_ > 0.0 and ci + cj > 0.0:
            most = rmu * (ri * rj / (ri + rj)) * pn / h
            turn = ti.min(sr_ / (ci + cj), most) * relw / sr_
            wi -= fa * ci * turn
            wj += fb * cj * turn
    return dxi, dxj, wi, wj


def make_cell_walk(s, gs_pair):
    """ti.func(cx, cy, cz, tally): cell (cx, cy, cz): the contacts of each of its particles
    with the later ones of its cell and of the 13 cells of the half shell, each resolved
    once. Writes the columns x .. x + 1, y - 1 .. y + 1."""
    g, capped, sx, sprev, sw, rolling, dt = s.g, s.capped, s.sx, s.sprev, s.sw, s.rolling, s.dt
    nx, ny, nz = g.dims
    runs = g.columns and not capped  # a capped cell's places are not a run

    @ti.func
    def cell_range(c):
        """The places of cell c (a capped grid's cell keeps its first count)."""
        lo = g.start[c]
        hi = g.start[c + 1]
        if ti.static(capped):
            hi = lo + g.count[c]
        return lo, hi

    @ti.func
    def cell_walk(cx, cy, cz, tally):
        lo, hi = cell_range(g.linear(ti.Vector([cx, cy, cz])))
        for ka in range(lo, hi):
            xi, previ = sx[ka], sprev[ka]
            wi = ti.Vector([0.0, 0.0, 0.0])
            if ti.static(rolling):
                wi = sw[ka]
            h = dt(g.own(ka))
            for seg in range(ti.static(5 if runs else 14)):
                s0, s1 = ka + 1, hi  # seg 0: the later places of its cell
                if ti.static(runs):  # and of the cell above; then a run
                    if seg == 0:  # of 3 cells (z - 1 .. z + 1) each
                        if cz + 1 < nz:  # (a cell ends where the next starts)
                            s1 = g.start[g.linear(ti.Vector([cx, cy, cz + 1])) + 1]
                    else:
                        x, y = cx + 1, cy  # (x + 1, y), (x, y + 1),
                        if seg == 2:  # (x + 1, y + 1), (x + 1, y - 1)
                            x, y = cx, cy + 1
                        elif seg == 3:
                            y = cy + 1
                        elif seg == 4:
                            y = cy - 1
                        s0, s1 = 0, 0
                        if x < nx and 0 <= y and y < ny:
                            s0 = g.start[g.linear(ti.Vector([x, y, ti.max(cz - 1, 0)]))]
                            s1 = g.start[g.linear(
                                ti.Vector([x, y, ti.min(cz + 1, nz - 1)])) + 1]
                elif seg > 0:
                    dx, dy, dz = 0, 0, 1  # seg 1: the cell above
                    if seg > 1:  # then 4 cells at z - 1, z and z + 1 each
                        grp = (seg - 2) // 3
                        dz = (seg - 2) % 3 - 1
                        dx, dy = 1, 0
                        if grp == 1:
                            dx, dy = 0, 1
                        elif grp == 2:
                            dx, dy = 1, 1
                        elif grp == 3:
                            dx, dy = 1, -1
                    x, y, z = cx + dx, cy + dy, cz + dz
                    s0, s1 = 0, 0
                    if x < nx and 0 <= y and y < ny and 0 <= z and z < nz:
                        s0, s1 = cell_range(g.linear(ti.Vector([x, y, z])))
                for kb in range(s0, s1):
                    xi, previ, wi, tally = gs_pair(ka, kb, xi, previ, wi, h, tally)
            sx[ka], sprev[ka] = xi, previ
            if ti.static(rolling):
                sw[ka] = wi
        return tally
    return cell_walk


def columns_of(a, n, stride):
    return (n - a + stride - 1) // stride


def sweeps(s, cell_walk) -> list:
    """The sweep's blocks, one a colour: slabs of one x on the CPU, columns on a GPU."""
    g, contacts, max_overlap, overlap_sum = s.g, s.contacts, s.max_overlap, s.overlap_sum
    nx, ny, nz = g.dims

    @ti.func
    def count_tally(tally):
        if tally[0] > 0.0:  # a touching pair counts twice, as the Jacobi's
            ti.atomic_add(contacts[None], 2 * ti.cast(tally[0], ti.i32))
            ti.atomic_max(max_overlap[None], tally[1])
            ti.atomic_add(overlap_sum[None], 2 * ti.cast(tally[2] * 1e7, ti.i64))

    def slab_walk(a):
        """ti.func(q), the CPU's sweep: a slab of cells of one x = a mod 2 (task q takes
        the (q hop mod n)-th), column by column (y), each bottom to top, its cells walked
        in turn (cell_walk): a stack's contacts from its foot up. A slab writes slabs x
        and x + 1; those of one colour (x mod 2) are 2 apart, so no two threads write one
        particle, whatever the thread count."""

        # task q takes slab q * hop mod n: Taichi hands a thread its tasks in one run,
        # and a bed fills a run of neighbouring slabs (docs/NOTES.md)
        n = slabs_of(a)
        hop = next(h for h in range(max(1, round(0.618 * n)), n + 1) if math.gcd(h, n) == 1)

        @ti.func
        def walk(q):
            cx = a + 2 * ((q * hop) % n)
            tally = ti.Vector([0.0, 0.0, 0.0])
            for cy, cz in ti.ndrange(ny, nz):
                tally = cell_walk(cx, cy, cz, tally)
            count_tally(tally)
        return walk

    def column_walk(a, b):
        """ti.func(q), a GPU backend's sweep: a column of cells (x, y), x = a mod 2 and
        y = b mod 3 (task q the q-th), bottom to top. A column writes columns x .. x + 1,
        y - 1 .. y + 1; those of one colour are 2 apart in x or 3 in y, so no two threads
        write one particle. Six colours, one launch each: a thread's loops stay short (a
        GPU thread walks one column, not a slab, and a software driver caps a thread's
        loop iterations: docs/NOTES.md)."""
        n_y = columns_of(b, ny, 3)

        @ti.func
        def walk(q):
            cx, cy = a + 2 * (q // n_y), b + 3 * (q % n_y)
            tally = ti.Vector([0.0, 0.0, 0.0])
            for cz in range(nz):
                tally = cell_walk(cx, cy, cz, tally)
            count_tally(tally)
        return walk

    def slabs_of(a):
        return columns_of(a, nx, 2)

    if s.ctx.on_gpu:
        return [Block(column_walk(a, b), slabs_of(a) * columns_of(b, ny, 3))
                for a in range(2) for b in range(3)
                if slabs_of(a) * columns_of(b, ny, 3) > 0]
    return [Block(slab_walk(a), slabs_of(a), spread=True) for a in range(2)
            if slabs_of(a) > 0]


def write_back(s, p):
    """ti.func(k): the solved snapshot back to the particles (those with a contact this
    iteration), their velocities, sleep and the outputs."""
    g, base, P, Prev, V, W, sx, sprev, su, sw, dt = s.g, s.base, s.P, s.Prev, s.V, s.W, s.sx, \
        s.sprev, s.su, s.sw, s.dt
    rolling, deepest, gcount, gworst, gsim = s.rolling, s.deepest, p.gcount, p.gworst, p.gsim
    sleep, record = followups.sleep(s), snapshot.record(s)

    @ti.func
    def gs_write(k):
        if k < g.start[g.n_cells]:
            j = g.own(k)
            count = gcount[k]
            if count > 0 and gsim(k) != 0:
                xi, previ = sx[k], sprev[k]
                xi, asleep = sleep(xi, previ, j)
                P[j], Prev[j] = xi, previ
                V[j] = (xi - previ) / dt(j)
                if su[k] != 0:  # the seed: ConstraintCount > 0 && IsMobile
                    V[j] = ti.Vector([0.0, 0.0, 0.0])
                if ti.static(rolling):
                    W[j] = sw[k]
                    if asleep:
                        W[j] = ti.Vector([0.0, 0.0, 0.0])
            worst = 0.0
            if ti.static(deepest):
                worst = gworst[k]
            record(j, count, ti.Vector([worst, 0.0]))
        else:  # in no cell (outside the grid, or dead): no contact
            record(g.sorted[k] - base, 0, ti.Vector([0.0, 0.0]))
    return gs_write


def piece(s) -> Piece:
    """The Gauss-Seidel iteration, blocks only (no fused body): reset, flags, gather, the
    sweep's colours, the write-back; restitution and the mean overlap after."""
    p = Places(s)
    phases = sweeps(s, make_cell_walk(s, make_pair(s, p)))
    gs_write = write_back(s, p)
    pre = [Block(snapshot.reset(s), 1)] + ([Block(snapshot.find_flags(s))] if s.flags else []) \
        + [Block(snapshot.gather(s, p.snapped, p.gcount, p.gworst), s.every)] + phases \
        + [Block(gs_write, s.every)]
    return Piece(pre=pre, post=followups.post(s))
