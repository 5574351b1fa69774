"""pbd_particle_collision's contact laws (modules/pbd/laws.py) on their own: each driven
by a tiny kernel over random inputs, against a numpy reference written from its formula
(the whole solve against brute force is tests/runtime/test_pbd.py)."""

import numpy as np
import pytest
import reference as ref

from takifx.modules.api import ti
from takifx.modules.pbd import laws

N = 64
TOL = 2e-5  # float32 against float64, relative to the values' size


@pytest.fixture(scope="module", autouse=True)
def taichi():
    from takifx.runtime import backend

    backend.init("cpu")


def rng(seed=0):
    return np.random.default_rng(seed)


def scalars(values):
    f = ti.field(ti.f32, len(values))
    f.from_numpy(np.asarray(values, np.float32))
    return f


def vectors(values):
    f = ti.Vector.field(3, ti.f32, len(values))
    f.from_numpy(np.asarray(values, np.float32))
    return f


def flags(values):
    f = ti.field(ti.i32, len(values))
    f.from_numpy(np.asarray(values, np.int32))
    return f


def f32(a):
    return np.asarray(a, np.float32).astype(np.float64)


def close(got, want, scale=1.0):
    assert np.abs(np.asarray(got, np.float64) - want).max() <= TOL * max(scale, 1.0)


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_mass_weight_and_the_unyielding_lerp():
    """w = mi / (mi + mj), lerped toward 0 by pct where only j is unyielding and toward 1
    where only i is (reference.pbd_weight, the one the solve's reference uses)."""
    r = rng(1)
    mi, mj, pct = f32(r.uniform(0.5, 3, N)), f32(r.uniform(0.5, 3, N)), f32(r.uniform(0, 1, N))
    ui, uj = r.random(N) < 0.5, r.random(N) < 0.5
    a, b, p, fa, fb = scalars(mi), scalars(mj), scalars(pct), flags(ui), flags(uj)
    out, bare = ti.field(ti.f32, N), ti.field(ti.f32, N)

    @ti.kernel
    def run():
        for i in range(N):
            w = laws.mass_weight(a[i], b[i])
            bare[i] = w
            out[i] = laws.unyielding_lerp(w, fa[i] != 0, fb[i] != 0, p[i])
    run()
    close(bare.to_numpy(), mi / (mi + mj))
    want = np.array([ref.pbd_weight(mi[k], mj[k], ui[k], uj[k], pct[k]) for k in range(N)])
    close(out.to_numpy(), want)
    both = ui == uj
    close(out.to_numpy()[both], (mi / (mi + mj))[both])  # both or neither: the mass weight


def test_position_correction_and_overlap():
    """(1 - w) o n, and the overlap ri + rj - |xi - xj| of two spheres."""
    r = rng(2)
    w, o = f32(r.uniform(0, 1, N)), f32(r.uniform(0, 2, N))
    n = f32(unit(r.normal(size=(N, 3))))
    ri, rj = f32(r.uniform(1, 3, N)), f32(r.uniform(1, 3, N))
    xi, xj = f32(r.uniform(-3, 3, (N, 3))), f32(r.uniform(-3, 3, (N, 3)))
    fw, fo, fn, fri, frj, fxi, fxj = scalars(w), scalars(o), vectors(n), scalars(ri), \
        scalars(rj), vectors(xi), vectors(xj)
    corr, over = ti.Vector.field(3, ti.f32, N), ti.field(ti.f32, N)

    @ti.kernel
    def run():
        for i in range(N):
            corr[i] = laws.correction(fw[i], fo[i], fn[i])
            over[i] = laws.overlap_at(fri[i], frj[i], fxi[i], fxj[i])
    run()
    close(corr.to_numpy(), (1 - w)[:, None] * o[:, None] * n)
    close(over.to_numpy(), ri + rj - np.linalg.norm(xi - xj, axis=1), 10)


def test_the_depenetration_cap():
    """What this step's motion made (o - before) in full, plus at most the smaller cap of
    the overlap from before the step; never more than o."""
    r = rng(3)
    o, before = f32(r.uniform(0, 2, N)), f32(r.uniform(-1, 2, N))
    ci, cj = f32(r.uniform(0, 0.5, N)), f32(r.uniform(0, 0.5, N))
    fo, fb, fci, fcj, out = scalars(o), scalars(before), scalars(ci), scalars(cj), ti.field(ti.f32, N)

    @ti.kernel
    def run():
        for i in range(N):
            out[i] = laws.capped_overlap(fo[i], fb[i], fci[i], fcj[i])
    run()
    want = np.minimum(o, np.maximum(o - np.maximum(before, 0), 0) + np.minimum(ci, cj))
    got = out.to_numpy()
    close(got, want)
    assert (got <= o + 1e-6).all() and (got >= np.maximum(o - np.maximum(before, 0), 0) - 1e-6).all()
    assert 0.2 * N < np.sum(got < o - 1e-4) < 0.9 * N  # the cap bites on some only


