"""The Jacobi solve (Niagara's): every particle sums its contacts with the snapshot's
neighbours, averages them over its contact count and moves once per iteration.

For every neighbour j with d = |xi - xj| > 1e-5 and overlap o = ri + rj - d > 1e-5,
offset += (1 - w) o n (laws.correction), less friction's (laws.coulomb, or
laws.rolling_friction for turning spheres); then a particle with count > 0 contacts
moves by xi += omega * offset / (count * relaxation_amount) and takes
Velocity = (xi - Previous.Position) / dt (an unyielding one with a contact: 0).

Two copies of the contact: the general one (friction, stack mass scaling, the
depenetration cap, rolling) and the fast one compiled without them for while they are
0 everywhere; the fast one without the cap and with particle averaging adds its
contact test's outcome by selects instead of a branch (BRANCH_FREE: the same sums,
bitwise, a test holds it).
"""

from ..api import Block, Piece, ti
from . import followups, laws, neighbours, snapshot

BRANCH_FREE = True  # the fast contact without a branch on its contact test


def part(s):
    """ti.func(f, x): x, times this contact's share under pair averaging (else as it is)."""
    pairwise = s.pairwise

    @ti.func
    def part(f, x):
        r = x
        if ti.static(pairwise):
            r = x * f
        return r
    return part


def make_contact(s, general: bool):
    """One neighbour's contribution. `general` compiles friction, stack mass scaling and
    the depenetration cap in; the fast copy, used while friction and scaling are 0
    everywhere, leaves them out (with them 0 they change nothing)."""
    capped_speed, pairwise, rolling = s.capped_speed, s.pairwise, s.rolling
    branch_free = BRANCH_FREE and not general and not capped_speed and not pairwise
    sx, sr, sm, su, sprev, scap, smus, smuk, sw, sinv, smur = (
        s.sx, s.sr, s.sm, s.su, s.sprev, s.scap, s.smus, s.smuk, s.sw, s.sinv, s.smur)
    g, scount, any_friction, fcombine = s.g, s.scount, s.any_friction, s.fcombine
    weight, share_of = snapshot.weight(s), part(s)
    correction, overlap_at, capped_overlap = laws.correction, laws.overlap_at, laws.capped_overlap
    tangential, rolling_friction = laws.tangential, laws.rolling_friction

    @ti.func
    def contact(xi, di, ri, mi, ui, k, pct, s_mu, k_mu, ks, cap, ci, roll, offset, shift,
                spin, count, worst):
        xj = sx[k]
        delta = xi - xj
        d = delta.norm()
        o = ri + sr[k] - d
        hit = d > 1e-5 and o > 1e-5
        if ti.static(branch_free):
            # the same sums without a branch on the contact test (docs/benchmarks.md)
            w = weight(mi, sm[k], ui, k, pct)
            share = ti.select(hit, (1.0 - w) * o, 0.0)
            offset += share * (delta / ti.max(d, 1e-5))
            count += ti.select(hit, 1, 0)
            depth = ti.select(hit, o, 0.0)
            worst = ti.Vector([ti.max(worst[0], depth), worst[1] + depth])
        elif hit:
            w = weight(mi, sm[k], ui, k, pct)
            n = delta / d
            f = 1.0  # pair averaging: this contact's share, 1 / the larger count
            if ti.static(pairwise):
                f = 1.0 / ti.max(ci, ti.cast(scount[g.sorted[k]], ti.f32))
            oc = o
            if ti.static(capped_speed):
                # of the overlap the pair had before this step at most `cap` per
                # iteration makes velocity (what this step's motion adds: all of
                # it); the rest is resolved too, moving x and Prev together
                before = overlap_at(ri, sr[k], xi - di, sprev[k])
                oc = capped_overlap(o, before, cap, scap[k])
                shift += share_of(f, correction(w, o - oc, n))
            offset += share_of(f, correction(w, oc, n))
            if ti.static(general):
                if ks != 0.0:  # the scaled split's excess moves x and Prev together
                    ws = weight(mi, sm[k] * ti.exp(-ks * (xj[2] - xi[2])), ui, k, pct)
                    shift += share_of(f, (w - ws) * o * n)
                if ti.static(rolling) or any_friction[None] != 0:
                    smu = fcombine(s_mu, smus[k])
                    kmu = fcombine(k_mu, smuk[k])
                    dt_ = tangential(di - (xj - sprev[k]), n)
                    if ti.static(rolling):
                        o0, s0 = offset, spin
                        rmu = fcombine(roll[5], smur[k])
                        offset, spin = rolling_friction(
                            n, dt_, o, w, ri, mi, ui, ti.Vector([roll[0], roll[1], roll[2]]),
                            roll[3], sr[k], sm[k], su[k] != 0, sw[k], sinv[k], roll[4], pct,
                            smu, kmu, rmu, offset, spin)
                        if ti.static(pairwise):
                            offset, spin = o0 + f * (offset - o0), s0 + f * (spin - s0)
                    else:
                        lt = dt_.norm()
                        if lt > 0.0:
                            # laws.coulomb, written out: through a call its sums round otherwise
                            if lt < smu * o:  # sticks
                                offset -= share_of(f, (1.0 - w) * dt_)
                            else:
                                offset -= share_of(f, (1.0 - w) * dt_ * ti.min(kmu * o / lt, 1.0))
            count += 1
            worst = ti.Vector([ti.max(worst[0], o), worst[1] + o])  # deepest, sum
        return offset, shift, spin, count, worst, o
    return contact


