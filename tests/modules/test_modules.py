"""Each module against a small numpy reference (float64, from DESIGN's formulas)."""

import math

import numpy as np
import pytest
import reference as ref
from conftest import system

import takifx
from takifx.modules.api import np_uniform, stream_id

DT = 1.0 / 60.0
SEED = 7


def spawn_graph(spawn, n=20, update=(), **em):
    em.setdefault("capacity", max(64, n))
    return system({"emitter_update": [{"module": "spawn_burst_instantaneous", "count": n}],
                   "particle_spawn": list(spawn), "particle_update": list(update), **em})


def run(graph, frames=1, state=None):
    sim = takifx.Simulation.from_dict(graph)
    if state is not None:
        sim.set_particles("E", state)
    sim.step(frames)
    return sim, sim.particles("E")


def u(module, draw, n, frame=0, stage="particle_spawn", occurrence=0):
    """The numpy twin's draws of emitter E's call of `module` (draw: a module's own
    draw number, or an input's key such as "mass#0")."""
    stream = stream_id("E", stage, module, occurrence)
    return np_uniform(SEED, np.arange(n), stream, draw, frame).astype(np.float64)


def test_uniform_twin_matches_taichi():
    _, p = run(spawn_graph([{"module": "set_parameters", "values": {
        "Particles.Mass": {"random_range": [0.0, 1.0]}}}], n=50))
    assert np.array_equal(p["Mass"], u("set_parameters", "values.Particles.Mass#0", 50).astype(np.float32))
    assert len(np.unique(p["Mass"])) == 50


def test_initialize_particle():
    sim, p = run(spawn_graph([{"module": "initialize_particle", "mass": {"random_range": [1, 3]},
                               "lifetime": 2.5, "color": [0.1, 0.2, 0.3, 0.4],
                               "scale": [1, 2, 3]}]))
    assert np.allclose(p["Mass"], 1 + 2 * u("initialize_particle", "mass#0", 20), atol=1e-6)
    assert np.all(p["Lifetime"] == np.float32(2.5))
    assert np.allclose(p["Color"], [0.1, 0.2, 0.3, 0.4])
    assert np.allclose(p["Scale"], [1, 2, 3])
    assert np.allclose(p["Age"], DT)  # particle state ran once
    assert np.allclose(p["NormalizedAge"], DT / 2.5)


def test_sphere_location_volume_and_surface():
    for surface in (False, True):
        _, p = run(spawn_graph([{"module": "sphere_location", "radius": 30.0,
                                 "center": [1, 2, 3], "surface_only": surface}], n=200))
        z = 1 - 2 * u("sphere_location", 0, 200)
        phi = 2 * math.pi * u("sphere_location", 1, 200)
        s = np.sqrt(1 - z * z)
        r = np.full(200, 30.0) if surface else 30.0 * np.cbrt(u("sphere_location", 2, 200))
        want = np.array([1, 2, 3]) + r[:, None] * np.stack([s * np.cos(phi), s * np.sin(phi), z], 1)
        assert np.abs(p["Position"] - want).max() < 1e-3


def test_box_location():
    _, p = run(spawn_graph([{"module": "box_location", "size": [10, 20, 30], "center": [5, 0, 0]}]))
    draws = np.stack([u("box_location", k, 20) for k in range(3)], 1)
    want = np.array([5, 0, 0]) + (draws - 0.5) * [10, 20, 30]
    assert np.abs(p["Position"] - want).max() < 1e-4


def test_add_velocity_spawn_and_update():
    _, p = run(spawn_graph([{"module": "add_velocity", "velocity": [1, 2, 3]}],
                           update=[{"module": "add_velocity", "velocity": [0, 0, 10]}]), frames=3)
    assert np.allclose(p["Velocity"], [1, 2, 33])


def test_calculate_size_and_rotational_inertia_by_mass():
    _, p = run(spawn_graph([{"module": "initialize_particle", "mass": {"random_range": [1, 3]}},
                            {"module": "calculate_size_and_rotational_inertia_by_mass",
                             "density": 0.002, "mesh_dimensions": [2, 4, 8]}]))
    m = p["Mass"].astype(np.float64)
    r = np.cbrt(3 * m / (4 * math.pi * 0.002))
    assert np.allclose(p["Scale"], 2 * r[:, None] / [2, 4, 8], rtol=1e-5)
    assert np.allclose(p["RotationalInertia"], 0.4 * m * r * r, rtol=1e-5)


def test_calculate_particle_radius_methods():
    for method, f in (("minimum_axis", np.min), ("maximum_axis", np.max),
                      ("average_axis", np.mean)):
        _, p = run(spawn_graph(
            [{"module": "initialize_particle", "scale": {"random_range": [[1, 1, 1], [2, 3, 4]]}}],
            update=[{"module": "set_parameters", "values": {"Particles.CollisionRadius": {
                "calculate_particle_radius": {"method": method, "mesh_dimensions": [2, 3, 4]}}}}]))
        want = 0.5 * f(p["Scale"].astype(np.float64) * [2, 3, 4], axis=1)
        assert np.allclose(p["CollisionRadius"], want, rtol=1e-5)


def state(n=30, seed=0):
    rng = np.random.default_rng(seed)
    return {"Position": rng.uniform(-200, 200, (n, 3)), "Velocity": rng.uniform(-50, 50, (n, 3)),
            "Mass": rng.uniform(1, 3, n)}


def force_graph(update):
    return system({"particle_spawn": [{"module": "set_parameters", "values": {
        "Particles.Position": [0, 0, 0], "Particles.Velocity": [0, 0, 0], "Particles.Mass": 1.0}}],
        "particle_update": update})


def f64(a):
    return np.asarray(a, np.float32).astype(np.float64)


