"""Emitters that share a neighbour grid (a system-level data interface): cross-emitter PBD
is the one-emitter PBD of the union of their particles, the group runs in lockstep,
mismatched stacks are refused with their places, stats stay per emitter."""

import copy

import numpy as np
import pytest
from conftest import ASSETS
from test_pbd import DT, GRID, pbd_graph, random_state, reference_frame

import takifx
from takifx.graph.errors import GraphError


def shared_graph(names=("A", "B"), **pbd) -> dict:
    """pbd_graph's emitter, once per name, all on the system's grid G."""
    g = pbd_graph(**pbd)
    em = g["emitters"][0]
    del em["data_interfaces"]
    g["emitters"] = [{**copy.deepcopy(em), "name": n} for n in names]
    g["data_interfaces"] = {"G": GRID}
    return g


def split(st: dict, cut: int) -> tuple[dict, dict]:
    a = {k: v[:cut] for k, v in st.items()}
    b = {k: v[cut:] for k, v in st.items()}
    b["UniqueID"] = np.arange(len(b["Position"]))
    return a, b


def union_of(sim, names=("A", "B")) -> dict:
    parts = [sim.particles(n) for n in names]
    return {k: np.concatenate([p[k] for p in parts]) for k in ("Position", "Velocity",
                                                                 "Previous.Position")}


CASES = [dict(), dict(static_friction=0.4, kinetic_friction=0.3, unyielding_mass_percentage=0.6),
         dict(restitution=0.5, max_depenetration_speed=80.0, stack_mass_scaling=0.05),
         dict(averaging="pair", static_friction=0.4, kinetic_friction=0.3)]


@pytest.mark.parametrize("inputs", CASES, ids=[str(c) or "seed" for c in CASES])
def test_cross_emitter_pbd_is_the_one_emitter_pbd_of_the_union(inputs):
    """Particles 0..39 in A and the rest in B collide exactly as all 90 in one emitter (the
    union in emitter order): the same sums in the same order, so bitwise; and both match
    the numpy reference."""
    st = random_state(90, seed=3)
    one = takifx.Simulation.from_dict(pbd_graph(**inputs))
    one.set_particles("E", st)
    one.step(1)
    two = takifx.Simulation.from_dict(shared_graph(**inputs))
    a, b = split(st, 40)
    two.set_particles("A", a)
    two.set_particles("B", b)
    two.step(1)
    got, want = union_of(two), one.particles("E")
    for k in got:
        assert np.array_equal(got[k], want[k]), k
    assert two.stats("A")["contacts"] + two.stats("B")["contacts"] == one.stats("E")["contacts"]
    x, v, contacts, _ = reference_frame(
        st, upct=inputs.get("unyielding_mass_percentage", 1.0),
        mus=inputs.get("static_friction", 0.0), muk=inputs.get("kinetic_friction", 0.0),
        kstack=inputs.get("stack_mass_scaling", 0.0), cap=inputs.get("max_depenetration_speed"),
        restitution=inputs.get("restitution", 0.0), averaging=inputs.get("averaging", "particle"))
    assert contacts > 20
    assert np.abs(got["Position"] - x).max() <= 1e-4
    assert np.abs(got["Velocity"] - v).max() <= 1e-4 / DT


def test_each_emitter_keeps_its_own_inputs_across_the_contact():
    """A's spheres have friction 0.6, B's none: a contact's coefficient combines the two
    (average), as the numpy reference with per-particle coefficients."""
    st = random_state(80, seed=11)
    g = shared_graph()
    g["emitters"][0]["simulation_stages"][1]["modules"][0].update(static_friction=0.6,
                                                                  kinetic_friction=0.5)
    sim = takifx.Simulation.from_dict(g)
    a, b = split(st, 30)
    sim.set_particles("A", a)
    sim.set_particles("B", b)
    sim.step(1)
    mus = np.where(np.arange(80) < 30, 0.6, 0.0)
    muk = np.where(np.arange(80) < 30, 0.5, 0.0)
    x, v, _, _ = reference_frame(st, mus=mus, muk=muk)
    got = union_of(sim)
    assert np.abs(got["Position"] - x).max() <= 1e-4
    plain, _, _, _ = reference_frame(st)
    assert np.abs(got["Position"] - plain).max() > 1e-2  # the friction acted


