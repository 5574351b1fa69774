"""pbd_particle_collision: one frame against a brute-force numpy implementation of DESIGN."""

import numpy as np
import pytest
import reference as ref
from conftest import load_asset, system

import takifx
from takifx.runtime import backend

DT = 1.0 / 60.0
GRID = {"type": "neighbor_grid_3d", "num_cells": [10, 10, 10], "world_bbox_size": [200, 200, 200],
        "center": [0, 0, 0]}


def pbd_graph(iterations=4, **pbd):
    return system({
        "capacity": 128,
        "particle_spawn": [{"module": "set_parameters", "values": {
            "Particles.Position": [0, 0, 0], "Particles.CollisionRadius": 1.0, "Particles.Mass": 1.0,
            "Particles.Unyielding": False, "Particles.Velocity": [0, 0, 0]}}],
        "particle_update": [{"module": "solve_forces_and_velocity"}],
        "simulation_stages": [
            {"name": "grid", "modules": [{"module": "populate_neighbor_grid", "grid": "G"}]},
            {"name": "pbd", "iterations": iterations,
             "modules": [{"module": "pbd_particle_collision", "grid": "G", **pbd}]}],
        "data_interfaces": {"G": GRID},
    }, fixed_dt=DT)


def random_state(n=70, seed=0, box=45.0):
    rng = np.random.default_rng(seed)
    return {
        "Position": rng.uniform(-box / 2, box / 2, (n, 3)),
        "Velocity": rng.uniform(-150, 150, (n, 3)),
        "CollisionRadius": rng.uniform(3.0, 6.0, n),
        "Mass": rng.uniform(1.0, 3.0, n),
        "Unyielding": rng.random(n) < 0.3,
    }


def reference_frame(st, iterations=4, relax=1.0, upct=1.0, mus=0.0, muk=0.0, simulate=True,
                    omega=1.0, kstack=0.0, cap=None, restitution=0.0, combine="average",
                    sleep=None, rolling=None, stats=None, averaging="particle", solver="jacobi"):
    f32 = lambda a: np.asarray(a, np.float32).astype(np.float64)  # noqa: E731
    x0, v0 = f32(st["Position"]), f32(st["Velocity"])
    r, m, u = f32(st["CollisionRadius"]), f32(st["Mass"]), st["Unyielding"]
    prev, v, x = ref.solve_forces(x0, v0, np.zeros_like(x0), m, np.zeros(len(m)), DT)
    cells = ref.grid_cells(x, GRID["num_cells"], GRID["world_bbox_size"], GRID["center"])
    in_grid = cells >= 0
    order = ref.gauss_seidel_order(x, cells, GRID["num_cells"], gpu=not backend.on_cpu()) \
        if solver == "gauss_seidel" else None
    v_before = v.copy()
    for _ in range(iterations):
        per = {}
        if order is not None:
            x, v, prev, contacts, worst = ref.pbd_gauss_seidel_iteration(
                x, prev, r, m, u, DT, order, relax, upct, mus, muk, simulate, v, omega, kstack,
                cap, iterations, combine, per=per, rolling=rolling)
            continue
        x, v, prev, contacts, worst = ref.pbd_iteration(
            x, prev, r, m, u, DT, in_grid, relax, upct, mus, muk, simulate, v, omega, kstack, cap,
            iterations, combine, per=per, rolling=rolling, averaging=averaging)
    if sleep is not None:  # after the last iteration: touching and slow -> back at rest
        still = (per["count"] > 0) & (np.linalg.norm(x - prev, axis=1) < sleep * DT)
        assert 5 < still.sum() < (per["count"] > 0).sum(), "the case must sleep some, not all"
        x[still], v[still] = prev[still], 0.0
    if np.any(np.asarray(restitution) > 0):
        v = ref.pbd_restitution(x, v, v_before, r, m, u, restitution, in_grid, upct,
                                simulate, combine)
    if stats is not None:  # the last iteration's mean overlap of the touching pairs
        stats["mean_overlap"] = per["total"] / max(contacts, 1)
    return x, v, contacts, worst


def test_a_radius_grown_within_the_stage_is_read_every_iteration():
    """A call of the PBD stage that writes CollisionRadius (here after the collision,
    +0.5 cm each iteration: iteration k sees r + 0.5 k for every particle) makes the
    collision re-read it every iteration (ctx.stage_writes); where nothing in the stage
    writes it, it is snapshotted once per step."""
    st = random_state(70, seed=8)
    g = pbd_graph()
    g["emitters"][0]["simulation_stages"][1]["modules"].append({
        "module": "set_parameters",
        "values": {"Particles.CollisionRadius": {"expr": "Particles.CollisionRadius + 0.5"}}})
    sim = takifx.Simulation.from_dict(g)
    sim.set_particles("E", st)
    sim.step(1)
    f32 = lambda a: np.asarray(a, np.float32).astype(np.float64)  # noqa: E731
    x0, v0 = f32(st["Position"]), f32(st["Velocity"])
    r, m, u = f32(st["CollisionRadius"]), f32(st["Mass"]), st["Unyielding"]
    prev, v, x = ref.solve_forces(x0, v0, np.zeros_like(x0), m, np.zeros(len(m)), DT)
    in_grid = ref.grid_cells(x, GRID["num_cells"], GRID["world_bbox_size"], GRID["center"]) >= 0
    for it in range(4):
        x, v, prev, _, _ = ref.pbd_iteration(
            x, prev, r + 0.5 * it, m, u, DT, in_grid, 1.0, 1.0, 0.0, 0.0, True, v, 1.0,
            0.0, None, 4, "average")
    got = sim.particles("E")
    assert np.allclose(got["CollisionRadius"], r + 2.0)
    assert np.abs(got["Position"] - x).max() <= 1e-4
    stale = reference_frame(st)[0]  # what a once-per-step snapshot of the radii gives
    assert np.abs(got["Position"] - stale).max() > 1e-2


