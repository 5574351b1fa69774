"""The contact laws, each a small ti.func of plain values (no fields), shared by the
Jacobi and Gauss-Seidel solves and tested on their own against numpy
(tests/modules/test_pbd_laws.py). A solver reads its particles, calls these, and
accumulates the results; the order of each law's float operations is part of the
result (fast-math rounds a reordered expression otherwise), so a law is used as it is.
"""

from ..api import ti

_COMBINE = {"average": 0, "min": 1, "multiply": 2, "max": 3}


def combiner(mode: str):
    """A ti.func(a, b): one coefficient for a pair from its two particles' (Unreal's
    physical materials' combine modes: average, min, multiply, max), so that a contact
    has one coefficient for both spheres and keeps momentum."""
    m = _COMBINE[mode]

    @ti.func
    def combined(a, b):
        r = 0.5 * (a + b)
        if ti.static(m == 1):
            r = ti.min(a, b)
        elif ti.static(m == 2):
            r = a * b
        elif ti.static(m == 3):
            r = ti.max(a, b)
        return r
    return combined


@ti.func
def mass_weight(mi, mj):
    """w = mi / (mi + mj): the share of a contact's correction its other sphere takes."""
    return mi / (mi + mj)


@ti.func
def unyielding_lerp(w, ui, uj, pct):
    """w moved toward 0 by pct when only j is unyielding (i gives way), toward 1 when only
    i is (Niagara's unyielding_mass_percentage)."""
    if uj and not ui:
        w += (0.0 - w) * pct
    elif ui and not uj:
        w += (1.0 - w) * pct
    return w


@ti.func
def correction(w, o, n):
    """Position correction of sphere i for overlap o along n: (1 - w) o n."""
    return (1.0 - w) * o * n


@ti.func
def overlap_at(ri, rj, xi, xj):
    """ri + rj - |xi - xj|: the overlap of two spheres at xi and xj (negative: apart)."""
    return ri + rj - (xi - xj).norm()


@ti.func
def capped_overlap(o, before, cap_i, cap_j):
    """The depenetration cap (PhysX's maxDepenetrationVelocity): of overlap o, what this
    step's motion made (o - before) in full, plus at most the pair's smaller cap of the
    overlap it had before the step. The rest, o minus this, is resolved in position
    without velocity (a shift of Position and Previous.Position)."""
    return ti.min(o, ti.max(o - ti.max(before, 0.0), 0.0) + ti.min(cap_i, cap_j))


@ti.func
def tangential(rel, n):
    """Dt = D - (D.n) n: the tangential part of the relative displacement D."""
    return rel - rel.dot(n) * n


@ti.func
def coulomb(dt_, lt, smu, kmu, o):
    """Friction's position correction for the slip Dt (|Dt| = lt) of a contact of overlap
    o (Macklin et al. 2014, eqs. 23-24), before its split between the two spheres: Dt
    whole while |Dt| < mu_s o (it sticks), else Dt min(mu_k o / |Dt|, 1). The Jacobi
    contact writes it out per sphere, (1 - w) Dt .. (the same rule; through a call its
    sums would round otherwise)."""
    slide = dt_
    if lt >= smu * o:
        slide = dt_ * ti.min(kmu * o / lt, 1.0)
    return slide


@ti.func
def rolling_friction(n, dt_, o, w, ri, mi, ui, wi, inv_i, rj, mj, uj, wj, inv_j, h, pct, smu,
                     kmu, rmu, offset, spin):
    """Friction on the slip of the contact points, its impulse shared between the pair's
    positions and spins, and rolling resistance: returns sphere i's offset and spin with
    this contact's added.

    D = Dt - h (ri wi + rj wj) x n; with A = 1/mi + 1/mj and W = A + ri^2/Ii + rj^2/Ij
    (inv: 1/I, 0 does not turn), p = -D / W sticks when |D| < mu_s (o / A) W, else
    p = -D min(mu_k (o / A) / |D|, 1 / W); offset += (1 - w) A p, wi += -ri n x p / (Ii h).
    Rolling resistance rmu: at most the torque rmu r* N (r* = ri rj / (ri + rj),
    N = o / (A h)) against the relative rotation wi - wj, stopping it at most. An
    unyielding sphere turns as little as it moves (its 1/I scaled by 1 - pct)."""
    fi, fj = 1.0, 1.0
    if uj and not ui:
        fj = 1.0 - pct
    elif ui and not uj:
        fi = 1.0 - pct
    a = 1.0 / mi + 1.0 / mj
    total = a + fi * ri * ri * inv_i + fj * rj * rj * inv_j
    pn = o / a  # the normal correction's impulse, kg cm
    slip = dt_ - h * (ri * wi + rj * wj).cross(n)
    ls = slip.norm()
    if ls > 0.0:
        p = -slip / total  # sticks: the slip cancelled
        if ls >= smu * pn * total:
            p = -slip * ti.min(kmu * pn / ls, 1.0 / total)
        offset += (1.0 - w) * a * p  # = p / mi for yielding spheres
        spin += fi * inv_i * (-ri) * n.cross(p) / h
    if rmu > 0.0:
        relw = wi - wj  # rolling and twisting alike
        sr_ = relw.norm()
        ci, cj = fi * inv_i, fj * inv_j
        if sr_ > 0.0 and ci + cj > 0.0:
            most = rmu * (ri * rj / (ri + rj)) * pn / h  # torque mu_r r* N, impulse
            spin -= ci * ti.min(sr_ / (ci + cj), most) * relw / sr_
    return offset, spin


@ti.func
def rebound(e, before, vn, w, n):
    """Restitution's velocity change of sphere i for one pair (Mueller et al. 2020, sec.
    3.5): the relative normal velocity vn set to -e times its value before the stage
    (before < 0: approaching), split by the mass weight: (-e before - vn) (1 - w) n."""
    return (-e * before - vn) * (1.0 - w) * n