def test_a_light_ball_moves_a_heavy_rock_only_by_its_mass_share():
    """One ball (1 kg) in A overlapping one rock (9 kg) in B: the overlap splits 9:1 and
    the pair's momentum is unchanged."""
    sim = takifx.Simulation.from_dict(shared_graph(iterations=1))
    r = 5.0
    sim.set_particles("A", {"Position": np.array([[0.0, 0.0, 0.0]]), "Mass": np.array([1.0]),
                            "CollisionRadius": np.array([r])})
    sim.set_particles("B", {"Position": np.array([[8.0, 0.0, 0.0]]), "Mass": np.array([9.0]),
                            "CollisionRadius": np.array([r])})
    sim.step(1)
    xa, xb = sim.particles("A")["Position"][0], sim.particles("B")["Position"][0]
    overlap = 2 * r - 8.0
    assert xa[0] == pytest.approx(-0.9 * overlap, rel=1e-5)
    assert xb[0] == pytest.approx(8.0 + 0.1 * overlap, rel=1e-5)
    va, vb = sim.particles("A")["Velocity"][0], sim.particles("B")["Velocity"][0]
    assert np.abs(1.0 * va + 9.0 * vb).max() <= 1e-3


def test_lockstep_over_frames_with_substeps_and_colliders_stays_the_union():
    """100 frames, 3 substeps, gravity, a floor in the PBD stage: still bitwise the union,
    and the grid's losses are counted per emitter."""
    def em(name):
        e = copy.deepcopy(shared_graph()["emitters"][0])
        e.update(name=name, substeps=3)
        e["particle_update"] = [{"module": "gravity_force"}, {"module": "solve_forces_and_velocity"}]
        e["simulation_stages"][1]["modules"].append({"module": "collision"})  # the floor
        e["simulation_stages"][1]["modules"][0].update(static_friction=0.3, kinetic_friction=0.2)
        return e
    grid = {**GRID, "center": [0, 0, 90]}
    one = {"name": "t", "seed": 7, "fixed_dt": DT,
           "emitters": [{**em("E"), "data_interfaces": {"G": grid}}]}
    two = {"name": "t", "seed": 7, "fixed_dt": DT, "data_interfaces": {"G": grid},
           "emitters": [em("A"), em("B")]}
    rng = np.random.default_rng(1)
    n, cut = 100, 37
    st = {"Position": rng.uniform([-30, -30, 5], [30, 30, 60], (n, 3)),
          "CollisionRadius": rng.uniform(3, 6, n),
          "Mass": np.where(np.arange(n) < cut, rng.uniform(0.5, 1, n), rng.uniform(20, 40, n)),
          "Unyielding": np.zeros(n, bool)}
    st["Position"][-1] = [0, 0, 250]  # above the grid: counted as B's, not A's
    s1, s2 = takifx.Simulation.from_dict(one), takifx.Simulation.from_dict(two)
    s1.set_particles("E", st)
    for name, part in zip("AB", split(st, cut)):
        s2.set_particles(name, part)
    s1.step(1)
    s2.step(1)
    assert s2.stats("A")["grid_out_of_grid"] == 0
    assert s2.stats("B")["grid_out_of_grid"] >= 1
    s1.step(99)
    s2.step(99)
    got, want = union_of(s2), s1.particles("E")
    for k in got:
        assert np.array_equal(got[k], want[k]), k


def overlaps(p, q, same=False):
    """(overlap / contact distance) of every pair of p's and q's spheres."""
    d = np.linalg.norm(p["Position"][:, None] - q["Position"][None], axis=2)
    cd = p["CollisionRadius"][:, None] + q["CollisionRadius"][None]
    rel = (cd - d) / cd
    if same:
        np.fill_diagonal(rel, -1.0)
    return rel