CASES = [
    dict(),
    dict(static_friction=0.3, kinetic_friction=0.2),
    dict(static_friction=0.9, kinetic_friction=0.6, unyielding_mass_percentage=0.5),
    dict(relaxation_amount=1.5, kinetic_friction=0.4),
    dict(simulate=False),
    dict(sor_omega=1.5),
    dict(stack_mass_scaling=0.05, static_friction=0.2, kinetic_friction=0.1),
    dict(max_depenetration_speed=90.0),
    dict(restitution=0.8, static_friction=0.2, kinetic_friction=0.1),
    dict(restitution=0.5, max_depenetration_speed=60.0, stack_mass_scaling=0.05),
    dict(sleep_speed=120.0, static_friction=0.3, kinetic_friction=0.2),
    dict(averaging="pair"),
    dict(averaging="pair", static_friction=0.3, kinetic_friction=0.2, max_depenetration_speed=90.0,
         stack_mass_scaling=0.05, unyielding_mass_percentage=0.5),
]


# the Gauss-Seidel solve takes every input of the Jacobi's but averaging
SEIDEL = [dict(c, solver="gauss_seidel") for c in CASES if "averaging" not in c]


@pytest.mark.parametrize("inputs", CASES + SEIDEL, ids=[str(c) or "seed" for c in CASES + SEIDEL])
def test_one_frame_matches_brute_force(inputs):
    # Gauss-Seidel resolves contacts whole: after 4 iterations most pairs sit within
    # float rounding of touching, where the contact test is ill-conditioned; 2 for it
    iterations = 2 if inputs.get("solver") == "gauss_seidel" else 4
    st = random_state(seed=len(str({k: v for k, v in inputs.items() if k != "solver"})))
    sim = takifx.Simulation.from_dict(pbd_graph(iterations, **inputs))
    sim.set_particles("E", st)
    sim.step(1)
    p = sim.particles("E")
    want = {}
    x, v, contacts, worst = reference_frame(
        st, iterations, relax=inputs.get("relaxation_amount", 1.0),
        upct=inputs.get("unyielding_mass_percentage", 1.0),
        mus=inputs.get("static_friction", 0.0), muk=inputs.get("kinetic_friction", 0.0),
        simulate=inputs.get("simulate", True), omega=inputs.get("sor_omega", 1.0),
        kstack=inputs.get("stack_mass_scaling", 0.0), cap=inputs.get("max_depenetration_speed"),
        restitution=inputs.get("restitution", 0.0), sleep=inputs.get("sleep_speed"), stats=want,
        averaging=inputs.get("averaging", "particle"), solver=inputs.get("solver", "jacobi"))
    assert contacts > 20, "the state must have many contacts to test anything"
    # a Gauss-Seidel chain of contacts carries float32 rounding from one to the next
    tol = 3e-4 if iterations == 2 else 1e-4
    assert np.abs(p["Position"] - x).max() <= tol
    assert np.abs(p["Velocity"] - v).max() <= tol / DT
    s = sim.stats("E")
    assert s["contacts"] == contacts
    assert s["max_overlap"] == pytest.approx(worst, abs=1e-4)
    assert s["mean_overlap"] == pytest.approx(want["mean_overlap"], abs=1e-4)


@pytest.mark.parametrize("inputs", [dict(), dict(max_depenetration_speed=90.0, averaging="pair"),
                                    dict(static_friction={"expr": "0.3 if Particles.UniqueID < 35 else 0.0"})],
                         ids=["seed", "cap+pair", "friction on half"])
def test_the_unrolled_fast_scan_is_the_looped_one_bitwise(inputs, monkeypatch):
    """Grids of UNROLL_MIN_PARTICLES or more get the fast scan's 9 rows unrolled: the same
    sums in the same order as the run-time loop small grids get, so bitwise; and with
    friction on some particles the run-time choice between the two scans still holds."""
    from takifx.modules.pbd import neighbours as pbd

    st = random_state(seed=5)
    out = []
    for least in (10**9, 0):  # looped, then unrolled
        monkeypatch.setattr(pbd, "UNROLL_MIN_PARTICLES", least)
        sim = takifx.Simulation.from_dict(pbd_graph(**inputs))
        sim.set_particles("E", st)
        sim.step(1)
        out.append(sim.particles("E"))
    for k in ("Position", "Velocity"):
        assert np.array_equal(out[0][k], out[1][k]), k
    mus = np.where(np.arange(len(st["Mass"])) < 35, 0.3, 0.0) if inputs.get("static_friction") else 0.0
    x, v, contacts, _ = reference_frame(st, mus=mus, cap=inputs.get("max_depenetration_speed"),
                                        averaging=inputs.get("averaging", "particle"))
    assert contacts > 20
    assert np.abs(out[1]["Position"] - x).max() <= 1e-4


@pytest.mark.parametrize("inputs", [dict(), dict(unyielding_mass_percentage=0.5,
                                                 relaxation_amount=1.5, sor_omega=1.3)],
                         ids=["seed", "unyielding+relaxation"])
def test_the_branch_free_fast_contact_is_the_branchy_one_bitwise(inputs, monkeypatch):
    """The fast contact sums its test's outcome by selects instead of a branch
    (BRANCH_FREE): the same sums, so the frames, stats and lists' results are bitwise
    those of the branchy contact, over frames of fast overlapping spheres (30% unyielding)."""
    from takifx.modules.pbd import jacobi as pbd

    st = random_state(seed=9)
    out = []
    for branch_free in (False, True):
        monkeypatch.setattr(pbd, "BRANCH_FREE", branch_free)
        sim = takifx.Simulation.from_dict(pbd_graph(**inputs))
        sim.set_particles("E", st)
        frames = []
        for _ in range(3):
            sim.step(1)
            p, s = sim.particles("E"), sim.stats("E")
            frames.append((p["Position"], p["Velocity"], s["contacts"], s["max_overlap"],
                           s["mean_overlap"]))
        out.append(frames)
    assert out[1][0][2] > 20, "the state must have many contacts to test anything"
    for a, b in zip(*out):
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
        assert a[2:] == b[2:]


