"""emitter_transform: the emitter's position over its life, newborns placed and aged along
the frame's path (interpolated spawning) — against a numpy reference of the births."""

import numpy as np
import pytest
from conftest import problems_after

import takifx

DT = 1.0 / 60.0
RATE, SPEED, RISE = 600.0, 600.0, 60.0  # spawns/s, emitter cm/s along x, particles' cm/s up


def graph(interpolated=True, position=None, location=None):
    spawn = [{"module": "initialize_particle", "lifetime": 10.0},
             {"module": "add_velocity", "velocity": [0.0, 0.0, RISE]}]
    if location:
        spawn.insert(1, location)
    return {"name": "mv", "fixed_dt": DT, "seed": 1, "emitters": [{
        "name": "E", "capacity": 4000,
        "emitter_update": [
            {"module": "emitter_transform", "interpolated_spawning": interpolated,
             "position": position or {"curve": [[0.0, [0.0, 0.0, 0.0]], [2.0, [2 * SPEED, 0, 0]]],
                                      "of": "Emitter.Age"}},
            {"module": "spawn_rate", "spawn_rate": RATE}],
        "particle_spawn": spawn,
        "particle_update": [{"module": "solve_forces_and_velocity"}]}]}


def births(frames, interpolated):
    """(birth time, x at birth) of every particle, in UniqueID order."""
    per = int(round(RATE * DT))
    t = []
    for j in range(frames):
        for k in range(per):
            t.append(j * DT + ((k + 0.5) / per * DT if interpolated else DT))
    t = np.array(t)
    return t, SPEED * t


@pytest.mark.parametrize("interpolated", [True, False])
def test_newborns_follow_the_emitter_path(interpolated):
    frames = 12
    sim = takifx.Simulation.from_dict(graph(interpolated))
    sim.step(frames)
    p = sim.particles("E")
    t, x = births(frames, interpolated)
    end = frames * DT
    order = np.argsort(p["UniqueID"])
    pos, age = p["Position"][order].astype(np.float64), p["Age"][order].astype(np.float64)
    assert len(pos) == len(t)
    lived = end - t if interpolated else end - (t - DT)  # without: a whole frame's update
    assert np.abs(age - lived).max() < 1e-5
    assert np.abs(pos[:, 0] - x).max() < 1e-3
    assert np.abs(pos[:, 2] - RISE * lived).max() < 1e-3
    distinct = len(np.unique(np.round(pos[:, 0], 2)))
    assert distinct == (len(t) if interpolated else frames)  # a stream, or a clump per frame


def test_a_literal_position_offsets_the_locations():
    g = graph(position=[100.0, -50.0, 20.0],
              location={"module": "sphere_location", "radius": 5.0, "center": [0, 0, 0]})
    sim = takifx.Simulation.from_dict(g)
    sim.step(3)
    p = sim.particles("E")
    x = p["Position"].astype(np.float64)
    lived = p["Age"].astype(np.float64)
    d = np.linalg.norm(x - [100.0, -50.0, 20.0] - np.outer(lived, [0, 0, RISE]), axis=1)
    assert (d <= 5.0 + 1e-3).all() and d.max() > 3.0


def test_the_position_must_be_known_on_the_host():
    got = problems_after(graph(position={"expr": "Particles.Age * 2.0"}), lambda g: None)
    assert list(got) == ["emitters[0].emitter_update[0].position"], got


def test_sparks_trail_asset_leaves_a_ring():
    """The emitter circles (a curve of Emitter.LoopedAge, looping every 2 s) at 900
    sparks/s: the last frame's 15 newborns lie along its arc in birth order (interpolated
    spawning), on the ring's radius."""
    from conftest import ASSETS

    sim = takifx.Simulation.from_file(ASSETS / "sparks_trail.json")
    sim.step(150)  # past the first loop: the curve of LoopedAge starts again
    p = sim.particles("Sparks")
    last = p["UniqueID"] >= p["UniqueID"].max() - 14
    age = p["Age"][last].astype(np.float64)[:, None]
    born_at = (p["Position"][last] - p["Velocity"][last] * age).astype(np.float64)  # ~birthplace
    order = np.argsort(p["UniqueID"][last])
    angle = np.unwrap(np.arctan2(born_at[order, 1], born_at[order, 0]))
    assert len(angle) == 15
    assert np.abs(np.hypot(born_at[:, 0], born_at[:, 1]) - 80).max() < 1.0
    assert np.corrcoef(np.arange(15), angle)[0, 1] > 0.95  # along the arc in birth order
    span = angle[-1] - angle[0]  # 14/15 of one frame's arc, 2 pi / 120 rad
    assert span == pytest.approx(14 / 15 * 2 * np.pi / 120, rel=0.2)


