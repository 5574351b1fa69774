"""Reading another emitter's particles through a shared grid it does not populate:
neighbor_attraction_force against a numpy reference (the reader runs after the grid's
populators and sees their survivors), on one or two populators and on the emitter's own
grid; frame order and validation."""

import numpy as np
import pytest
from conftest import problems_after

import takifx
from takifx.graph.plan import describe

GRID = {"type": "neighbor_grid_3d", "num_cells": [8, 8, 8], "world_bbox_size": [200, 200, 200]}
RADIUS, STRENGTH = 30.0, 10.0


def rocks(name="Rocks", n=90, grid="Near") -> dict:
    """Still particles that die at random ages (some every frame) and keep being born."""
    return {"name": name, "capacity": 400,
            "emitter_update": [{"module": "spawn_burst_instantaneous", "count": n},
                               {"module": "spawn_rate", "spawn_rate": 600}],
            "particle_spawn": [
                {"module": "initialize_particle", "lifetime": {"random_range": [0.01, 0.12]}},
                {"module": "box_location", "size": [190, 190, 190]}],
            "simulation_stages": [{"name": "Populate", "modules": [
                {"module": "populate_neighbor_grid", "grid": grid}]}]}


def attraction(target="nearest", grid="Near") -> dict:
    return {"module": "neighbor_attraction_force", "grid": grid, "radius": RADIUS,
            "strength": STRENGTH, "falloff_exponent": 1.0, "target": target,
            "outputs": {"nearest_distance": "Particles.Near", "neighbors": "Particles.Count"}}


def dust(target="nearest") -> dict:
    return {"name": "Dust", "capacity": 300,
            "emitter_update": [{"module": "spawn_burst_instantaneous", "count": 200}],
            "particle_spawn": [{"module": "box_location", "size": [200, 200, 200]}],
            "particle_update": [
                {"module": "set_parameters", "values": {"Particles.PhysicsForce": [0, 0, 0]}},
                attraction(target)]}


def reader_graph(target="nearest", populators=("Rocks",)) -> dict:
    """Dust (listed first) pulled toward the particles of the populators of grid Near."""
    return {"name": "reader", "seed": 5, "fixed_dt": 1 / 60, "data_interfaces": {"Near": GRID},
            "emitters": [dust(target)] + [rocks(n, 90 - 30 * k) for k, n in enumerate(populators)]}


def reference(x: np.ndarray, others: np.ndarray, target: str, skip_self: bool = False):
    """(force, nearest distance, count) of neighbor_attraction_force, brute force."""
    d = np.linalg.norm(others[None, :, :] - x[:, None, :], axis=2)
    if skip_self:
        np.fill_diagonal(d, np.inf)
    near = d < RADIUS
    count = near.sum(1)
    nearest = np.where(count > 0, np.where(near, d, np.inf).min(1), RADIUS)
    if target == "nearest":
        t = others[np.argmin(np.where(near, d, np.inf), axis=1)]
    else:
        t = (near[:, :, None] * others[None]).sum(1) / np.maximum(count, 1)[:, None]
    delta = t - x
    dist = np.linalg.norm(delta, axis=1)
    pull = (count > 0) & (dist > 1e-4)
    f = STRENGTH * delta / np.maximum(dist, 1e-30)[:, None] * np.clip(1 - dist / RADIUS, 0, None)[:, None]
    return np.where(pull[:, None], f, 0.0), nearest, count


@pytest.mark.parametrize("target,populators", [("nearest", ("Rocks",)), ("centroid", ("Rocks",)),
                                               ("nearest", ("Rocks", "Pebbles"))])