ROLLING = [dict(static_friction=0.4, kinetic_friction=0.3),
           dict(static_friction=0.9, kinetic_friction=0.6, rolling_resistance=0.2,
                unyielding_mass_percentage=0.5),
           dict(kinetic_friction=0.2, rolling_resistance=0.05, friction_combine="min",
                max_depenetration_speed=80.0),
           dict(static_friction=0.4, kinetic_friction=0.3, rolling_resistance=0.1,
                averaging="pair")]


ROLLING_SEIDEL = [dict(c, solver="gauss_seidel") for c in ROLLING if "averaging" not in c]


@pytest.mark.parametrize("inputs", ROLLING + ROLLING_SEIDEL,
                         ids=[str(c) for c in ROLLING + ROLLING_SEIDEL])
def test_rolling_frame_matches_brute_force(inputs):
    """rolling: friction on the contact points' slip, shared with AngularVelocity through
    RotationalInertia; rolling resistance against the pairs' relative rolling."""
    st = random_state(seed=11)
    rng = np.random.default_rng(5)
    st["AngularVelocity"] = rng.uniform(-20, 20, (len(st["Mass"]), 3))
    st["RotationalInertia"] = rng.uniform(0.3, 0.5, len(st["Mass"])) * st["Mass"] * \
        st["CollisionRadius"] ** 2
    g = pbd_graph(rolling=True, **inputs)
    g["emitters"][0]["particle_spawn"][0]["values"]["Particles.RotationalInertia"] = 1.0
    sim = takifx.Simulation.from_dict(g)
    sim.set_particles("E", st)
    sim.step(1)
    p = sim.particles("E")
    f32 = lambda a: np.asarray(a, np.float32).astype(np.float64)  # noqa: E731
    rolling = {"w": f32(st["AngularVelocity"]), "inertia": f32(st["RotationalInertia"]),
               "mu_r": inputs.get("rolling_resistance", 0.0)}
    x, v, contacts, _ = reference_frame(
        st, upct=inputs.get("unyielding_mass_percentage", 1.0),
        mus=inputs.get("static_friction", 0.0), muk=inputs.get("kinetic_friction", 0.0),
        cap=inputs.get("max_depenetration_speed"),
        combine=inputs.get("friction_combine", "average"), rolling=rolling,
        averaging=inputs.get("averaging", "particle"), solver=inputs.get("solver", "jacobi"))
    assert contacts > 20
    assert np.abs(p["Position"] - x).max() <= 1e-4
    assert np.abs(p["Velocity"] - v).max() <= 1e-4 / DT
    assert np.abs(p["AngularVelocity"] - rolling["w"]).max() <= 1e-3
    spun = np.abs(rolling["w"] - f32(st["AngularVelocity"])).max(axis=1) > 1.0
    assert spun.sum() > 10, "contacts must change spins"


def test_rolling_pair_keeps_momentum_and_angular_momentum():
    """Two yielding spheres at rest, 0.05 cm into each other, one spinning: friction turns
    spin into motion; linear momentum is kept exactly, and angular momentum (spins plus
    orbital) to first order in the overlap (the levers are the radii, as in DEM)."""
    st = {"Position": np.array([[0.0, 0.0, 0.0], [9.95, 0.0, 0.0]]),
          "Velocity": np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),
          "AngularVelocity": np.array([[0.0, 0.0, 40.0], [0.0, 0.0, 0.0]]),
          "CollisionRadius": np.array([5.0, 5.0]), "Mass": np.array([1.0, 4.0]),
          "Unyielding": np.array([False, False])}
    st["RotationalInertia"] = 0.4 * st["Mass"] * st["CollisionRadius"] ** 2
    g = pbd_graph(rolling=True, static_friction=0.8, kinetic_friction=0.6)
    g["emitters"][0]["particle_spawn"][0]["values"]["Particles.RotationalInertia"] = 1.0
    sim = takifx.Simulation.from_dict(g)
    sim.set_particles("E", st)
    sim.step(1)
    p = sim.particles("E")
    m = st["Mass"][:, None]
    mom = (m * p["Velocity"]).sum(0)
    assert np.abs(mom - (m * st["Velocity"]).sum(0)).max() < 1e-3
    assert abs(p["Velocity"][0, 1]) > 1.0, "the spin must push sideways"
    c = p["Position"].mean(0)  # the contact point (equal radii)
    ang = lambda x, v, w: (np.cross(x - c, m * v) + st["RotationalInertia"][:, None] * w).sum(0)  # noqa: E731
    before = (st["RotationalInertia"][:, None] * st["AngularVelocity"]).sum(0)[2]
    after = ang(p["Position"], p["Velocity"], p["AngularVelocity"])[2]
    assert after == pytest.approx(before, rel=0.01)


@pytest.mark.parametrize("name,value", [("static_friction", 0.5), ("kinetic_friction", 0.5),
                                        ("sor_omega", 1.6), ("stack_mass_scaling", 0.1),
                                        ("max_depenetration_speed", 50.0)])
def test_inputs_are_not_inert(name, value):
    st = random_state(seed=3)
    out = []
    for inputs in ({}, {name: value}):
        sim = takifx.Simulation.from_dict(pbd_graph(**inputs))
        sim.set_particles("E", st)
        sim.step(1)
        p = sim.particles("E")  # the cap acts on velocity; the others on positions too
        out.append(np.concatenate([p["Position"], p["Velocity"] * DT]))
    assert np.abs(out[0] - out[1]).max() > 1e-2


