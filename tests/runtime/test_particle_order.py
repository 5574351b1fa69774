"""Particles stored in cell order (docs/design.md, "Particle order"): where it is on, the
store really is permuted into the grid's order, readers still see UniqueID order, the
grid's places follow the store, a full cell keeps its first particles by UniqueID, and
the physics is the UniqueID-ordered run's up to float rounding."""

import copy

import numpy as np
import pytest
from conftest import load_asset, system
from test_grid import grid_graph
from test_pbd import GRID, pbd_graph, random_state

import takifx
from takifx.graph.compile import compile_data
from takifx.graph.plan import CELL_ORDER_MIN_CAPACITY, describe
from takifx.runtime.simulation import REORDER_EVERY, unique_id_order


def big(g: dict) -> dict:
    """The graph with every emitter's capacity at the least that is stored in cell order."""
    g = copy.deepcopy(g)
    for em in g["emitters"]:
        em["capacity"] = CELL_ORDER_MIN_CAPACITY
    return g


def ordered_pbd_graph(**pbd) -> dict:
    return big(pbd_graph(**pbd))


def cell_order(g: dict) -> list:
    return [em.cell_order for em in compile_data(g).emitters]


def with_kills(g: dict) -> dict:
    """Every 7th particle is removed in frame 3 (removals reorder at once)."""
    g = copy.deepcopy(g)
    g["emitters"][0]["particle_update"].append({"module": "kill_particles", "kill": {
        "expr": "Particles.UniqueID - 7 * floor(Particles.UniqueID / 7) == 3 and "
                "Engine.Time > 2.5 * Engine.DeltaTime and Engine.Time < 3.5 * Engine.DeltaTime"}})
    return g


def store(sim, name="E") -> dict:
    """The raw store, in its own order (what the kernels see)."""
    return sim.emitters[name].store()


def test_where_cell_order_is_on():
    assert cell_order(pbd_graph()) == [None]  # 128 places: it fits in cache anyway
    assert cell_order(ordered_pbd_graph()) == ["G"]
    off = ordered_pbd_graph()
    off["emitters"][0]["particle_order"] = "unique_id"
    assert cell_order(off) == [None]
    capped = ordered_pbd_graph()
    capped["emitters"][0]["data_interfaces"]["G"] = {**GRID, "max_neighbors_per_cell": 4}
    assert cell_order(capped) == ["G"]  # its own capped grid: cells sorted by UniqueID
    # a grid shared by two emitters: on for both, unless it is capped
    shared = ordered_pbd_graph()
    em = shared["emitters"][0]
    del em["data_interfaces"]
    shared["emitters"] = [{**copy.deepcopy(em), "name": n} for n in "AB"]
    shared["data_interfaces"] = {"G": GRID}
    assert cell_order(shared) == ["G", "G"]
    shared["data_interfaces"]["G"] = {**GRID, "max_neighbors_per_cell": 4}
    assert cell_order(shared) == [None, None]
    # another emitter's attribute read, either way round: off for both
    reading = ordered_pbd_graph()
    reading["emitters"].append({"name": "R", "capacity": 8, "particle_update": [
        {"module": "set_parameters", "values": {"Particles.Velocity": {
            "attribute": "E.Particles.Velocity"}}}]})
    assert cell_order(reading) == [None, None]
    # no grid, or events sent (numbered in store order): off
    assert cell_order(big(system({"particle_spawn": [{"module": "set_parameters", "values": {
        "Particles.Position": [0, 0, 0]}}]}))) == [None]
    plan = compile_data(big(load_asset("sparks_on_impact.json")))
    sending = [em for em in plan.emitters if any(c.module.events() for c in em.calls())]
    assert sending and all(em.cell_order is None for em in sending)
    assert "are stored in 'G''s cell order (read back in UniqueID order)" in \
        describe(compile_data(ordered_pbd_graph()))
    assert "are stored in UniqueID order" in describe(compile_data(off))


def run(g: dict, frames: int, st: dict):
    sim = takifx.Simulation.from_dict(g)
    sim.set_particles("E", st)
    sim.step(frames)
    return sim


def test_the_store_is_permuted_and_read_back_in_unique_id_order():
    st = random_state(90, seed=5)
    g = with_kills(ordered_pbd_graph())
    ordered, plain = copy.deepcopy(g), copy.deepcopy(g)
    plain["emitters"][0]["particle_order"] = "unique_id"
    a, b = run(ordered, 0, st), run(plain, 0, st)
    done = 0
    for frames in (3, 4, 2 * REORDER_EVERY + 1):
        a.step(frames - done)
        b.step(frames - done)
        done = frames
        raw, pa, pb = store(a), a.particles("E"), b.particles("E")
        assert np.array_equal(pa["UniqueID"], pb["UniqueID"])  # the same survivors,
        assert np.all(np.diff(pa["UniqueID"]) > 0)               # read in UniqueID order
        if frames >= 4:
            assert len(pa["UniqueID"]) == 90 - 13  # ids 3, 10, .., 87 went in frame 3
        assert not np.all(np.diff(raw["UniqueID"]) > 0)  # the store itself is not
        order = unique_id_order(raw["UniqueID"])
        for k in pa:
            assert np.array_equal(pa[k], raw[k][order]), k
        # the same physics up to float rounding (sums over neighbours in another order)
        assert np.abs(pa["Position"] - pb["Position"]).max() < 1e-3
        assert np.abs(pa["Velocity"] - pb["Velocity"]).max() < 1e-3 * 60