def test_the_pile_asset_settles_without_balls_and_rocks_overlapping():
    sim = takifx.Simulation.from_file(ASSETS / "pbd_pile.json")
    sim.step(360)
    balls, rocks = sim.particles("Balls"), sim.particles("Rocks")
    assert len(balls["Position"]) == 240 and len(rocks["Position"]) == 36
    assert rocks["Mass"].min() > 5 * balls["Mass"].max()
    assert overlaps(balls, rocks).max() < 0.05
    assert overlaps(balls, balls, True).max() < 0.05
    assert overlaps(rocks, rocks, True).max() < 0.05
    speed = np.linalg.norm(np.concatenate([balls["Velocity"], rocks["Velocity"]]), axis=1)
    assert np.median(speed) < 5.0  # it came to rest (a few still roll)
    # they rest on each other: some rocks lie on balls, and the pile is more than a layer
    touching = overlaps(balls, rocks) > -0.02
    assert touching.any(axis=0).sum() >= 10
    for name in ("Balls", "Rocks"):
        s = sim.stats(name)
        assert s["grid_out_of_grid"] == s["grid_overflow"] == s["nan_count"] == 0


def graph_problems(g) -> dict[str, str]:
    with pytest.raises(GraphError) as e:
        takifx.Simulation.from_dict(g)
    return {p.path: p.message for p in e.value.problems}


def test_mismatched_lockstep_stacks_are_refused_with_their_places():
    g = shared_graph()
    b = g["emitters"][1]
    b["substeps"] = 2
    b["simulation_stages"][1]["iterations"] = 3
    b["simulation_stages"][1]["modules"][0]["friction_combine"] = "max"
    got = graph_problems(g)
    assert "shares a data interface with 'A'" in got["emitters[1].substeps"]
    assert "needs 4 iterations" in got["emitters[1].simulation_stages[1].iterations"]
    assert "friction_combine: 'average' there, 'max' here" in \
        got["emitters[1].simulation_stages[1].modules[0].module"]
    g = shared_graph()
    g["emitters"][1]["simulation_stages"][0]["name"] = "bins"
    got = graph_problems(g)
    assert "same stages in the same order ('grid', 'pbd'), not 'bins', 'pbd'" in \
        got["emitters[1].simulation_stages"]
    g = shared_graph()
    g["emitters"][1]["simulation_stages"][1]["modules"].append({"module": "collision"})
    got = graph_problems(g)
    assert "the same modules in the same order (pbd_particle_collision), not " \
        "pbd_particle_collision, collision" in got["emitters[1].simulation_stages[1].modules"]
    g = shared_graph()
    g["emitters"][1]["simulation_stages"][1]["modules"][0]["grid"] = "g"
    got = graph_problems(g)
    assert got["emitters[1].simulation_stages[1].modules[0].grid"].startswith(
        "no data interface 'g' in this emitter or the system")


def test_an_emitter_grid_shadows_the_system_one_with_a_warning():
    from takifx.graph import compile_data
    from takifx.graph.plan import lint

    g = shared_graph()
    g["emitters"][1]["data_interfaces"] = {"G": GRID}  # B keeps to itself
    p = compile_data(g)
    assert p.shared == {"G": (0,)} and p.groups == ((0,), (1,))
    assert any("emitters[1] (B): its data interface 'G' shadows the system's" in w
               for w in lint(p))


def test_explain_shows_the_shared_grid_and_the_lockstep_group():
    from takifx.graph import compile_file
    from takifx.graph.plan import describe

    text = describe(compile_file(ASSETS / "pbd_pile.json"))
    assert "system data interface 'Shared' (neighbor_grid_3d), shared by Balls, Rocks" in text
    assert "lockstep: Balls, Rocks" in text
    assert "uses   Shared (shared with Rocks)" in text


def test_the_viewer_graph_has_the_shared_grid_between_the_emitters():
    from takifx.graph import compile_file
    from takifx.runtime.recorder import graph_of

    ids, labels, edges, _ = graph_of(compile_file(ASSETS / "pbd_pile.json"))
    node = "data_interfaces/Shared"
    assert labels[ids.index(node)] == "Shared (neighbor_grid_3d)\nshared by Balls, Rocks"
    assert {e for e in edges if node in e} == {
        ("Balls/Populate Grid/0", node), ("Rocks/Populate Grid/0", node),
        (node, "Balls/Collide/0"), (node, "Rocks/Collide/0")}