def test_depenetration_cap_bounds_the_speed_it_adds():
    st = random_state(seed=8)
    st["Velocity"][:] = 0.0
    sim = takifx.Simulation.from_dict(pbd_graph(max_depenetration_speed=40.0))
    sim.set_particles("E", st)
    sim.step(1)
    assert np.linalg.norm(sim.particles("E")["Velocity"], axis=1).max() <= 40.0 * (1 + 1e-4)


def test_unyielding_particles_do_not_move_and_have_zero_velocity():
    st = random_state(seed=5)
    st["Velocity"][:] = 0.0
    sim = takifx.Simulation.from_dict(pbd_graph())
    sim.set_particles("E", st)
    sim.step(1)
    p = sim.particles("E")
    u = st["Unyielding"].copy()
    # Two unyielding spheres push each other by plain mass weighting: leave those out.
    x, r = st["Position"], st["CollisionRadius"]
    d = np.linalg.norm(x[:, None] - x[None], axis=2)
    touch = (d < r[:, None] + r[None]) & (d > 0)
    alone = u & ~np.any(touch & u[None, :], axis=1)
    assert alone.sum() >= 5
    assert np.abs(p["Position"][alone] - x[alone]).max() < 1e-4
    assert np.all(p["Velocity"][u & np.any(touch, axis=1)] == 0.0)  # those with contacts
    assert np.abs(p["Position"][~u] - st["Position"][~u]).max() > 0.1


def test_an_isolated_unyielding_sphere_keeps_its_velocity():
    """The seed zeroes an unyielding particle's velocity only in an iteration where it had
    constraints (ConstraintCount > 0 && IsMobile): away from others it keeps the velocity
    its forces gave it, exactly as a yielding one (takifx zeroed it every iteration)."""
    g = load_asset("pbd_unyielding.json")
    g["emitters"][0]["emitter_update"] = [{"module": "spawn_burst_instantaneous", "count": 3}]
    got = {}
    for flag in (False, True):
        sim = takifx.Simulation.from_dict(g)
        sim.step(1)
        st = sim.particles("Spheres")
        # 0 alone; 1 and 2 overlapping (their contacts do not reach 0)
        st["Position"] = np.array([[100.0, 0, 0], [-100.0, 0, 0], [-100.0, 1.0, 0]], np.float32)
        st["Velocity"][:] = 0.0
        st["Unyielding"] = np.array([flag, False, True])
        sim.set_particles("Spheres", st)
        sim.step(30)
        got[flag] = sim.particles("Spheres")
    v_free, v_unyielding = got[False]["Velocity"][0], got[True]["Velocity"][0]
    assert np.linalg.norm(v_free) > 10.0
    assert np.array_equal(v_unyielding, v_free)
    assert np.array_equal(got[True]["Position"][0], got[False]["Position"][0])


def test_overlap_shrinks_over_frames():
    # The spheres fall in on the attractor and collide: the early frames see deep
    # overlaps; once settled, what is left is a small fraction of a radius (the median:
    # a sphere slung out and falling back may briefly overlap more).
    sim = takifx.Simulation.from_file("assets/pbd_basic.json")
    overlaps = []
    for _ in range(240):
        sim.step(1)
        overlaps.append(sim.stats("Spheres")["max_overlap"])
    r = sim.particles("Spheres")["CollisionRadius"].min()
    late = float(np.median(overlaps[-60:]))
    assert late < 0.02 * r
    assert max(overlaps[:60]) > 10 * late


def test_per_particle_friction_reads_every_neighbours_previous_position():
    """Friction of i uses where each neighbour j came from, whatever j's own friction."""
    g = pbd_graph(static_friction={"attribute": "Particles.Grip"}, kinetic_friction=0.0)
    g["emitters"][0]["particle_spawn"][0]["values"]["Particles.Grip"] = 0.0
    st = random_state(seed=11)
    st["Grip"] = np.where(np.arange(len(st["Mass"])) % 2 == 0, 0.8, 0.0)
    sim = takifx.Simulation.from_dict(g)
    sim.set_particles("E", st)
    sim.step(1)
    x, v, _, _ = reference_frame(st, mus=st["Grip"].astype(np.float32).astype(np.float64))
    p = sim.particles("E")
    assert np.abs(p["Position"] - x).max() <= 1e-4
    assert np.abs(p["Velocity"] - v).max() <= 1e-4 / DT



# Isolated pairs: every input conserves linear momentum (issue: granular physics).

def pair_sim(positions, velocities, masses, radius=1.0, iterations=4, **pbd):
    sim = takifx.Simulation.from_dict(pbd_graph(iterations=iterations, **pbd))
    sim.set_particles("E", {"Position": np.array(positions, float),
                            "Velocity": np.array(velocities, float),
                            "Mass": np.array(masses, float), "CollisionRadius": np.full(2, radius),
                            "Unyielding": np.zeros(2, bool)})
    return sim


def momentum(sim):
    p = sim.particles("E")
    return (p["Mass"][:, None].astype(np.float64) * p["Velocity"]).sum(0)


ONE_SIDED = {"expr": "0.5 if Particles.UniqueID < 0.5 else 0.0"}  # A: 0.5, B: 0