def test_one_transform_per_emitter():
    def twice(g):
        g["emitters"][0]["emitter_update"].append({"module": "emitter_transform"})
    got = problems_after(graph(), twice)
    assert list(got) == ["emitters[0].emitter_update[2].module"], got
    assert "already has one at emitters[0].emitter_update[0]" in got["emitters[0].emitter_update[2].module"]


@pytest.mark.parametrize("speed", [300.0, 1200.0])
def test_spawn_per_unit_leaves_a_trail_of_constant_density(speed):
    """One particle per 5 cm travelled at any speed (the fraction carries), evenly along
    the path with interpolated spawning; a teleport past max_movement spawns nothing."""
    g = graph(position={"curve": [[0.0, [0.0, 0.0, 0.0]], [1.0, [speed, 0, 0]],
                                  [1.0001, [speed + 5000.0, 0, 0]], [3.0, [speed + 5000.0, 0, 0]]],
                        "of": "Emitter.Age"})
    g["emitters"][0]["emitter_update"][1] = {"module": "spawn_per_unit", "spawn_spacing": 5.0,
                                             "max_movement": 1000.0}
    sim = takifx.Simulation.from_dict(g)
    sim.step(60)
    p = sim.particles("E")
    assert len(p["UniqueID"]) == int(speed / 5.0 + 1e-6)
    x0 = np.sort((p["Position"][:, 0] - 0.0).astype(np.float64))  # no velocity along x
    gaps = np.diff(x0)
    assert np.abs(gaps - 5.0).max() < 0.05 * 5.0 + 1e-3 * speed / 60  # even, frame to frame
    sim.step(2)  # the jump: 5000 cm in one frame
    assert sim.stats("E")["spawned"] == 0
    sim.step(5)  # standing still: nothing
    assert sim.stats("E")["spawned"] == 0


def test_spawn_per_unit_needs_an_emitter_transform():
    def no_transform(g):
        ups = g["emitters"][0]["emitter_update"]
        ups[:] = [{"module": "spawn_per_unit"}]
    got = problems_after(graph(location={"module": "sphere_location"}), no_transform)
    assert list(got) == ["emitters[0].emitter_update[0].module"], got


@pytest.mark.parametrize("substeps", [1, 3])
def test_local_space_particles_move_with_the_emitter(substeps):
    """Every particle follows the emitter's translation (at any substep count): all sit
    at its current x; their own motion (up) is unchanged."""
    g = graph()
    g["emitters"][0]["emitter_update"][0]["local_space"] = True
    g["emitters"][0]["substeps"] = substeps
    sim = takifx.Simulation.from_dict(g)
    frames = 9
    sim.step(frames)
    p = sim.particles("E")
    x, age = p["Position"].astype(np.float64), p["Age"].astype(np.float64)
    assert len(x) == frames * 10
    assert np.abs(x[:, 0] - SPEED * frames * DT).max() < 1e-3
    assert np.abs(x[:, 2] - RISE * age).max() < 1e-3
    assert len(np.unique(np.round(age, 5))) == frames  # whole frames: no interpolation


def _quat(deg):
    from takifx.modules.emitter_transform import euler_quaternion

    return np.array(euler_quaternion(deg))


def _turn(q, x):
    u, w = q[:3], q[3]
    t = 2 * np.cross(u, x)
    return x + w * t + np.cross(u, t)


def test_euler_order_is_x_then_y_then_z():
    q = _quat((90.0, 0.0, 90.0))  # x -> x, then z: y -> z -> z; x -> x -> y
    assert np.allclose(_turn(q, np.array([1.0, 0, 0])), [0, 1, 0], atol=1e-12)
    assert np.allclose(_turn(q, np.array([0, 1.0, 0])), [0, 0, 1], atol=1e-12)


def _burst(transform=None, update=()):
    g = {"name": "rot", "fixed_dt": DT, "seed": 3, "emitters": [{
        "name": "E", "capacity": 64,
        "emitter_update": [{"module": "spawn_burst_instantaneous", "count": 40}],
        "particle_spawn": [{"module": "initialize_particle", "lifetime": 10.0},
                           {"module": "box_location", "size": [10, 6, 4], "center": [2, 1, 0]},
                           {"module": "add_velocity", "velocity": {
                               "random_range": [[-50, -50, -50], [50, 50, 50]]}}],
        "particle_update": list(update)}]}
    if transform:
        g["emitters"][0]["emitter_update"].insert(0, {"module": "emitter_transform", **transform})
    sim = takifx.Simulation.from_dict(g)
    sim.step(1)
    p = sim.particles("E")
    order = np.argsort(p["UniqueID"])
    return p["Position"][order].astype(np.float64), p["Velocity"][order].astype(np.float64)