@pytest.mark.parametrize("falloff", [0.0, 2.0])
def test_point_attraction_gravity_drag_and_solve(falloff):
    st = state()
    sim, p = run(force_graph([
        {"module": "gravity_force", "gravity": [0, 0, -980]},
        {"module": "point_attraction_force", "strength": 300, "position": [10, 0, 0],
         "radius": 250, "falloff_exponent": falloff},
        {"module": "drag", "drag": 3.0},
        {"module": "solve_forces_and_velocity", "speed_limit": 60.0}]), state=st)
    x, v, m = f64(st["Position"]), f64(st["Velocity"]), f64(st["Mass"])
    delta = np.array([10, 0, 0]) - x
    d = np.linalg.norm(delta, axis=1)
    inside = (d > 1e-4) & (d < 250)
    att = np.where(inside[:, None], 300 * delta / d[:, None] * ((1 - d / 250) ** falloff)[:, None], 0)
    force = np.array([0, 0, -980]) * m[:, None] + att
    prev, v1, x1 = ref.solve_forces(x, v, force, m, np.full(len(m), 3.0), DT, speed_limit=60.0)
    assert np.abs(p["Previous.Position"] - prev).max() < 1e-4
    assert np.abs(p["Velocity"] - v1).max() < 1e-3
    assert np.abs(p["Position"] - x1).max() < 1e-4
    assert np.all(p["PhysicsForce"] == 0) and np.all(p["PhysicsDrag"] == 0)  # cleared
    assert (np.linalg.norm(v1, axis=1) >= 59.99).any()  # the limit was exercised


@pytest.mark.parametrize("e,mus,muk,thr", [(0.0, 0.0, 0.0, 20.0), (0.5, 0.2, 0.1, 20.0),
                                           (0.0, 0.9, 0.5, 20.0), (0.7, 0.2, 0.1, 150.0)])
def test_collision_against_plane(e, mus, muk, thr):
    rng = np.random.default_rng(4)
    n = 40
    st = {"Position": np.c_[rng.uniform(-50, 50, (n, 2)), rng.uniform(-3, 6, n)],
          "Velocity": np.c_[rng.uniform(-300, 300, (n, 2)), rng.uniform(-300, 50, n)],
          "CollisionRadius": rng.uniform(1, 4, n)}
    g = system({"particle_spawn": [{"module": "set_parameters", "values": {
        "Particles.Position": [0, 0, 0], "Particles.Velocity": [0, 0, 0],
        "Particles.CollisionRadius": 1.0}}],
        "particle_update": [{"module": "collision", "planes": [{"normal": [0, 0.2, 1], "point": [0, 0, 1]}],
                             "restitution": e, "static_friction": mus, "kinetic_friction": muk,
                             "bounce_threshold": thr}]})
    _, p = run(g, state=st)
    x, v = ref.collision_reference(f64(st["Position"]), f64(st["Velocity"]), f64(st["CollisionRadius"]),
                               [0, 0.2, 1], np.array([0, 0, 1.0]), e, mus, muk, thr)
    assert np.abs(p["Position"] - x).max() < 1e-4
    assert np.abs(p["Velocity"] - v).max() < 1e-3