@pytest.mark.parametrize("combine", ["average", "min", "multiply", "max"])
def test_per_particle_friction_conserves_momentum(combine):
    sim = pair_sim([[-1.5, 0, 0], [0.8, 0.9, 0]], [[60, 0, 0], [0, 0, 0]], [1, 1],
                   static_friction=ONE_SIDED, kinetic_friction=ONE_SIDED, friction_combine=combine)
    sim.step(1)
    assert np.linalg.norm(sim.particles("E")["Velocity"][1]) > 10  # they collided
    assert np.allclose(momentum(sim), [60, 0, 0], atol=1e-4 * 60)
    # the combined coefficient acts: the pair's tangential relative velocity differs from
    # the frictionless result unless the rule gives 0 (min, multiply of 0.5 and 0)
    free = pair_sim([[-1.5, 0, 0], [0.8, 0.9, 0]], [[60, 0, 0], [0, 0, 0]], [1, 1])
    free.step(1)
    moved = np.abs(sim.particles("E")["Velocity"] - free.particles("E")["Velocity"]).max()
    assert (moved > 1.0) == (combine in ("average", "max"))


@pytest.mark.parametrize("k", [0.2, 0.5])
def test_stack_mass_scaling_adds_no_momentum(k):
    sim = pair_sim([[0, 0, 0], [0, 0, 1.6]], [[0, 0, 0], [0, 0, 0]], [1, 1], stack_mass_scaling=k)
    sim.step(1)
    p = sim.particles("E")
    assert np.abs(momentum(sim)).max() < 1e-3  # was +1.9 cm/s (k 0.2), +4.6 (k 0.5)
    gap = p["Position"][1, 2] - p["Position"][0, 2]
    assert gap > 1.6 + 0.1  # they were pushed apart
    # the scaling acts: the lower sphere moved less than with plain mass weighting
    plain = pair_sim([[0, 0, 0], [0, 0, 1.6]], [[0, 0, 0], [0, 0, 0]], [1, 1])
    plain.step(1)
    assert abs(p["Position"][0, 2]) < abs(plain.particles("E")["Position"][0, 2]) - 1e-3


def test_depenetration_cap_conserves_momentum_and_caps_the_pair():
    sim = pair_sim([[0, 0, 0], [1.2, 0, 0]], [[0, 0, 0], [0, 0, 0]], [4, 1],
                   max_depenetration_speed=5.0)
    sim.step(1)
    p = sim.particles("E")
    assert np.abs(momentum(sim)).max() < 1e-4  # was -15 g cm/s
    rel = (p["Velocity"][1] - p["Velocity"][0])[0]
    # the overlap is gone in position at once; the velocity it made is the pair's cap for
    # the one iteration that had the contact (not each sphere's)
    assert p["Position"][1, 0] - p["Position"][0, 0] == pytest.approx(2.0, rel=1e-4)
    assert rel == pytest.approx(5.0 / 4, rel=1e-3)  # 4 iterations


@pytest.mark.parametrize("e", [0.5, 0.9])
def test_restitution_head_on(e):
    v0 = 120.0
    sim = pair_sim([[-2.5, 0, 0], [0.5, 0, 0]], [[v0, 0, 0], [0, 0, 0]], [1, 1], restitution=e)
    sim.step(1)
    v = sim.particles("E")["Velocity"][:, 0]
    assert v[1] - v[0] == pytest.approx(e * v0, rel=0.02, abs=0.02 * v0)
    assert v.sum() == pytest.approx(v0, rel=1e-4)
    unequal = pair_sim([[-2.5, 0, 0], [0.5, 0, 0]], [[v0, 0, 0], [-30, 0, 0]], [3, 1],
                       restitution=e)
    unequal.step(1)
    assert np.allclose(momentum(unequal), [3 * v0 - 30, 0, 0], atol=1e-3)


def test_restitution_edits_live():
    """0 compiles no velocity pass; an edit to a value recompiles, value edits then apply
    in place."""
    from takifx.graph import compile_data

    sim = takifx.Simulation.from_dict(pbd_graph())
    g = pbd_graph(restitution=0.5)
    assert sim.reload(compile_data(g))["kind"] == "structural"
    g["emitters"][0]["simulation_stages"][1]["modules"][0]["restitution"] = 0.9
    assert sim.reload(compile_data(g))["kind"] == "values"
    sim.set_particles("E", {"Position": np.array([[-2.5, 0, 0], [0.5, 0, 0]]),
                            "Velocity": np.array([[120.0, 0, 0], [0, 0, 0]]),
                            "CollisionRadius": np.ones(2), "Mass": np.ones(2),
                            "Unyielding": np.zeros(2, bool)})
    sim.step(1)
    v = sim.particles("E")["Velocity"][:, 0]
    assert v[1] - v[0] == pytest.approx(0.9 * 120, rel=0.02)


@pytest.mark.parametrize("combine,e", [("average", 0.7), ("min", 0.5), ("multiply", 0.45),
                                       ("max", 0.9)])
def test_restitution_combine(combine, e):
    """A: e 0.9, B: e 0.5; the pair's coefficient follows restitution_combine."""
    sim = pair_sim([[-2.5, 0, 0], [0.5, 0, 0]], [[120.0, 0, 0], [0, 0, 0]], [1, 1],
                   restitution={"expr": "0.9 if Particles.UniqueID < 0.5 else 0.5"},
                   restitution_combine=combine)
    sim.step(1)
    v = sim.particles("E")["Velocity"][:, 0]
    assert v[1] - v[0] == pytest.approx(e * 120, rel=0.02)
    assert v.sum() == pytest.approx(120, rel=1e-4)


OUTPUTS = {"collided": "Particles.Collided", "contacts": "Particles.Contacts",
           "max_overlap": "Particles.Deepest"}