@pytest.mark.parametrize("interpolated", [True, False])
def test_rotation_and_scale_place_newborns_in_the_emitters_frame(interpolated):
    """A burst's points and velocities are the emitter frame's: position + R (scale * x)
    and R v, against the same draws without a transform (a constant transform: the same
    with interpolation, but for the back-step along v, which a burst at f = 1/2 takes)."""
    x, v = _burst()
    rot, scale, at = (30.0, -20.0, 90.0), np.array([2.0, 1.0, 0.5]), np.array([100.0, -5.0, 8.0])
    y, w = _burst({"position": list(at), "rotation": list(rot), "scale": list(scale),
                   "interpolated_spawning": interpolated})
    q = _quat(rot)
    want_v = np.array([_turn(q, a) for a in v])
    n = len(x)
    f = (np.arange(n) + 0.5) / n if interpolated else np.zeros(n)
    want_x = at + np.array([_turn(q, a) for a in scale * x]) - want_v * (f * DT)[:, None]
    assert np.abs(w - want_v).max() < 1e-3
    assert np.abs(y - want_x).max() < 1e-3


def test_a_turning_emitter_sprays_along_its_arc():
    """Rotation as a curve of Emitter.Age (a full turn a second about z, 6 degrees a
    frame): newborn k of a frame's n leaves at fraction (k + 1/2) / n of the frame's
    turn, the nlerp of the frame's two rotations (numpy twin)."""
    g = graph(position=[0.0, 0.0, 0.0])
    em = g["emitters"][0]
    em["emitter_update"][0]["rotation"] = {"curve": [[0.0, [0, 0, 0]], [1.0, [0, 0, 360.0]]],
                                           "of": "Emitter.Age"}
    em["particle_spawn"][1] = {"module": "set_parameters", "values": {"Particles.Position": [10.0, 0, 0]}}
    em["particle_update"] = []
    frames = 5
    sim = takifx.Simulation.from_dict(g)
    sim.step(frames)
    p = sim.particles("E")
    got = p["Position"][np.argsort(p["UniqueID"])].astype(np.float64)
    per = int(round(RATE * DT))
    want = []
    for j in range(frames):
        a, b = _quat((0, 0, 360.0 * j * DT)), _quat((0, 0, 360.0 * (j + 1) * DT))
        if a @ b < 0:
            b = -b
        for k in range(per):
            f = (k + 0.5) / per
            q = (1 - f) * a + f * b
            want.append(_turn(q / np.linalg.norm(q), np.array([10.0, 0, 0])))
    assert np.abs(got - np.array(want)).max() < 1e-4
    angle = np.degrees(np.arctan2(got[:, 1], got[:, 0]))
    assert np.all(np.diff(angle) > 0) and 28 < angle[-1] < 30  # one stream, in order


@pytest.mark.parametrize("substeps", [1, 3])
def test_local_space_particles_turn_with_the_emitter(substeps):
    """A quarter turn a second about z and a doubling of x scale, in local space: after
    one second every particle is where the emitter's frame carries its birth point, and
    its velocity is turned by the quarter turn (no solver moves them here)."""
    x, v = _burst()
    g_rot = {"position": [5.0, 0.0, 0.0], "local_space": True,
             "rotation": {"curve": [[0.0, [0, 0, 0]], [1.0, [0, 0, 90.0]]], "of": "Emitter.Age"},
             "scale": {"curve": [[0.0, [1, 1, 1]], [1.0, [2, 1, 1]]], "of": "Emitter.Age"}}
    g = {"name": "rot", "fixed_dt": DT, "seed": 3, "emitters": [{
        "name": "E", "capacity": 64, "substeps": substeps,
        "emitter_update": [{"module": "emitter_transform", **g_rot},
                           {"module": "spawn_burst_instantaneous", "count": 40}],
        "particle_spawn": [{"module": "initialize_particle", "lifetime": 10.0},
                           {"module": "box_location", "size": [10, 6, 4], "center": [2, 1, 0]},
                           {"module": "add_velocity", "velocity": {
                               "random_range": [[-50, -50, -50], [50, 50, 50]]}}],
        "particle_update": []}]}
    sim = takifx.Simulation.from_dict(g)
    sim.step(60)
    p = sim.particles("E")
    order = np.argsort(p["UniqueID"])
    y, w = p["Position"][order].astype(np.float64), p["Velocity"][order].astype(np.float64)
    q = _quat((0, 0, 90.0))
    # born in the frame at t = 0 (scale 1, no turn), carried to t = 1 s
    want = [5.0, 0, 0] + np.array([_turn(q, a) for a in x * [2.0, 1.0, 1.0]])
    assert np.abs(y - want).max() < 2e-3
    assert np.abs(w - np.array([_turn(q, a) for a in v])).max() < 2e-3