def test_a_reader_is_pulled_by_the_populators_survivors_as_numpy_says(target, populators):
    sim = takifx.Simulation.from_dict(reader_graph(target, populators))
    names = [[sim.plan.emitters[e].name for e in g] for g in sim.plan.groups]
    assert names == [list(populators), ["Dust"]]  # the populators first, in lockstep
    died = 0
    for _ in range(6):
        sim.step(1)
        died += sum(sim.stats(n)["died"] for n in populators)
        others = np.concatenate([sim.particles(n)["Position"] for n in populators])
        d = sim.particles("Dust")
        f, nearest, count = reference(d["Position"], others, target)
        assert np.array_equal(d["Count"], count)
        np.testing.assert_allclose(d["Near"], nearest, rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(d["PhysicsForce"], f, rtol=1e-4, atol=1e-4)
        assert count.sum() > 100
    assert died > 100  # the cell lists were renumbered after removals, every frame


def test_on_its_own_grid_a_particle_is_not_its_own_neighbour():
    """Cohesion within one emitter (its own grid, populated in an earlier stage)."""
    g = reader_graph("centroid")
    em = g["emitters"][1]
    em["particle_spawn"][0]["lifetime"] = 100.0  # none die: the stage saw these survivors
    em["simulation_stages"].append({"name": "Cohesion", "modules": [
        {"module": "set_parameters", "values": {"Particles.PhysicsForce": [0, 0, 0]}},
        attraction("centroid")]})
    sim = takifx.Simulation.from_dict(g)
    for _ in range(2):
        sim.step(1)
        r = sim.particles("Rocks")
        f, nearest, count = reference(r["Position"], r["Position"], "centroid", skip_self=True)
        assert np.array_equal(r["Count"], count) and count.sum() > 50
        np.testing.assert_allclose(r["Near"], nearest, rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(r["PhysicsForce"], f, rtol=1e-4, atol=1e-4)


def test_explain_names_the_reader():
    text = describe(takifx.Simulation.from_dict(reader_graph()).plan)
    assert "system data interface 'Near' (neighbor_grid_3d), shared by Rocks; read by Dust" in text
    assert "Near (reads the particles of Rocks)" in text


def test_the_viewer_graph_draws_the_grid_to_its_reader():
    from takifx.runtime.recorder import graph_of

    ids, labels, edges, _ = graph_of(takifx.Simulation.from_dict(reader_graph()).plan)
    node = "data_interfaces/Near"
    assert labels[ids.index(node)] == "Near (neighbor_grid_3d)\nshared by Rocks; read by Dust"
    assert {e for e in edges if node in e} == {("Rocks/Populate/0", node),
                                               (node, "Dust/particle_update/1")}


@pytest.mark.parametrize("edit,path,message", [
    (lambda g: g["emitters"][0].update(simulation_stages=[{"name": "C", "modules": [
        {"module": "pbd_particle_collision", "grid": "Near"}]}]),
     "emitters[0].simulation_stages[0].modules[0].grid",
     "pbd_particle_collision works on this emitter's own particles in grid 'Near'"),
    (lambda g: g["emitters"][1].update(particle_update=[attraction()]),
     "emitters[1].particle_update[0].grid", "grid 'Near' is read before it is populated"),
    (lambda g: g["emitters"][0]["particle_update"][1].update(radius=250.0),
     "emitters[0].particle_update[1].grid", "spans 10 cells of the grid each way (at most 8)"),
    (lambda g: g["emitters"].pop(1),
     "emitters[0].particle_update[1].grid", "no emitter populates the shared grid 'Near'"),
    (lambda g: (g["emitters"][1].update(particle_update=[attraction(grid="Far")]),
                g["data_interfaces"].update(Far=GRID),
                g["emitters"][0].update(simulation_stages=[{"name": "Populate", "modules": [
                    {"module": "populate_neighbor_grid", "grid": "Far"}]}])),
     "emitters", "the event handlers and shared-grid reads form a cycle"),
    (lambda g: (g["emitters"].append(rocks("Pebbles", grid="Both")),
                g["emitters"][1]["simulation_stages"][0]["modules"].append(
                    {"module": "populate_neighbor_grid", "grid": "Both"}),
                g["data_interfaces"].update(Both=GRID),
                g["emitters"][2].update(particle_update=[attraction()])),
     "emitters[2].particle_update[0].grid", "reads grid 'Near' that Rocks populate, but runs "
     "in lockstep with them"),
])
def test_bad_grid_reads_are_one_problem_each_with_a_place(edit, path, message):
    got = problems_after(reader_graph(), edit)
    assert message in got.get(path, ""), got


def test_the_swarm_asset_gathers_on_the_rocks():
    """assets/swarm_on_rocks.json: gnats, spawned over the ground, swarm to the nearest
    fallen rock (which they find through the rocks' grid, which they do not populate)."""
    from conftest import ASSETS

    sim = takifx.Simulation.from_file(ASSETS / "swarm_on_rocks.json")
    sim.step(1)
    start = (sim.particles("Gnats")["RockDistance"] < 20).mean()
    sim.step(239)
    g, r = sim.particles("Gnats"), sim.particles("Rocks")
    d = np.linalg.norm(g["Position"][:, None] - r["Position"][None], axis=2).min(1)
    assert start < 0.05 and (d < 20).mean() > 0.4
    assert not sim.messages  # nothing lost: every gnat and rock inside the grid