@pytest.mark.parametrize("solver", ["jacobi", "gauss_seidel"])
def test_per_particle_outputs_match_the_reference_and_later_stages_read_them(solver):
    """collided: a contact in any iteration; contacts: the last iteration's count;
    max_overlap: the deepest over the iterations; a particle outside the grid: none. A
    later stage colours by contact with an expression reading them."""
    st = random_state(seed=4)
    st["Position"][0] = [500.0, 0.0, 0.0]  # outside the grid
    g = pbd_graph(iterations=3, outputs=OUTPUTS, static_friction=0.2, kinetic_friction=0.1,
                  solver=solver)
    g["emitters"][0]["simulation_stages"].append({"name": "shade", "modules": [
        {"module": "set_parameters", "values": {"Particles.Color": {
            "expr": "vec4(1, 0, 0, 1) if Particles.Contacts > 2 else vec4(0, 0, 1, 1)"}}}]})
    sim = takifx.Simulation.from_dict(g)
    sim.set_particles("E", st)
    sim.step(1)
    p = sim.particles("E")
    f32 = lambda a: np.asarray(a, np.float32).astype(np.float64)  # noqa: E731
    x0, v0 = f32(st["Position"]), f32(st["Velocity"])
    r, m, u = f32(st["CollisionRadius"]), f32(st["Mass"]), st["Unyielding"]
    prev, v, x = ref.solve_forces(x0, v0, np.zeros_like(x0), m, np.zeros(len(m)), DT)
    cells = ref.grid_cells(x, GRID["num_cells"], GRID["world_bbox_size"], GRID["center"])
    order = ref.gauss_seidel_order(x, cells, GRID["num_cells"], gpu=not backend.on_cpu())
    hit, deepest = np.zeros(len(m), bool), np.zeros(len(m))
    for _ in range(3):
        per = {}
        if solver == "gauss_seidel":
            x, v, prev, _, _ = ref.pbd_gauss_seidel_iteration(
                x, prev, r, m, u, DT, order, mus=0.2, muk=0.1, v=v, iterations=3, per=per)
        else:
            x, v, prev, _, _ = ref.pbd_iteration(x, prev, r, m, u, DT, cells >= 0, mus=0.2,
                                                 muk=0.1, v=v, iterations=3, per=per)
        hit |= per["count"] > 0
        deepest = np.maximum(deepest, per["worst"])
    assert hit.sum() > 20 and not hit.all()
    assert np.array_equal(p["Collided"], hit)
    assert np.array_equal(p["Contacts"], per["count"])
    assert np.abs(p["Deepest"] - deepest).max() <= 1e-4
    assert not p["Collided"][0] and p["Contacts"][0] == 0 and p["Deepest"][0] == 0.0
    red = p["Contacts"] > 2
    assert red.any() and (~red).any()
    assert np.array_equal(p["Color"][:, 0] == 1.0, red)


def test_outputs_must_name_particle_attributes():
    from takifx.graph.errors import GraphError

    with pytest.raises(GraphError) as e:
        takifx.Simulation.from_dict(pbd_graph(outputs={"collided": "Collided", "hits": "P.X"}))
    got = {p.path: p.message for p in e.value.problems}
    at = "emitters[0].simulation_stages[1].modules[0].outputs."
    assert got[at + "collided"] == ("an attribute to write: 'Particles.<Name>'; got 'Collided' "
                                    "(did you mean 'Particles.Collided'?)")
    assert got[at + "hits"].startswith("unknown key 'hits'")


def test_a_capped_stack_on_a_floor_does_not_sink_into_itself():
    """Three spheres stacked on the ground, spawned 50% into each other, the seed's 4
    iterations, a 60 cm/s cap: the middle one gets equal and opposite capped pushes, so
    when the cap limited the correction (not the velocity it makes) gravity's new overlap
    accumulated: after 60 frames it sat 92% into the bottom one (with 1 iteration: at
    the same place, distance 0, no contact ever again). Now the stack holds."""
    g = pbd_graph(iterations=4, max_depenetration_speed=60.0)
    em = g["emitters"][0]
    em["particle_update"].insert(0, {"module": "gravity_force"})
    em["simulation_stages"][1]["modules"].append({"module": "collision"})  # the ground
    em["data_interfaces"]["G"] = {**GRID, "center": [0, 0, 90]}
    sim = takifx.Simulation.from_dict(g)
    sim.set_particles("E", {"Position": np.array([[0, 0, 3.0], [0, 0, 6.0], [0, 0, 9.0]]),
                            "CollisionRadius": np.full(3, 3.0), "Mass": np.ones(3)})
    sim.step(60)
    z = sim.particles("E")["Position"][:, 2]
    assert z[0] == pytest.approx(3.0)
    assert np.diff(z).min() > 0.9 * 6.0  # was 0.5 cm: the middle sphere inside the bottom one


LISTED = [dict(), dict(relaxation_amount=1.5, sor_omega=1.3, unyielding_mass_percentage=0.5),
          dict(static_friction={"expr": "0.3 if Particles.UniqueID < 35 else 0.0"},
               kinetic_friction=0.2),
          dict(max_depenetration_speed=90.0), dict(sleep_speed=60.0),
          # the general contact only: friction everywhere; stack scaling, pair averaging
          dict(static_friction=0.4, kinetic_friction=0.3),
          dict(stack_mass_scaling=0.2, static_friction=0.3, kinetic_friction=0.2,
               averaging="pair", max_depenetration_speed=90.0, sor_omega=1.2)]


def frames_of(graph, st, frames, **module_constants):
    """The first emitter's particles after `frames` frames from state st (None: as the
    graph spawns), pbd_particle_collision's neighbour constants (modules/pbd/neighbours.py)
    set as given (the test restores them)."""
    from takifx.modules.pbd import neighbours as pbd

    saved = {k: getattr(pbd, k) for k in module_constants}
    name = graph["emitters"][0]["name"]
    try:
        for k, v in module_constants.items():
            setattr(pbd, k, v)
        sim = takifx.Simulation.from_dict(graph)
        if st is not None:
            sim.set_particles(name, st)
        sim.step(frames)
        return sim.particles(name), sim.stats(name)
    finally:
        for k, v in saved.items():
            setattr(pbd, k, v)