def make_solve(s):
    """ti.func(i): particle i's iteration: its contacts' sums (the general or the fast
    contact, from its list or the scan), then its move, velocity, sleep and outputs."""
    g, base, P, Prev, V, W = s.g, s.base, s.P, s.Prev, s.V, s.W
    radius, mass, unyielding, upct, mus, muk, kstack = s.radius, s.mass, s.unyielding, s.upct, \
        s.mus, s.muk, s.kstack
    cap_speed, dt, per_iteration, inertia, mur = s.cap_speed, s.dt, s.per_iteration, \
        s.inertia, s.mur
    relax, omega, simulate, scount = s.relax, s.omega, s.simulate, s.scount
    contacts, max_overlap, overlap_sum, any_friction = s.contacts, s.max_overlap, \
        s.overlap_sum, s.any_friction
    pairwise, capped_speed, rolling, general, fast = s.pairwise, s.capped_speed, s.rolling, \
        s.general, s.fast
    general_sum = neighbours.make_segment_sum(s, make_contact(s, True))
    fast_sum = neighbours.make_fast_sum(s, make_contact(s, False))
    sleep, record = followups.sleep(s), snapshot.record(s)

    @ti.func
    def solve(i):
        c = g.cell[base + i]
        count = 0
        worst = ti.Vector([0.0, 0.0])
        if c >= 0:
            xi, previ = P[i], Prev[i]
            ri, mi, ui = radius(i), mass(i), unyielding(i) != 0
            pct, s_mu, k_mu, ks = upct(i), mus(i), muk(i), kstack(i)
            cap = 0.0
            ci = 1.0  # pair averaging: its count from the counting pass
            if ti.static(pairwise):
                ci = ti.cast(scount[base + i], ti.f32)
            if ti.static(capped_speed):
                cap = cap_speed(i) * dt(i) * per_iteration
            di = xi - previ
            cc = g.unlinear(c)
            offset = ti.Vector([0.0, 0.0, 0.0])
            shift = ti.Vector([0.0, 0.0, 0.0])
            spin = ti.Vector([0.0, 0.0, 0.0])
            roll = ti.Vector([0.0] * 6)
            if ti.static(rolling):
                wi, ii = W[i], inertia(i)
                roll = ti.Vector([wi[0], wi[1], wi[2], 1.0 / ii if ii > 0.0 else 0.0, dt(i),
                                  mur(i)])
            args = (i, cc, xi, di, ri, mi, ui, pct, s_mu, k_mu, ks, cap, ci, roll)
            if ti.static(rolling):  # one copy: turning spheres take the general one
                offset, shift, spin, count, worst = general_sum(*args)
            elif ti.static(not general):
                offset, shift, spin, count, worst = fast_sum(*args)
            elif ti.static(not fast):
                offset, shift, spin, count, worst = general_sum(*args)
            else:  # the two contacts list alike: either reads the other's list
                if any_friction[None] != 0 or ks != 0.0:
                    offset, shift, spin, count, worst = general_sum(*args)
                else:
                    offset, shift, spin, count, worst = fast_sum(*args)
            if count > 0:
                ti.atomic_add(contacts[None], count)
                ti.atomic_max(max_overlap[None], worst[0])
                ti.atomic_add(overlap_sum[None], ti.cast(worst[1] * 1e7, ti.i64))
                if simulate(i):
                    share = count * relax(i)  # the seed's xi += offset / (count * relax)
                    if ti.static(pairwise):  # each contact already divided by its count
                        share = relax(i)
                    if ti.static(capped_speed) or ks != 0.0:  # a shift moves where it
                        xi += omega(i) * shift / share           # came from too
                        previ += omega(i) * shift / share
                        Prev[i] = previ
                    xi += omega(i) * offset / share
                    xi, asleep = sleep(xi, previ, i)
                    P[i] = xi
                    if ti.static(rolling):
                        if asleep:
                            W[i] = ti.Vector([0.0, 0.0, 0.0])
                        else:
                            W[i] += omega(i) * spin / share
                    V[i] = (xi - previ) / dt(i)
                    if ui:  # the seed: ConstraintCount > 0 && IsMobile
                        V[i] = ti.Vector([0.0, 0.0, 0.0])
        record(i, count, worst)
    return solve


def count_contacts(s):
    """ti.func(k), pair averaging: each particle's contacts in the snapshot (the solve's
    test), before any particle divides by them."""
    g, base, sx, sr, scount = s.g, s.base, s.sx, s.sr, s.scount

    @ti.func
    def touching(k, q, dv, c):
        """The solve's contact test in the snapshot, counted."""
        d = (sx[k] - sx[q]).norm()
        if d > 1e-5 and sr[k] + sr[q] - d > 1e-5:
            c += 1
        return dv, c

    count_around = neighbours.around(s, touching)

    @ti.func
    def count_contacts(k):
        i = g.own(k)
        if i >= 0:
            _, c = count_around(k, g.unlinear(g.cell[base + i]), ti.Vector([0.0, 0.0, 0.0]), 0)
            scount[base + i] = c
    return count_contacts


def piece(s) -> Piece:
    """The Jacobi iteration: reset, flags, gather, the lists' decision and pair
    averaging's counts before the fused per-particle solve; restitution and the mean
    overlap after."""
    solve = make_solve(s)
    every = s.every
    pre = [Block(snapshot.reset(s), 1)] + ([Block(snapshot.find_flags(s))] if s.flags else []) \
        + [Block(snapshot.gather(s), every)] \
        + ([Block(s.lists.decide(), 1)] if s.lists.on else []) \
        + ([Block(count_contacts(s), every)] if s.pairwise else [])
    return Piece(body=solve, pre=pre, post=followups.post(s), order=None if s.g.shared
                 else s.g.sorted)