def rolling_reference(x, v, w, r, m, inertia, normal, point, e, mus, muk, mur, threshold=20.0):
    """collision's rolling response to one plane (its docstring), float64."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    x, v, w = x.copy(), v.copy(), w.copy()
    for i in range(len(x)):
        depth = r[i] - (x[i] - point).dot(n)
        if depth <= 0:
            continue
        x[i] += depth * n
        vn = v[i].dot(n)
        if vn >= 0:
            continue
        ei = e if -vn >= threshold else 0.0
        vt, dvn, lever = v[i] - vn * n, -(1 + ei) * vn, -r[i] * n
        k, mi = 1 + m[i] * r[i] ** 2 / inertia[i], m[i] / inertia[i]
        slip = vt + np.cross(w[i], lever)
        sl = np.linalg.norm(slip)
        du = -slip / k if sl < mus * dvn * k else -slip * min(muk * dvn / sl, 1 / k)
        v[i] = vt + du - ei * vn * n
        x[i] += du * DT
        w[i] += mi * np.cross(lever, du)
        rolls = w[i]
        s = np.linalg.norm(rolls)
        if s > 0:
            w[i] -= rolls * min(mur * r[i] * mi * dvn / s, 1.0)
    return x, v, w


@pytest.mark.parametrize("e,mus,muk,mur", [(0.0, 0.5, 0.4, 0.0), (0.4, 0.05, 0.03, 0.1),
                                           (0.0, 0.0, 0.0, 0.0)])
def test_collision_rolling_matches_reference(e, mus, muk, mur):
    rng = np.random.default_rng(9)
    n = 60
    r = rng.uniform(1, 4, n)
    m = rng.uniform(0.5, 3, n)
    st = {"Position": np.c_[rng.uniform(-50, 50, (n, 2)), rng.uniform(-3, 6, n)],
          "Velocity": np.c_[rng.uniform(-300, 300, (n, 2)), rng.uniform(-300, 50, n)],
          "AngularVelocity": rng.uniform(-80, 80, (n, 3)), "CollisionRadius": r, "Mass": m,
          "RotationalInertia": rng.uniform(0.2, 0.7, n) * m * r * r}
    g = system({"particle_spawn": [{"module": "set_parameters", "values": {
        "Particles.Position": [0, 0, 0], "Particles.Velocity": [0, 0, 0],
        "Particles.CollisionRadius": 1.0, "Particles.Mass": 1.0,
        "Particles.RotationalInertia": 0.4}}],
        "particle_update": [{"module": "collision", "planes": [{"normal": [0, 0.2, 1], "point": [0, 0, 1]}],
                             "restitution": e, "static_friction": mus, "kinetic_friction": muk,
                             "rolling": True, "rolling_resistance": mur}]})
    _, p = run(g, state=st)
    x, v, w = rolling_reference(*(f64(st[k]) for k in ("Position", "Velocity", "AngularVelocity",
                                                        "CollisionRadius", "Mass", "RotationalInertia")),
                                [0, 0.2, 1], np.array([0, 0, 1.0]), e, mus, muk, mur)
    assert np.abs(p["Position"] - x).max() < 1e-4
    assert np.abs(p["Velocity"] - v).max() < 1e-3
    assert np.abs(p["AngularVelocity"] - w).max() < 1e-3
    if mus > 0 or muk > 0:  # friction really spun some particles
        assert (np.abs(w - f64(st["AngularVelocity"])).max(axis=1) > 1.0).sum() > 5


def test_spawn_burst_time_and_rate_carry():
    g = system({"emitter_update": [{"module": "spawn_burst_instantaneous", "count": 5,
                                    "spawn_time": 0.04},
                                   {"module": "spawn_rate", "spawn_rate": 30.0}],
                "particle_spawn": [{"module": "initialize_particle", "lifetime": 100}]})
    sim = takifx.Simulation.from_dict(g)
    born = []
    for _ in range(10):
        sim.step()
        born.append(sim.stats("E")["spawned"])
    rate = [math.floor(30 * DT * (k + 1) + 1e-9) - math.floor(30 * DT * k + 1e-9) for k in range(10)]
    assert born == [r + (5 if k == 2 else 0) for k, r in enumerate(rate)]
    assert sim.alive("E") == sum(born)
    assert list(sim.particles("E")["UniqueID"]) == list(range(sum(born)))


def test_user_attribute_curve_and_expr_inputs():
    g = spawn_graph([{"module": "initialize_particle", "lifetime": 1.0,
                      "mass": {"expr": "2.0 * User.K + Particles.UniqueID"}}],
                    update=[{"module": "set_parameters", "values": {
                        "Particles.CollisionRadius": {"curve": [[0, 1], [0.5, 3], [1, 5]]},
                        "Particles.Color": {"curve": [[0, [1, 0, 0, 1]], [1, [0, 0, 1, 1]]]},
                        "Particles.RotationalInertia": {"attribute": "Particles.Mass"},
                        "Particles.Unyielding": {"expr": "Particles.Mass > 7 and not false"}}}],
                    n=10)
    g["user"] = {"K": 2.0}
    sim, p = run(g, frames=15)
    t = 15 * DT
    assert np.allclose(p["Mass"], 4.0 + np.arange(10))
    assert np.allclose(p["CollisionRadius"], np.interp(t, [0, 0.5, 1], [1, 3, 5]), atol=1e-5)
    assert np.allclose(p["Color"], [1 - t, 0, t, 1], atol=1e-5)
    assert np.array_equal(p["RotationalInertia"], p["Mass"])
    assert np.array_equal(p["Unyielding"], p["Mass"] > 7)


def test_random_chance_and_update_stage_randomness():
    g = spawn_graph([{"module": "set_parameters", "values": {
        "Particles.Unyielding": {"random_chance": 0.3}}}],
        update=[{"module": "set_parameters", "values": {
            "Particles.Mass": {"random_range": [0.0, 1.0]}}}], n=400)
    sim, p = run(g, frames=2)
    chance = u("set_parameters", "values.Particles.Unyielding#0", 400)
    assert np.array_equal(p["Unyielding"], chance < np.float32(0.3))
    # update-stage draws change every frame (frame 1 was the second frame)
    assert np.array_equal(p["Mass"], u("set_parameters", "values.Particles.Mass#0", 400, frame=1,
                                     stage="particle_update").astype(np.float32))


def test_random_cone():
    g = spawn_graph([{"module": "add_velocity", "velocity": {"random_cone": {
        "axis": [0, 0, 2], "angle": 20, "speed": [100, 200]}}}], n=300)
    _, p = run(g)
    v = p["Velocity"].astype(np.float64)
    s = np.linalg.norm(v, axis=1)
    assert np.allclose(s, 100 + 100 * u("add_velocity", "velocity#2", 300), rtol=1e-4)
    cos = v[:, 2] / s
    cap = 1 - math.cos(math.radians(20))
    assert np.allclose(cos, 1 - u("add_velocity", "velocity#0", 300) * cap, atol=1e-5)


# ---- forces, kills and shapes of the library's first slice (#10) --------------------

def _forces_after(update, st):
    """PhysicsForce as the stack leaves it: recorded into an attribute before the solver
    clears it."""
    g = force_graph(update + [{"module": "set_parameters", "values": {
        "Particles.Seen": {"attribute": "Particles.PhysicsForce"}}},
        {"module": "solve_forces_and_velocity"}])
    g["emitters"][0]["capacity"] = max(64, len(st["Position"]))
    sim, p = run(g, state=st)
    return p["Seen"].astype(np.float64)


def test_linear_vortex_and_limit_forces_against_numpy():
    st = state(n=40, seed=3)
    x = f64(st["Position"])
    got = _forces_after([{"module": "linear_force", "force": [5, -3, 2]},
                         {"module": "vortex_force", "strength": 40.0, "axis": [0, 0, 2],
                          "origin": [10, 0, 0], "origin_pull": 15.0}], st)
    a = np.array([0, 0, 1.0])
    d = x - [10, 0, 0]
    r = d - (d @ a)[:, None] * a
    unit = r / np.linalg.norm(r, axis=1)[:, None]
    want = np.array([5, -3, 2.0]) + 40.0 * np.cross(a, unit) - 15.0 * unit
    assert np.abs(got - want).max() < 1e-3
    capped = _forces_after([{"module": "linear_force", "force": [30, 40, 0]},
                            {"module": "vortex_force", "strength": 40.0},
                            {"module": "limit_force", "max_force": 25.0}], st)
    raw = np.array([30, 40, 0.0]) + 40.0 * np.cross([0, 0, 1.0], x * [1, 1, 0] /
                                                    np.linalg.norm(x[:, :2], axis=1)[:, None])
    n = np.linalg.norm(raw, axis=1)
    want = raw * np.minimum(1.0, 25.0 / n)[:, None]
    assert np.abs(capped - want).max() < 1e-3 and (n > 25).sum() > 20  # most were capped


def test_wind_force_against_numpy():
    """a = k (wind - v) as a force m a, k capped at 1/dt; it ends at the wind's speed."""
    st = state(n=40, seed=5)
    v, m = f64(st["Velocity"]), f64(st["Mass"])
    wind = np.array([120.0, -40.0, 10.0])
    for k in (2.0, 500.0):  # 500/s > 1/dt = 60/s: capped
        got = _forces_after([{"module": "wind_force", "wind_velocity": wind.tolist(),
                              "air_resistance": k}], st)
        want = m[:, None] * min(k, 60.0) * (wind - v)
        assert np.abs(got - want).max() < 1e-3 * np.abs(want).max()
    g = force_graph([{"module": "wind_force", "wind_velocity": wind.tolist(),
                      "air_resistance": 500.0}, {"module": "solve_forces_and_velocity"}])
    g["emitters"][0]["capacity"] = 64
    _, p = run(g, state=st, frames=2)
    assert np.abs(f64(p["Velocity"]) - wind).max() < 1e-2  # one capped step lands on it