def assert_lists_are_the_scan(graph, st, frames, also=(), **module_constants):
    """The frames with neighbour lists are bitwise those without (LIST_MAX_ENTRIES 0),
    over a state with many contacts: positions, velocities and the attributes `also`.
    Returns the particles with lists."""
    want, s0 = frames_of(graph, st, frames, LIST_MAX_ENTRIES=0, **module_constants)
    got, s1 = frames_of(graph, st, frames, **module_constants)
    for k in ("Position", "Velocity", "Previous.Position", *also):
        assert np.array_equal(want[k], got[k]), k
    assert s0["contacts"] == s1["contacts"] > 10
    assert s0["max_overlap"] == s1["max_overlap"]
    return got


def general_only(inputs) -> bool:
    """Friction (a literal above 0) everywhere or stack scaling: no fast scan compiled."""
    return any(isinstance(inputs.get(k), float) and inputs[k] > 0
               for k in ("static_friction", "stack_mass_scaling"))


@pytest.mark.parametrize("inputs,unrolled", [
    (c, u) for c in LISTED for u in (False, True) if not (u and general_only(c))],
    ids=lambda v: ("unrolled" if v else "looped") if isinstance(v, bool) else str(v) or "seed")
def test_the_neighbour_list_is_the_scan_bitwise(inputs, unrolled):
    """The neighbour lists give the 27-cell scan's sums in its order, so the frames are
    bitwise the scan's (LIST_MAX_ENTRIES 0: no lists), over frames of fast, overlapping
    particles (far movers, lists built again) and a capped grid; for the fast contact,
    the general one (friction, stack scaling) and the two mixed."""
    st = random_state(seed=11)
    g = pbd_graph(**inputs)
    if inputs.get("sor_omega"):  # a grid whose full cells keep their first few
        g["emitters"][0]["data_interfaces"]["G"]["max_neighbors_per_cell"] = 3
    # 96, 44, 34 contacts over the 3 frames
    assert_lists_are_the_scan(g, st, 3, UNROLL_MIN_PARTICLES=0 if unrolled else 10**9)


def test_the_general_scan_of_a_capped_grid_visits_the_cells_the_uncapped_one_does():
    """A capped grid's scan walks its 27 cells one by one (a row's three are not one run):
    with a cap no cell reaches, the general contact's frames are the uncapped grid's."""
    st = random_state(seed=11)
    g = pbd_graph(static_friction=0.4, kinetic_friction=0.3)
    capped = pbd_graph(static_friction=0.4, kinetic_friction=0.3)
    capped["emitters"][0]["data_interfaces"]["G"]["max_neighbors_per_cell"] = 1000
    want, s0 = frames_of(g, st, 3, LIST_MAX_ENTRIES=0)
    for constants in ({"LIST_MAX_ENTRIES": 0}, {}):
        got, s1 = frames_of(capped, st, 3, **constants)
        for k in ("Position", "Velocity"):
            assert np.array_equal(want[k], got[k]), (k, constants)
        assert s0["contacts"] == s1["contacts"] > 10


@pytest.mark.parametrize("inputs", ROLLING[1:3], ids=[str(c) for c in ROLLING[1:3]])
def test_the_neighbour_list_of_turning_spheres_is_the_scan_bitwise(inputs):
    """rolling: the general contact with spins, over lists and over the scan, bitwise."""
    st = random_state(seed=11)
    rng = np.random.default_rng(5)
    st["AngularVelocity"] = rng.uniform(-20, 20, (len(st["Mass"]), 3))
    st["RotationalInertia"] = 0.4 * st["Mass"] * st["CollisionRadius"] ** 2
    g = pbd_graph(rolling=True, sleep_speed=60.0, **inputs)
    g["emitters"][0]["particle_spawn"][0]["values"]["Particles.RotationalInertia"] = 1.0
    assert_lists_are_the_scan(g, st, 3, also=("AngularVelocity",))


def test_a_poured_bed_over_neighbour_lists_is_the_scan_bitwise():
    """A chaotic scene, where a rounding difference grows to centimetres in frames
    (docs/NOTES.md): 1600 turning grains with friction and sleep poured onto a floor, 16
    substeps of 4 iterations, 24 frames with and without lists."""
    got = assert_lists_are_the_scan(load_asset("validation/poured_bed.json"), None, 24,
                                    also=("AngularVelocity",))
    assert np.ptp(got["Position"][:, 2]) > 5.0  # it fell and piled, not one layer


@pytest.mark.parametrize("inputs", [{}, dict(static_friction=0.4, kinetic_friction=0.3)],
                         ids=["fast", "general"])
def test_stale_neighbour_lists_would_miss_contacts(inputs):
    """The lists are what the iterations read: kept regardless of how far particles move
    (LIST_MARGIN huge: none is ever a far mover, no list is built again) the frame differs
    from the scan's; with the rule it is the scan's (tests above)."""
    st = random_state(seed=11)
    want, _ = frames_of(pbd_graph(**inputs), st, 3, LIST_MAX_ENTRIES=0)
    stale, _ = frames_of(pbd_graph(**inputs), st, 3, LIST_MARGIN=1e9)
    assert not np.array_equal(want["Position"], stale["Position"])


def test_neighbour_lists_over_substeps_are_the_scan_bitwise():
    """Each substep bins the grid again and lists again at its first iteration."""
    g = pbd_graph()
    g["emitters"][0]["substeps"] = 3
    assert_lists_are_the_scan(g, random_state(seed=11), 2)