def test_read_back_order_follows_spawns_and_reorders_frame_by_frame():
    """The UniqueID order is kept between frames until the store moves: a frame's spawns
    and every reorder must replace it (read every frame, each against the raw store)."""
    g = big(system({
        "emitter_update": [{"module": "spawn_burst_instantaneous", "count": 300, "spawn_time": 0.0},
                           {"module": "spawn_burst_instantaneous", "count": 200, "spawn_time": 0.1}],
        "particle_spawn": [{"module": "initialize_particle", "lifetime": 100.0},
                           {"module": "sphere_location", "radius": 60.0}],
        "particle_update": [{"module": "add_velocity_from_point", "speed": 40.0},
                            {"module": "solve_forces_and_velocity"}],
        "simulation_stages": [{"name": "grid", "modules": [
            {"module": "populate_neighbor_grid", "grid": "G"}]}],
        "data_interfaces": {"G": GRID}}))
    sim = takifx.Simulation.from_dict(g)
    assert sim.plan.emitters[0].cell_order == "G"
    permuted = 0
    for frame in range(2 * REORDER_EVERY + 2):
        sim.step()
        if frame % 3 == 1:
            sim.step()  # two frames between reads now and then
        raw, p = store(sim), sim.particles("E")
        assert len(p["UniqueID"]) == len(raw["UniqueID"]) > 0
        order = unique_id_order(raw["UniqueID"])
        for k in p:
            assert np.array_equal(p[k], raw[k][order]), (frame, k)
        permuted += not np.all(np.diff(raw["UniqueID"]) > 0)
    assert permuted >= 3


def test_after_a_reorder_the_cells_hold_consecutive_places():
    """Right after the reorder (its frame), the grid's cell lists, renumbered to the new
    places, are 0, 1, 2, ... in order (the removed were in no cell: removed in
    particle_update, before the grid's stage), and what grid_cells reports is
    consistent: each listed particle's cell is its cell."""
    st = random_state(90, seed=6)
    sim = run(with_kills(ordered_pbd_graph()), 4, st)  # frame 3 removes and reorders
    e = sim.emitters["E"]
    g = e.interfaces["G"]
    n_in = int(g.start.to_numpy()[-1])
    listed = g.sorted.to_numpy()[:n_in]
    assert np.array_equal(listed, np.arange(n_in)) and n_in == e.alive == 90 - 13
    cells = sim.grid_cells("E", "G")  # in UniqueID places, as particles()
    for c in np.flatnonzero(cells["count"]):
        seg = cells["sorted"][cells["start"][c]: cells["start"][c] + cells["count"][c]]
        seg = seg[seg >= 0]
        assert np.all(cells["cell"][seg] == c)


def test_a_full_cell_keeps_its_lowest_unique_ids_in_a_reordered_store():
    """Particles drift across cells, so after reorders a cell's store order is not its
    UniqueID order: the cap still keeps the lowest UniqueIDs (and counts the rest)."""
    import reference as ref

    g, spec = grid_graph(cap=3)
    g = big(g)
    g["emitters"][0]["particle_update"] = [{"module": "solve_forces_and_velocity"}]
    sim = takifx.Simulation.from_dict(g)
    rng = np.random.default_rng(4)
    x = rng.uniform([-50, -50, -40], [70, 50, 30], (400, 3)).astype(np.float32)
    v = rng.uniform(-300, 300, (400, 3)).astype(np.float32)
    sim.set_particles("E", {"Position": x, "Velocity": v})
    sim.step(REORDER_EVERY + 2)
    assert not np.all(np.diff(store(sim)["UniqueID"]) > 0)  # reordered
    p = sim.particles("E")  # where the last frame binned them
    lin = ref.grid_cells(p["Position"].astype(np.float64), spec["num_cells"],
                         spec["world_bbox_size"], spec["center"])
    cells = sim.grid_cells("E", "G")
    n_cells = int(np.prod(spec["num_cells"]))
    counts = np.bincount(lin[lin >= 0], minlength=n_cells)
    assert np.array_equal(cells["count"], np.minimum(counts, 3))
    mixed = 0
    for c in np.flatnonzero(counts):
        listed = cells["sorted"][cells["start"][c]: cells["start"][c] + counts[c]]
        mixed += not np.all(np.diff(listed) > 0)  # store order within the cell is not id order
        kept = cells["sorted"][cells["start"][c]: cells["start"][c] + cells["count"][c]]
        assert np.array_equal(np.sort(kept), np.flatnonzero(lin == c)[:3]), c
    assert mixed == 0  # listed by UniqueID (capped cells sort by it)
    assert sim.stats("E")["grid_overflow"] == int(np.maximum(counts - 3, 0).sum()) > 0


@pytest.mark.parametrize("ids", [np.array([5, 2, 9, 0, 7]), np.array([10**6, 3, 10**9, 42])])
def test_unique_id_order_is_argsort(ids):
    """Both paths: the scatter (dense ids) and the sort (sparse ones)."""
    assert np.array_equal(unique_id_order(ids), np.argsort(ids))