def test_kill_particles_by_expression_and_in_volumes():
    st = state(n=60, seed=4)
    x = f64(st["Position"])
    for module, dead in [
        ({"module": "kill_particles", "kill": {"expr": "Particles.Position.z < -50"}},
         x[:, 2] < -50),
        ({"module": "kill_particles_in_volume", "shape": "sphere", "center": [0, 0, 0],
          "radius": 150.0}, np.linalg.norm(x, axis=1) < 150),
        ({"module": "kill_particles_in_volume", "shape": "box", "center": [50, 0, 0],
          "size": [200, 300, 250], "invert": True},
         ~(np.abs(x - [50, 0, 0]) < [100, 150, 125]).all(axis=1)),
        ({"module": "kill_particles_in_volume", "shape": "cylinder", "center": [0, 0, 20],
          "radius": 120.0, "height": 200.0},
         (np.linalg.norm(x[:, :2], axis=1) < 120) & (np.abs(x[:, 2] - 20) < 100)),
    ]:
        sim, p = run(force_graph([module]), state=st)
        s = sim.stats("E")
        assert 0 < dead.sum() < 60, module
        assert np.array_equal(np.sort(p["UniqueID"]), np.flatnonzero(~dead)), module
        assert s["died"] == s["killed"] == dead.sum(), (module, s)


def test_cylinder_location_is_uniform_inside():
    n = 4000
    _, p = run(spawn_graph([{"module": "cylinder_location", "radius": 30.0, "height": 80.0,
                             "center": [1, 2, 3]}], n=n))
    d = p["Position"].astype(np.float64) - [1, 2, 3]
    r = np.linalg.norm(d[:, :2], axis=1)
    assert (r <= 30.0 + 1e-3).all() and (np.abs(d[:, 2]) <= 40.0 + 1e-3).all()
    # against the numpy twin of its draws, and uniform: r^2/R^2, the angle and z are U(0, 1)
    want_r = 30.0 * np.sqrt(u("cylinder_location", 0, n))
    assert np.abs(r - want_r).max() < 1e-3
    for sample in ((r / 30.0) ** 2, (np.arctan2(d[:, 1], d[:, 0]) / (2 * np.pi)) % 1.0,
                   d[:, 2] / 80.0 + 0.5):
        ks = np.abs(np.sort(sample) - (np.arange(n) + 0.5) / n).max()
        assert ks < 1.63 / np.sqrt(n)  # Kolmogorov-Smirnov at the 1% level
    _, p = run(spawn_graph([{"module": "cylinder_location", "radius": 30.0, "height": 80.0,
                             "surface_only": True}], n=200))
    assert np.allclose(np.linalg.norm(p["Position"][:, :2], axis=1), 30.0, rtol=1e-5)


def test_torus_location_is_uniform_in_the_tube():
    n, R, r, c = 6000, 40.0, 12.0, np.array([5.0, -3.0, 7.0])
    _, p = run(spawn_graph([{"module": "torus_location", "major_radius": R, "minor_radius": r,
                             "center": c.tolist()}], n=n))
    d = p["Position"].astype(np.float64) - c
    ring = np.linalg.norm(d[:, :2], axis=1)
    rho = np.hypot(ring - R, d[:, 2])
    assert rho.max() <= r + 1e-3
    # against the numpy twin of its draws: rho = r sqrt(u0), phi inverts the CDF, theta = 2 pi u2
    assert np.abs(rho - r * np.sqrt(u("torus_location", 0, n))).max() < 1e-3
    phi = np.arctan2(d[:, 2], ring - R) % (2 * np.pi)
    cdf = (R * phi + rho * np.sin(phi)) / (2 * np.pi * R)
    assert np.abs(cdf - u("torus_location", 1, n)).max() < 1e-4
    theta = np.arctan2(d[:, 1], d[:, 0]) % (2 * np.pi)
    assert np.abs(theta / (2 * np.pi) - u("torus_location", 2, n)).max() < 1e-4
    # uniform by volume: the mean distance from the axis is R + r^2 / (4 R) (Pappus), and
    # more points lie outside the centre line than inside it
    assert abs(ring.mean() - (R + r * r / (4 * R))) < 3 * ring.std() / np.sqrt(n)
    outside = (ring > R).mean()
    want = 0.5 + 4 * r / (3 * np.pi * R) / 2  # the half-disc's centroid 4r/(3 pi) sweeps further
    assert abs(outside - want) < 3 * np.sqrt(want * (1 - want) / n)
    _, p = run(spawn_graph([{"module": "torus_location", "major_radius": R, "minor_radius": r,
                             "surface_only": True}], n=200))
    d = p["Position"].astype(np.float64)
    assert np.allclose(np.hypot(np.linalg.norm(d[:, :2], axis=1) - R, d[:, 2]), r, atol=1e-3)
    _, p = run(spawn_graph([{"module": "torus_location", "major_radius": R, "minor_radius": 60.0,
                             "surface_only": True}], n=200))  # a tube wider than R: R
    d = p["Position"].astype(np.float64)
    assert np.allclose(np.hypot(np.linalg.norm(d[:, :2], axis=1) - R, d[:, 2]), R, atol=1e-3)