def reader_graph() -> dict:
    """Leaders move in x; Before (ahead of them in the frame order) and After (behind)
    copy their positions by index, and by UniqueID through an attribute of their own."""
    def follower(name):
        return {"name": name, "capacity": 32,
                "emitter_update": [{"module": "spawn_burst_instantaneous", "count": 12}],
                "particle_spawn": [{"module": "set_parameters", "values": {
                    "Particles.LeaderID": {"expr": "11 - Particles.UniqueID"}}}],
                "particle_update": [{"module": "set_parameters", "values": {
                    "Particles.Position": {"attribute": "Leaders.Particles.Position"},
                    "Particles.Velocity": {"attribute": "Leaders.Particles.Position",
                                           "by": "unique_id", "of": "Particles.LeaderID"},
                    "Particles.Mass": {"attribute": "Leaders.Particles.UniqueID"}}}]}
    leaders = {"name": "Leaders", "capacity": 32,
               "emitter_update": [{"module": "spawn_burst_instantaneous", "count": 10}],
               "particle_spawn": [{"module": "box_location", "size": [100, 100, 100]},
                                  {"module": "add_velocity", "velocity": [30, 0, 0]}],
               "particle_update": [{"module": "solve_forces_and_velocity"}]}
    return {"name": "readers", "seed": 3, "fixed_dt": DT,
            "emitters": [follower("Before"), leaders, follower("After")]}


def test_an_emitter_reads_another_emitters_attributes_by_index_and_unique_id():
    sim = takifx.Simulation.from_dict(reader_graph())
    sim.step(1)
    seen = [sim.particles("Leaders")["Position"]]  # the leaders at the end of each frame
    for _ in range(3):
        sim.step(1)
        seen.append(sim.particles("Leaders")["Position"])
    for name, now in (("Before", seen[-2]), ("After", seen[-1])):  # the frame order decides
        p = sim.particles(name)
        ids = p["LeaderID"].astype(int)
        assert np.array_equal(p["Position"][:10], now)  # by index
        assert np.all(p["Position"][10:] == 0.0)  # no leader there: the default
        have = ids < 10  # by UniqueID: leader 11 - own id
        assert np.array_equal(p["Velocity"][have], now[ids[have]])
        assert np.all(p["Velocity"][~have] == 0.0)
        assert np.array_equal(p["Mass"], np.r_[np.arange(10), 0, 0].astype(np.float32))
    assert not np.array_equal(seen[-2], seen[-1])  # so the two orders differ
    from takifx.runtime.recorder import graph_of  # the viewer draws the reads across

    _, _, edges, _ = graph_of(sim.plan)
    assert ("Leaders/particle_update/0", "Before/particle_update/0") in edges
    assert ("Leaders/particle_update/0", "After/particle_update/0") in edges


@pytest.mark.parametrize("value,message", [
    ({"attribute": "Leadrs.Particles.Position"}, "no emitter 'Leadrs'; did you mean 'Leaders'?"),
    ({"attribute": "Leaders.Particles.Positon"},
     "emitter 'Leaders' has no attribute Particles.Positon; did you mean 'Particles.Position'?"),
    ({"attribute": "Leaders.Particles.Position", "by": "uid"},
     "by is one of index, unique_id; got 'uid'"),
    ({"attribute": "Particles.Position", "by": "unique_id"},
     "by and of pick a particle of another emitter ('Emitter.Particles.X')"),
    ({"attribute": "Leaders.Particles.Position", "by": "unique_id", "of": "Particles.Color"},
     "of: Particles.Color is a vec4; a UniqueID is a number"),
])
def test_reading_another_emitter_is_checked_with_a_place(value, message):
    g = reader_graph()
    g["emitters"][0]["particle_spawn"][0]["values"]["Particles.Color"] = [1, 1, 1, 1]
    g["emitters"][0]["particle_update"][0]["values"]["Particles.Position"] = value
    got = graph_problems(g)
    at = "emitters[0].particle_update[0].values.Particles.Position"
    assert message in got.get(at, ""), got