def test_gauss_seidel_refuses_pair_averaging_and_a_system_grid_with_their_places():
    from conftest import problems_after

    def pbd(g):
        return g["emitters"][0]["simulation_stages"][1]["modules"][0]

    got = problems_after(pbd_graph(solver="gauss_seidel"),
                         lambda g: pbd(g).update(averaging="pair"))
    place = "emitters[0].simulation_stages[1].modules[0]"
    assert list(got) == [place], got
    assert "averaging 'pair' is the Jacobi solver's" in got[place]

    def to_system(g):
        g["data_interfaces"] = {"G": g["emitters"][0].pop("data_interfaces")["G"]}
    got = problems_after(pbd_graph(solver="gauss_seidel"), to_system)
    assert list(got) == [place + ".grid"], got
    assert "needs a grid of the emitter's own" in got[place + ".grid"]
    to_system(g := pbd_graph())  # the Jacobi solve takes a system grid
    takifx.Simulation.from_dict(g)


def test_gauss_seidel_solver_is_not_inert_and_converges_faster():
    """The same state, 4 iterations: the Gauss-Seidel solve leaves less overlap (summed
    over the touching pairs of the last iteration; measured 0.31 of the Jacobi's)."""
    st = random_state(seed=4)
    left = {}
    for solver in ("jacobi", "gauss_seidel"):
        sim = takifx.Simulation.from_dict(pbd_graph(4, solver=solver))
        sim.set_particles("E", st)
        sim.step(1)
        s = sim.stats("E")
        left[solver] = s["mean_overlap"] * s["contacts"] / 2
    assert left["gauss_seidel"] < 0.5 * left["jacobi"], left


@pytest.mark.parametrize("cap", [None, 64], ids=["runs", "capped"])
def test_gauss_seidel_by_columns_is_the_sweep_over_rows_bitwise(cap, monkeypatch):
    """A Gauss-Seidel grid is stored z fastest (its half shell 5 runs of places, or 14
    cells of a capped grid) and sweeps the contacts in the order of a grid stored x
    fastest: turning spheres with friction, restitution and sleep, bitwise."""
    from takifx.graph import plan

    st = random_state(seed=12)
    rng = np.random.default_rng(3)
    st["AngularVelocity"] = rng.uniform(-20, 20, (len(st["Mass"]), 3))
    st["RotationalInertia"] = 0.4 * st["Mass"] * st["CollisionRadius"] ** 2
    out = []
    for columns in (True, False):
        g = pbd_graph(solver="gauss_seidel", static_friction=0.4, kinetic_friction=0.3,
                      rolling=True, rolling_resistance=0.1, restitution=0.5, sleep_speed=5.0)
        g["emitters"][0]["particle_spawn"][0]["values"].update(
            {"Particles.AngularVelocity": [0, 0, 0], "Particles.RotationalInertia": 1.0})
        if cap:
            g["emitters"][0]["data_interfaces"]["G"]["max_neighbors_per_cell"] = cap
        if not columns:
            monkeypatch.setattr(plan, "column_grids", lambda em, calls: ())
        sim = takifx.Simulation.from_dict(g)
        assert sim.emitters["E"].interfaces["G"].columns is columns
        sim.set_particles("E", st)
        sim.step(1)
        first = sim.stats("E")
        sim.step(2)
        out.append((sim.particles("E"), first, sim.grid_cells("E", "G")))
    (a, sa, ca), (b, sb, cb) = out
    sa.pop("ms"), sb.pop("ms")  # timings
    assert sa["contacts"] > 20 and sa == sb
    for k in ("Position", "Velocity", "AngularVelocity"):
        assert np.array_equal(a[k], b[k]), k
    # the cell lists read back in the documented numbering, each cell's run the same
    assert np.array_equal(ca["cell"], cb["cell"]) and np.array_equal(ca["count"], cb["count"])
    for c in np.flatnonzero(ca["count"]):
        runs = [d["sorted"][d["start"][c]: d["start"][c] + d["count"][c]] for d in (ca, cb)]
        assert np.array_equal(*runs)


def test_a_grid_is_stored_by_columns_where_every_reader_walks_it_so():
    """plan.column_grids: an emitter's own grid read by the Gauss-Seidel collision (and
    calls that address cells through the grid) only; a Jacobi reader keeps it in rows."""
    from takifx.graph import compile_data
    from takifx.graph.load import Locator

    def columns(g):
        return compile_data(g, Locator(None, {})).emitters[0].columns

    assert columns(pbd_graph(solver="gauss_seidel")) == ("G",)
    assert columns(pbd_graph()) == ()
    both = pbd_graph(solver="gauss_seidel")
    stage = both["emitters"][0]["simulation_stages"][1]["modules"]
    stage.append({"module": "pbd_particle_collision", "grid": "G"})  # Jacobi: rows in x
    assert columns(both) == ()
    attract = pbd_graph(solver="gauss_seidel")
    attract["emitters"][0]["simulation_stages"].append({"name": "attract", "modules": [
        {"module": "neighbor_attraction_force", "grid": "G", "radius": 5.0}]})
    assert columns(attract) == ("G",)


def test_gauss_seidel_on_a_capped_grid_is_the_uncapped_one_bitwise():
    """A grid with max_neighbors_per_cell walks each cell by its kept count: with a cap
    no cell reaches, the frame is the uncapped grid's, bitwise."""
    st = random_state(seed=6)
    out = []
    for cap in (None, 64):
        g = pbd_graph(solver="gauss_seidel", static_friction=0.3, kinetic_friction=0.2)
        if cap:
            g["emitters"][0]["data_interfaces"]["G"]["max_neighbors_per_cell"] = cap
        sim = takifx.Simulation.from_dict(g)
        sim.set_particles("E", st)
        sim.step(2)
        out.append(sim.particles("E"))
        assert sim.stats("E")["contacts"] > 0
    for k in ("Position", "Velocity"):
        assert np.array_equal(out[0][k], out[1][k]), k