def test_static_and_kinetic_friction():
    """Coulomb: the tangential slip Dt whole while |Dt| < mu_s o (it sticks), else
    Dt min(mu_k o / |Dt|, 1) (Macklin et al. 2014, eqs. 23-24)."""
    r = rng(4)
    rel = f32(r.normal(size=(N, 3)) * 0.3)
    n = f32(unit(r.normal(size=(N, 3))))
    smu, kmu, o = f32(r.uniform(0, 1, N)), f32(r.uniform(0, 1, N)), f32(r.uniform(0, 1, N))
    frel, fn, fs, fk, fo = vectors(rel), vectors(n), scalars(smu), scalars(kmu), scalars(o)
    tang, slide = ti.Vector.field(3, ti.f32, N), ti.Vector.field(3, ti.f32, N)

    @ti.kernel
    def run():
        for i in range(N):
            t = laws.tangential(frel[i], fn[i])
            tang[i] = t
            slide[i] = laws.coulomb(t, t.norm(), fs[i], fk[i], fo[i])
    run()
    dt_ = rel - np.sum(rel * n, axis=1)[:, None] * n
    close(tang.to_numpy(), dt_)
    assert np.abs(np.sum(tang.to_numpy() * n, axis=1)).max() < 1e-5  # tangential
    lt = np.linalg.norm(dt_, axis=1)
    sticks = lt < smu * o
    scale = np.where(sticks, 1.0, np.minimum(kmu * o / lt, 1.0))
    close(slide.to_numpy(), dt_ * scale[:, None])
    assert 0.1 * N < sticks.sum() < 0.9 * N


def rolling_reference(n, dt_, o, w, ri, mi, ui, wi, inv_i, rj, mj, uj, wj, inv_j, h, pct, smu,
                      kmu, rmu):
    """laws.rolling_friction from its docstring: the contact's offset and spin of sphere i."""
    fi = 1 - pct if ui and not uj else 1.0
    fj = 1 - pct if uj and not ui else 1.0
    a = 1 / mi + 1 / mj
    total = a + fi * ri ** 2 * inv_i + fj * rj ** 2 * inv_j
    pn = o / a
    slip = dt_ - h * np.cross(ri * wi + rj * wj, n)
    ls = np.linalg.norm(slip)
    offset, spin = np.zeros(3), np.zeros(3)
    if ls > 0:
        p = -slip / total if ls < smu * pn * total else -slip * min(kmu * pn / ls, 1 / total)
        offset += (1 - w) * a * p
        spin += fi * inv_i * -ri * np.cross(n, p) / h
    relw = wi - wj
    sr, ci, cj = np.linalg.norm(relw), fi * inv_i, fj * inv_j
    if rmu > 0 and sr > 0 and ci + cj > 0:
        most = rmu * (ri * rj / (ri + rj)) * pn / h
        spin -= ci * min(sr / (ci + cj), most) * relw / sr
    return offset, spin