@pytest.mark.parametrize("radius", [None, 150.0])
def test_add_velocity_from_point(radius):
    st = state(n=40, seed=5)
    x, v = f64(st["Position"]), f64(st["Velocity"])
    call = {"module": "add_velocity_from_point", "speed": 80.0, "origin": [10, -5, 0],
            "falloff_exponent": 2.0}
    if radius is not None:
        call["radius"] = radius
    _, p = run(force_graph([call]), state=st)
    delta = x - [10, -5, 0]
    d = np.linalg.norm(delta, axis=1)
    f = np.ones(40) if radius is None else np.where(d < radius, np.clip(1 - d / radius, 0, None) ** 2, 0)
    want = v + 80.0 * delta / d[:, None] * f[:, None]
    assert np.abs(p["Velocity"] - want).max() < 1e-3
    assert radius is None or (d > radius).any()


def test_disc_and_grid_locations():
    n = 3000
    _, p = run(spawn_graph([{"module": "disc_location", "radius": 40.0, "inner_radius": 10.0,
                             "center": [0, 0, 5]}], n=n))
    d = p["Position"].astype(np.float64) - [0, 0, 5]
    r = np.linalg.norm(d[:, :2], axis=1)
    assert np.all(d[:, 2] == 0) and r.min() >= 10 - 1e-3 and r.max() <= 40 + 1e-3
    area = (r ** 2 - 100) / (1600 - 100)  # uniform by area: U(0, 1)
    assert np.abs(np.sort(area) - (np.arange(n) + 0.5) / n).max() < 1.63 / np.sqrt(n)
    want = np.sqrt(100 + u("disc_location", 0, n) * 1500)
    assert np.abs(r - want).max() < 1e-3
    _, p = run(spawn_graph([{"module": "grid_location", "counts": [4, 3, 2],
                             "size": [40, 30, 20], "center": [0, 0, 10], "jitter": 0.5}], n=24))
    k = p["UniqueID"]
    idx = np.stack([k % 4, (k // 4) % 3, k // 12], 1)
    jit = np.stack([u("grid_location", a, 24) for a in range(3)], 1) - 0.5
    want = np.array([0, 0, 10]) - [20, 15, 10] + (idx + 0.5 + 0.5 * jit) * 10.0
    assert np.abs(p["Position"] - want).max() < 1e-4


def test_cone_location_is_uniform_inside():
    n = 4000
    _, p = run(spawn_graph([{"module": "cone_location", "radius": 20.0, "height": 60.0,
                             "apex": [0, 0, 10]}], n=n))
    d = p["Position"].astype(np.float64) - [0, 0, 10]
    depth, r = d[:, 2], np.linalg.norm(d[:, :2], axis=1)
    assert (depth >= -1e-4).all() and (depth <= 60 + 1e-3).all()
    assert (r <= 20.0 * depth / 60.0 + 1e-3).all()  # inside the cone
    want = 60.0 * np.cbrt(u("cone_location", 0, n))
    assert np.abs(depth - want).max() < 1e-3
    ks = lambda s: np.abs(np.sort(s) - (np.arange(n) + 0.5) / n).max()  # noqa: E731
    assert ks((depth / 60.0) ** 3) < 1.63 / np.sqrt(n)  # volume below a depth: (t)^3
    assert ks((r / (20.0 * depth / 60.0)) ** 2) < 1.63 / np.sqrt(n)  # uniform in each disc
    _, p = run(spawn_graph([{"module": "cone_location", "radius": 20.0, "height": 60.0,
                             "surface_only": True}], n=n))
    d = p["Position"].astype(np.float64)
    depth, r = d[:, 2], np.linalg.norm(d[:, :2], axis=1)
    assert np.abs(r - 20.0 * depth / 60.0).max() < 1e-3  # on the side surface
    assert ks((depth / 60.0) ** 2) < 1.63 / np.sqrt(n)  # its area below a depth: depth^2


def test_curl_noise_force_against_numpy_and_divergence_free():
    from takifx.modules.curl_noise_force import wave_table

    n = 6 ** 3
    g = np.stack(np.meshgrid(*[np.linspace(-80, 80, 6)] * 3, indexing="ij"), -1).reshape(-1, 3)
    h = 0.05  # cm: the divergence by central differences at each lattice point
    pts = np.concatenate([g] + [g + s * h * e for e in np.eye(3) for s in (1, -1)])
    st = {"Position": pts, "Velocity": np.zeros_like(pts), "Mass": np.ones(len(pts))}
    call = {"module": "curl_noise_force", "strength": 50.0, "frequency": 0.02, "octaves": 3,
            "pan_velocity": [10, 0, 0], "offset": [1, 2, 3], "seed": 11}
    got = _forces_after([call], st)
    a, axb, phase, octave = wave_table(11, 3)
    y = f64(pts) - [1, 2, 3] - np.array([10, 0, 0]) * 0.0  # Engine.Time is 0 in frame 0
    arg = 2 * np.pi * 0.02 * (2.0 ** octave)[None] * (y @ a.T) + phase[None]
    want = 50.0 / np.sqrt(len(a)) * (np.cos(arg) * 0.5 ** octave[None]) @ axb
    assert np.abs(got - want).max() < 1e-3 * 50.0
    f = got.reshape(7, n, 3)
    div = sum((f[1 + 2 * k, :, k] - f[2 + 2 * k, :, k]) / (2 * h) for k in range(3))
    grad = np.abs(f[1] - f[2]).max() / (2 * h)  # the size of one derivative
    assert np.abs(div).max() < 0.02 * grad  # zero to float32 rounding at this h
    assert np.sqrt((got ** 2).sum(axis=1).mean()) > 10.0  # and it is not a zero field
    # the field drifts with pan_velocity: in the second frame, Engine.Time = dt
    g = force_graph([call, {"module": "set_parameters", "values": {
        "Particles.Seen": {"attribute": "Particles.PhysicsForce"}}},
        {"module": "solve_forces_and_velocity"}])
    g["emitters"][0]["capacity"] = len(pts)
    sim = takifx.Simulation.from_dict(g)
    for _ in range(2):
        sim.set_particles("E", st)
        sim.step()
    y = f64(pts) - [1, 2, 3] - np.array([10.0, 0, 0]) * DT
    arg = 2 * np.pi * 0.02 * (2.0 ** octave)[None] * (y @ a.T) + phase[None]
    want = 50.0 / np.sqrt(len(a)) * (np.cos(arg) * 0.5 ** octave[None]) @ axb
    assert np.abs(sim.particles("E")["Seen"] - want).max() < 1e-3 * 50.0


def _qmul(a, b):
    av, aw, bv, bw = a[..., :3], a[..., 3:], b[..., :3], b[..., 3:]
    return np.concatenate([aw * bv + bw * av + np.cross(av, bv),
                           aw * bw - (av * bv).sum(-1, keepdims=True)], -1)


def test_mesh_orientation_initialize_and_update_against_numpy():
    n = 2000
    _, p = run(spawn_graph([{"module": "initialize_mesh_orientation", "randomize": True}], n=n))
    q = p["MeshOrientation"].astype(np.float64)
    u1, u2, u3 = (u("initialize_mesh_orientation", k, n) for k in range(3))
    a, b = np.sqrt(1 - u1), np.sqrt(u1)
    want = np.stack([a * np.sin(2 * np.pi * u2), a * np.cos(2 * np.pi * u2),
                     b * np.sin(2 * np.pi * u3), b * np.cos(2 * np.pi * u3)], 1)
    assert np.abs(q - want).max() < 1e-5
    # uniform rotations are uniform unit quaternions: w has density (2/π) sqrt(1 - w²),
    # so P(|w| < c) = (2/π)(asin c + c sqrt(1 - c²))
    c = np.abs(q[:, 3])
    cdf = lambda x: 2 / np.pi * (np.arcsin(x) + x * np.sqrt(1 - x * x))  # noqa: E731
    ks = np.abs(np.sort(cdf(c)) - (np.arange(n) + 0.5) / n).max()
    assert ks < 1.63 / np.sqrt(n)
    # a steady spin: 3 frames at 120 deg/s about z from a rotation of 30 deg about x
    q0 = [np.sin(np.pi / 12), 0, 0, np.cos(np.pi / 12)]
    g = spawn_graph([{"module": "initialize_mesh_orientation", "orientation": q0}], n=4,
                    update=[{"module": "update_mesh_orientation", "rotation_rate": [0, 0, 120]}])
    _, p = run(g, frames=3)
    theta = np.radians(120) * DT * 3
    dq = np.array([0, 0, np.sin(theta / 2), np.cos(theta / 2)])
    assert np.abs(p["MeshOrientation"] - _qmul(dq, np.array(q0))).max() < 1e-5
    # the same spin given in rad/s (as Particles.AngularVelocity holds it)
    g = spawn_graph([{"module": "initialize_mesh_orientation", "orientation": q0}], n=4,
                    update=[{"module": "update_mesh_orientation",
                             "rotation_rate": [0, 0, float(np.radians(120))], "units": "rad/s"}])
    _, p = run(g, frames=3)
    assert np.abs(p["MeshOrientation"] - _qmul(dq, np.array(q0))).max() < 1e-5


def test_align_to_velocity_points_the_mesh_axis_along_velocity():
    st = state(n=40, seed=6)
    st["Velocity"][0] = [-50.0, 0.0, 0.0]  # exactly against the axis: a half turn
    st["Velocity"][1] = [3.0, 0.0, 4.0]    # slower than min_speed: orientation kept
    _, p = run(force_graph([{"module": "align_to_velocity", "mesh_axis": [2, 0, 0],
                             "min_speed": 10.0}]), state=st)
    q = p["MeshOrientation"].astype(np.float64)
    v = f64(st["Velocity"])
    moving = np.linalg.norm(v, axis=1) > 10.0
    assert moving.sum() > 30
    fwd = ref.rotate(q, np.array([1.0, 0, 0]))
    want = v[moving] / np.linalg.norm(v[moving], axis=1)[:, None]
    assert np.abs(fwd[moving] - want).max() < 1e-5
    assert np.allclose(q[1], [0, 0, 0, 1])
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)


@pytest.mark.parametrize("inside", [False, True])
def test_collision_against_spheres(inside):
    """A sphere collider is, at each particle, the plane tangent to it: the plane
    reference per particle (an obstacle pushes out; inside, a bowl holds in)."""
    rng = np.random.default_rng(9)
    n, c, big = 60, np.array([5.0, -3.0, 2.0]), 40.0
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    st = {"Position": c + dirs * rng.uniform(big - 4, big + 4, n)[:, None],
          "Velocity": rng.uniform(-200, 200, (n, 3)), "CollisionRadius": rng.uniform(1, 3, n)}
    g = system({"particle_spawn": [{"module": "set_parameters", "values": {
        "Particles.Position": [0, 0, 0], "Particles.Velocity": [0, 0, 0],
        "Particles.CollisionRadius": 1.0}}],
        "particle_update": [{"module": "collision", "planes": [],
                             "spheres": [{"center": list(c), "radius": big, "inside": inside}],
                             "restitution": 0.4, "static_friction": 0.3, "kinetic_friction": 0.2}]})
    _, p = run(g, state=st)
    x0, v0, r = f64(st["Position"]), f64(st["Velocity"]), f64(st["CollisionRadius"])
    xs, vs = x0.copy(), v0.copy()
    for i in range(n):
        d = x0[i] - c
        unit = d / np.linalg.norm(d)
        normal = -unit if inside else unit
        point = c + unit * big
        xi, vi = ref.collision_reference(x0[i:i + 1], v0[i:i + 1], r[i:i + 1], normal, point,
                                     0.4, 0.3, 0.2)
        xs[i], vs[i] = xi[0], vi[0]
    assert np.abs(p["Position"] - xs).max() < 1e-3
    assert np.abs(p["Velocity"] - vs).max() < 1e-2
    touched = np.abs(xs - x0).max(axis=1) > 1e-6
    assert 10 < touched.sum() < n
    # out of the surface, but for the friction's tangential step on a curved surface
    # (second order: |step|^2 / 2R, here < 0.25 cm)
    dist = np.linalg.norm(p["Position"] - c, axis=1)
    ok = dist <= big - r + 0.25 if inside else dist >= big + r - 0.25
    assert ok[touched].all()


def _collider_matches_its_sdf(collider, st, sdf, inside, faces=None):
    """`collision` with `collider` moves each particle as the tangent plane of the shape
    at it would: sdf(x) -> (signed distance, unit world gradient) in numpy; a container
    given by its faces (reference.collision_in_faces) as those planes, one by one."""
    g = system({"particle_spawn": [{"module": "set_parameters", "values": {
        "Particles.Position": [0, 0, 0], "Particles.Velocity": [0, 0, 0],
        "Particles.CollisionRadius": 1.0}}],
        "particle_update": [{"module": "collision", "planes": [], **collider,
                             "restitution": 0.4, "static_friction": 0.3,
                             "kinetic_friction": 0.2}]})
    _, p = run(g, state=st)
    x0, v0, r = f64(st["Position"]), f64(st["Velocity"]), f64(st["CollisionRadius"])
    n = len(x0)
    if faces is None:
        xs, vs = ref.collision_at_sdf(x0, v0, r, sdf, inside, 0.4, 0.3, 0.2)
    else:
        xs, vs = ref.collision_in_faces(x0, v0, r, faces, 0.4, 0.3, 0.2)
    touched = np.abs(xs - x0).max(axis=1) > 1e-6
    assert 5 < touched.sum() < n
    assert np.abs(p["Position"] - xs).max() < 1e-3
    assert np.abs(p["Velocity"] - vs).max() < 1e-2


@pytest.mark.parametrize("inside", [False, True])
def test_collision_against_oriented_boxes(inside):
    rng = np.random.default_rng(10)
    n, c, size = 64, np.array([3.0, -2.0, 10.0]), np.array([60.0, 40.0, 30.0])
    angle = np.radians(30)
    quat = np.array([0, 0, np.sin(angle / 2), np.cos(angle / 2)])  # 30 degrees about z
    st = {"Position": c + rng.uniform(-1, 1, (n, 3)) * (size / 2 + 4),
          "Velocity": rng.uniform(-200, 200, (n, 3)), "CollisionRadius": rng.uniform(1, 3, n)}
    inv = quat * [-1, -1, -1, 1]

    def sdf(x):
        s, grad = ref.box_sdf(ref.rotate(inv, x - c), size / 2)
        return s, ref.rotate(quat, grad)

    def face(a):
        def at(x, r):
            local = ref.rotate(inv, x - c)
            g = np.zeros(3)
            g[a] = 1.0 if local[a] >= 0 else -1.0
            return abs(local[a]) - size[a] / 2 + r, -ref.rotate(quat, g)
        return at

    # a container: each face a plane, x, y, z (several per particle in the corners)
    faces = [face(a) for a in range(3)] if inside else None
    _collider_matches_its_sdf({"boxes": [{"center": list(c), "size": list(size),
                                          "orientation": list(quat), "inside": inside}]},
                              st, sdf, inside, faces)


@pytest.mark.parametrize("shape", ["capsule", "cylinder"])
@pytest.mark.parametrize("inside", [False, True])
def test_collision_against_capsules_and_cylinders(shape, inside):
    """Each is, at the particle, the plane tangent to it (its signed distance and
    gradient in numpy), pushed out of an obstacle or held in a container."""
    rng = np.random.default_rng(11)
    n, c = 64, np.array([4.0, -2.0, 6.0])
    angle = np.radians(40)
    quat = np.array([np.sin(angle / 2), 0, 0, np.cos(angle / 2)])  # 40 degrees about x
    a, b, big, height = c + [-20, 0, 0], c + [25, 10, 5], 15.0, 50.0
    if shape == "capsule":
        collider = {"capsules": [{"a": list(a), "b": list(b), "radius": big, "inside": inside}]}
        extent = np.array([45.0, 30.0, 30.0])
    else:
        collider = {"cylinders": [{"center": list(c), "radius": big, "height": height,
                                   "orientation": list(quat), "inside": inside}]}
        extent = np.array([20.0, 32.0, 32.0])
    st = {"Position": c + rng.uniform(-1, 1, (n, 3)) * extent,
          "Velocity": rng.uniform(-200, 200, (n, 3)), "CollisionRadius": rng.uniform(1, 3, n)}
    inv = quat * [-1, -1, -1, 1]

    def sdf(x):
        if shape == "capsule":
            return ref.capsule_sdf(x, a, b, big)
        s, grad = ref.cylinder_sdf(ref.rotate(inv, x - c), big, height / 2)
        return s, ref.rotate(quat, grad)

    def side(x, r):
        local = ref.rotate(inv, x - c)
        rho = np.hypot(local[0], local[1])
        return rho - big + r, -ref.rotate(quat, np.array([local[0] / rho, local[1] / rho, 0.0]))

    def cap(x, r):
        local = ref.rotate(inv, x - c)
        return abs(local[2]) - height / 2 + r, -ref.rotate(quat, np.array([0, 0, np.sign(local[2]) or 1.0]))

    # a cylinder container: its side, then its cap, each a plane
    faces = [side, cap] if inside and shape == "cylinder" else None
    _collider_matches_its_sdf(collider, st, sdf, inside, faces)


SHEETS = {"rectangles": ({"size": [60.0, 30.0]}, (30.0, 15.0, 0.0), [40.0, 25.0, 8.0]),
          "discs": ({"radius": 30.0, "hole_radius": 8.0}, (30.0, 8.0, 0.0), [36.0, 36.0, 8.0]),
          "funnels": ({"bottom_radius": 6.0, "top_radius": 30.0, "height": 40.0},
                      (6.0, 30.0, 20.0), [34.0, 34.0, 24.0])}


@pytest.mark.parametrize("kind", list(SHEETS))
def test_collision_against_thin_sheets(kind):
    """A rectangle, a disc with an orifice, a funnel: at each particle the plane through
    the sheet's closest point, from either side; rims and the orifice's edge included."""
    rng = np.random.default_rng(12)
    n, c = 64, np.array([3.0, -4.0, 12.0])
    angle = np.radians(25)
    quat = np.array([0, np.sin(angle / 2), 0, np.cos(angle / 2)])  # 25 degrees about y
    inputs, shape, extent = SHEETS[kind]
    local = rng.uniform(-1, 1, (n, 3)) * extent
    if kind == "funnels":  # near the wall, inside and out, and past both rims
        rho = np.interp(local[:, 2], [-20, 20], [6, 30]) + rng.uniform(-3.5, 3.5, n)
        phi = rng.uniform(0, 2 * np.pi, n)
        local[:, 0], local[:, 1] = rho * np.cos(phi), rho * np.sin(phi)
    else:
        local[:, 2] = rng.uniform(-4, 4, n)
    st = {"Position": c + ref.rotate(quat, local), "Velocity": rng.uniform(-200, 200, (n, 3)),
          "CollisionRadius": rng.uniform(1, 3, n)}
    inv = quat * [-1, -1, -1, 1]

    def sdf(x):
        p = ref.rotate(inv, x - c)
        delta = p - ref.sheet_point(kind, p, shape)
        d = np.linalg.norm(delta)
        return d, ref.rotate(quat, delta / d)

    _collider_matches_its_sdf({kind: [{"center": list(c), "orientation": list(quat), **inputs}]},
                              st, sdf, False)


def test_disc_hole_must_be_inside_it():
    from conftest import problems_after

    g = system({"particle_spawn": [{"module": "set_parameters", "values": {
        "Particles.Position": [0, 0, 0], "Particles.Velocity": [0, 0, 0]}}],
        "particle_update": [{"module": "collision", "discs": [{"radius": 5, "hole_radius": 6}]}]})
    got = problems_after(g, lambda g: None)
    assert list(got) == ["emitters[0].particle_update[0].discs[0]"], got
    assert "less than radius" in got["emitters[0].particle_update[0].discs[0]"]


def test_rolling_inputs_are_checked():
    from conftest import problems_after

    def update(calls):
        return system({"particle_spawn": [{"module": "set_parameters", "values": {
            "Particles.Position": [0, 0, 0], "Particles.Velocity": [0, 0, 0]}}],
            "particle_update": calls})
    got = problems_after(update([{"module": "collision", "rolling_resistance": 0.1}]), lambda g: None)
    assert list(got) == ["emitters[0].particle_update[0].rolling_resistance"]
    assert "rolling" in got["emitters[0].particle_update[0].rolling_resistance"]
    got = problems_after(update([{"module": "collision", "rolling": True}]), lambda g: None)
    assert any("RotationalInertia" in m for m in got.values()), got


@pytest.mark.parametrize("shape", ["sphere", "box", "cylinder"])
def test_measure_volume_matches_reference(shape):
    rng = np.random.default_rng(13)
    n = 200
    st = {"Position": rng.uniform(-40, 40, (n, 3)), "Velocity": rng.uniform(-100, 100, (n, 3)),
          "CollisionRadius": rng.uniform(0.5, 2.0, n)}
    c, rad, size, h = np.array([2.0, -1.0, 3.0]), 25.0, np.array([50.0, 30.0, 40.0]), 35.0
    g = force_graph([{"module": "measure_volume", "shape": shape, "center": list(c),
                      "radius": rad, "size": list(size), "height": h}])
    g["emitters"][0]["particle_spawn"][0]["values"]["Particles.CollisionRadius"] = 1.0
    g["emitters"][0]["capacity"] = n
    sim, p = run(g, state=st)
    d = f64(st["Position"]) - c
    inside = {"sphere": np.linalg.norm(d, axis=1) < rad,
              "box": (np.abs(d) < size / 2).all(axis=1),
              "cylinder": (np.hypot(d[:, 0], d[:, 1]) < rad) & (np.abs(d[:, 2]) < h / 2)}[shape]
    vol = {"sphere": 4 / 3 * np.pi * rad ** 3, "box": size.prod(), "cylinder": np.pi * rad ** 2 * h}[shape]
    s = sim.stats("E")
    assert 10 < inside.sum() < n
    assert s["inside"] == inside.sum()
    want = (4 / 3 * np.pi * f64(st["CollisionRadius"])[inside] ** 3).sum() / vol
    assert s["packing_fraction"] == pytest.approx(want, rel=1e-4)
    speed = np.linalg.norm(f64(st["Velocity"])[inside], axis=1).mean()
    assert s["mean_speed"] == pytest.approx(speed, rel=1e-4)


def test_measure_flux_counts_net_crossings_within_its_radius():
    """Particles moving down through z = 0 count +1, up -1, with their mass; outside
    radius nothing; substeps add up."""
    n = 6
    x = np.array([[0, 0, 1.0], [3, 0, 0.5], [0, 4, -0.5], [20, 0, 1.0], [0, 0, 5.0], [1, 1, 0.2]])
    v = np.array([[0, 0, -120.0], [0, 0, -120.0], [0, 0, 120.0], [0, 0, -120.0], [0, 0, -120.0],
                  [0, 0, -6.0]])
    st = {"Position": x, "Velocity": v, "Mass": np.array([1.0, 2.0, 4.0, 8.0, 16.0, 32.0])}
    g = force_graph([{"module": "solve_forces_and_velocity"},
                     {"module": "measure_flux", "point": [0, 0, 0], "normal": [0, 0, 1],
                      "radius": 10.0}])
    g["emitters"][0]["capacity"] = n
    g["emitters"][0]["substeps"] = 2
    sim, p = run(g, state=st)
    # 0 and 1 cross down (+1, +2 kg), 2 up (-1, -4 kg), 3 outside the radius, 4 and 5 too
    # slow or far to reach the plane (dt 1/60 over 2 substeps moves 2 cm at 120 cm/s)
    s = sim.stats("E")
    assert s["crossed"] == 1 and s["crossed_mass"] == pytest.approx(-1.0)
    assert p["Position"][0, 2] < 0 < p["Position"][2, 2]