@pytest.mark.parametrize("rmu", [0.0, 0.3], ids=["rolling", "rolling resistance"])
def test_rolling_friction_and_rolling_resistance(rmu):
    """Friction on the contact points' slip, its impulse shared between positions and
    spins; with mu_r the torque against the relative rotation, stopping it at most. A
    sphere of 1/I = 0 does not turn; an unyielding one turns as it moves."""
    r, h = rng(5), 1.0 / 60.0
    m = {"o": f32(r.uniform(0, 0.5, N)), "w": f32(r.uniform(0, 1, N)),
         "ri": f32(r.uniform(1, 3, N)), "rj": f32(r.uniform(1, 3, N)),
         "mi": f32(r.uniform(0.5, 3, N)), "mj": f32(r.uniform(0.5, 3, N)),
         "inv_i": f32(np.where(r.random(N) < 0.2, 0, r.uniform(0.1, 2, N))),
         "inv_j": f32(r.uniform(0.1, 2, N)), "pct": f32(r.uniform(0, 1, N)),
         "smu": f32(r.uniform(0, 1, N)), "kmu": f32(r.uniform(0, 1, N))}
    ui, uj = r.random(N) < 0.3, r.random(N) < 0.3
    n = f32(unit(r.normal(size=(N, 3))))
    dt_ = f32(r.normal(size=(N, 3)) * 0.05)
    dt_ = f32(dt_ - np.sum(dt_ * n, axis=1)[:, None] * n)
    wi, wj = f32(r.normal(size=(N, 3)) * 3), f32(r.normal(size=(N, 3)) * 3)
    s = {k: scalars(v) for k, v in m.items()}
    fn, fdt, fwi, fwj, fui, fuj = vectors(n), vectors(dt_), vectors(wi), vectors(wj), flags(ui), \
        flags(uj)
    off, spin = ti.Vector.field(3, ti.f32, N), ti.Vector.field(3, ti.f32, N)
    combined = laws.combiner("average")

    @ti.kernel
    def run(rmu: ti.f32):
        for i in range(N):
            zero = ti.Vector([0.0, 0.0, 0.0])
            off[i], spin[i] = laws.rolling_friction(
                fn[i], fdt[i], s["o"][i], s["w"][i], s["ri"][i], s["mi"][i], fui[i] != 0,
                fwi[i], s["inv_i"][i], s["rj"][i], s["mj"][i], fuj[i] != 0, fwj[i],
                s["inv_j"][i], h, s["pct"][i], s["smu"][i], s["kmu"][i], combined(rmu, rmu),
                zero, zero)
    run(rmu)
    want = [rolling_reference(n[k], dt_[k], *(m[q][k] for q in ("o", "w", "ri", "mi")), ui[k],
                              wi[k], m["inv_i"][k], m["rj"][k], m["mj"][k], uj[k], wj[k],
                              m["inv_j"][k], h, m["pct"][k], m["smu"][k], m["kmu"][k], rmu)
            for k in range(N)]
    got_off, got_spin = off.to_numpy(), spin.to_numpy()
    for k, (wo, ws) in enumerate(want):
        assert np.abs(got_off[k] - wo).max() <= 1e-4 * max(1.0, np.abs(wo).max()), k
        assert np.abs(got_spin[k] - ws).max() <= 1e-4 * max(1.0, np.abs(ws).max()), k
    still = m["inv_i"] == 0
    assert still.any() and (np.abs(got_spin[still]) == 0).all()  # 1/I = 0: no turn
    assert np.abs(got_spin[~still]).max() > 0.1


def test_restitution():
    """The relative normal velocity vn set to -e times its value before: (-e before - vn)
    (1 - w) n on sphere i; both spheres' changes (w and 1 - w) give the pair -e before."""
    r = rng(6)
    e, before, vn, w = f32(r.uniform(0, 1, N)), f32(r.uniform(-50, 0, N)), \
        f32(r.uniform(-30, 30, N)), f32(r.uniform(0, 1, N))
    n = f32(unit(r.normal(size=(N, 3))))
    fe, fb, fv, fw, fn = scalars(e), scalars(before), scalars(vn), scalars(w), vectors(n)
    dvi, dvj = ti.Vector.field(3, ti.f32, N), ti.Vector.field(3, ti.f32, N)

    @ti.kernel
    def run():
        for i in range(N):
            dvi[i] = laws.rebound(fe[i], fb[i], fv[i], fw[i], fn[i])
            dvj[i] = laws.rebound(fe[i], fb[i], fv[i], 1.0 - fw[i], -fn[i])  # j's view
    run()
    close(dvi.to_numpy(), ((-e * before - vn) * (1 - w))[:, None] * n, 50)
    after = vn + np.sum((dvi.to_numpy() - dvj.to_numpy()) * n, axis=1)
    close(after, -e * before, 50)


@pytest.mark.parametrize("mode,want", [("average", lambda a, b: 0.5 * (a + b)),
                                       ("min", np.minimum), ("multiply", np.multiply),
                                       ("max", np.maximum)])
def test_combine_modes(mode, want):
    r = rng(7)
    a, b = f32(r.uniform(0, 1, N)), f32(r.uniform(0, 1, N))
    fa, fb, out, combined = scalars(a), scalars(b), ti.field(ti.f32, N), laws.combiner(mode)

    @ti.kernel
    def run():
        for i in range(N):
            out[i] = combined(fa[i], fb[i])
    run()
    close(out.to_numpy(), want(a, b))
