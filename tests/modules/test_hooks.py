"""docs/modules.md's "Every hook" against Module (modules/_base.py), and its three
examples as printed (a host-side spawn script, a grid-populating module, an event
module), each registered from a file of its own and stepped in a graph."""

import copy
import importlib.util
import math
import re
import sys
from fractions import Fraction

import numpy as np
import pytest
from conftest import ROOT, load_asset, system

import takifx
from takifx.modules.api import REGISTRY, Module

DOC = ROOT / "docs" / "modules.md"


def section(heading: str) -> str:
    """docs/modules.md from `heading` to the next heading of its level."""
    text = DOC.read_text()
    start = text.index(f"\n{heading}\n") + 1
    end = text.find("\n## ", start + len(heading))
    return text[start:] if end < 0 else text[start:end]


def public_hooks() -> set[str]:
    """What a module may declare or override: Module's public attributes and methods,
    the annotated ones without a default (name, stages, Inputs) included."""
    return {n for n in [*vars(Module), *Module.__annotations__] if not n.startswith("_")}


def test_every_hook_of_module_is_documented_once():
    rows = re.findall(r"^\| `(\w+)` \|", section("## Every hook"), re.M)
    assert len(rows) == len(set(rows)), sorted(n for n in rows if rows.count(n) > 1)
    assert set(rows) == public_hooks()
    assert {"populates", "events", "gates_spawning", "spawn_windows", "moves_emitter",
            "needs_emitter_motion", "system_interface_problem", "infer_writes",
            "writes_of_raw"} <= set(rows)


@pytest.fixture
def docs_module(tmp_path):
    """load(heading): the module class of the first python block under `heading`,
    registered from a file of its own; unregistered after the test."""
    made = []

    def load(heading: str) -> type[Module]:
        code = re.search(r"```python\n(.*?)```", section(heading), re.S).group(1)
        name = f"takifx_docs_{len(made)}"
        path = tmp_path / f"{name}.py"
        path.write_text(code)
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        before = set(REGISTRY)
        spec.loader.exec_module(module)
        (new,) = set(REGISTRY) - before
        made.append((name, new))
        return REGISTRY[new]

    yield load
    for name, tag in made:
        REGISTRY.pop(tag, None)
        sys.modules.pop(name, None)


def test_the_docs_host_script_spawns_the_integral_of_its_rate(docs_module):
    """spawn_ramp: after each frame the particles spawned in all are the rate's integral
    start_rate T + ramp T^2 / 2 rounded down (the fractions carry); a negative ramp is a
    load problem at its place."""
    ramp = docs_module("## Emitter-update modules")
    assert ramp.name == "spawn_ramp"
    g = system({"capacity": 4096,
                "emitter_update": [{"module": "spawn_ramp", "start_rate": 10, "ramp": 600}],
                "particle_spawn": [{"module": "initialize_particle", "lifetime": 100}]})
    sim = takifx.Simulation.from_dict(g)
    dt = Fraction(sim.dt)
    total = 0
    for frame in range(1, 41):
        sim.step(1)
        total += sim.stats("E")["spawned"]
        t = frame * dt
        assert total == math.floor(10 * t + 300 * t * t + Fraction(1, 10**6)), frame
    assert total == sim.alive("E") > 100
    g["emitters"][0]["emitter_update"][0]["ramp"] = -1
    with pytest.raises(takifx.GraphError) as e:
        takifx.Simulation.from_dict(g)
    assert [p.path for p in e.value.problems] == ["emitters[0].emitter_update[0].ramp"]


def pbd_grid(populate: str) -> dict:
    """pbd_basic with 60 spheres, its grid filled by `populate`."""
    g = load_asset("pbd_basic.json")
    em = g["emitters"][0]
    em["emitter_update"][0]["count"] = 60
    em["simulation_stages"][0]["modules"][0]["module"] = populate
    return g


def test_the_docs_grid_populator_fills_the_grid_as_populate_neighbor_grid(docs_module):
    """populate_grid_serially in populate_neighbor_grid's place: the same cell lists and
    the PBD collision that reads them bitwise the same; a capped or a shared grid, and
    a reader before it, are load problems at their places."""
    docs_module("## A grid-populating module")
    runs = []
    for populate in ("populate_neighbor_grid", "populate_grid_serially"):
        sim = takifx.Simulation.from_dict(pbd_grid(populate))
        counts = []
        for _ in range(12):  # a packed ball flying apart: contacts in the first frames
            sim.step(1)
            counts.append((sim.stats("Spheres")["contacts"], sim.stats("Spheres")["grid_out_of_grid"]))
        runs.append((sim.particles("Spheres"), sim.grid_cells("Spheres", "Grid"), counts))
    (p, cells, counts), (q, cells2, counts2) = runs
    assert len(p["UniqueID"]) == 60 and counts[0][0] > 100 and counts == counts2
    for a in p:
        assert np.array_equal(p[a], q[a]), a
    for k in cells:
        assert np.array_equal(cells[k], cells2[k]), k

    where = "emitters[0].simulation_stages[0].modules[0].grid"
    capped = pbd_grid("populate_grid_serially")
    capped["emitters"][0]["data_interfaces"]["Grid"]["max_neighbors_per_cell"] = 4
    shared = pbd_grid("populate_grid_serially")
    shared["data_interfaces"] = shared["emitters"][0].pop("data_interfaces")
    late = pbd_grid("populate_grid_serially")
    stages = late["emitters"][0]["simulation_stages"]
    stages[0]["modules"].insert(0, copy.deepcopy(stages[1]["modules"][0]))
    for graph, path, says in (
            (capped, where, "no max_neighbors_per_cell"), (shared, where, "not a shared one"),
            (late, "emitters[0].simulation_stages[0].modules[0].grid", "read before it is populated")):
        with pytest.raises(takifx.GraphError) as e:
            takifx.Simulation.from_dict(graph)
        assert any(p.path == path and says in p.message for p in e.value.problems), e.value.problems


def events_graph(capacity: int = 256) -> dict:
    """Rocks fall from a box around z = 0; each below z = 0 sends Below every frame;
    Sparks spawn 2 per Below where the rock is, with its velocity."""
    return {"name": "ev", "seed": 3, "fixed_dt": 1.0 / 60.0, "emitters": [
        {"name": "Sparks", "capacity": 2000,
         "event_handlers": [{"source": "Rocks", "event": "Below", "spawn": 2}],
         "particle_spawn": [{"module": "set_parameters", "values": {
             "Particles.Position": {"event": "Position"},
             "Particles.Velocity": {"event": "Velocity"}}}]},
        {"name": "Rocks", "capacity": 50,
         "emitter_update": [{"module": "spawn_burst_instantaneous", "count": 40}],
         "particle_spawn": [
             {"module": "initialize_particle", "lifetime": 100},
             {"module": "box_location", "size": [100, 100, 40]},
             {"module": "add_velocity", "velocity": {"random_range": [[-60] * 3, [60] * 3]}}],
         "particle_update": [
             {"module": "gravity_force"},
             {"module": "solve_forces_and_velocity"},
             {"module": "generate_below_event", "capacity": capacity}]}]}


def test_the_docs_event_module_sends_an_event_per_particle_below(docs_module):
    """generate_below_event: each frame the Sparks born are two per rock below z = 0,
    in UniqueID order, at its position with its velocity; past the buffer's capacity
    only the first rocks send."""
    docs_module("## An event module")
    for capacity in (256, 5):
        sim = takifx.Simulation.from_dict(events_graph(capacity))
        before = 0
        for _ in range(4):
            sim.step(1)
            rocks, sparks = sim.particles("Rocks"), sim.particles("Sparks")
            below = np.flatnonzero(rocks["Position"][:, 2] < 0)[:capacity]
            assert len(below) > 0
            new = {k: v[before:] for k, v in sparks.items()}
            for k in ("Position", "Velocity"):
                assert np.array_equal(new[k], np.repeat(rocks[k][below], 2, axis=0)), k
            before = len(sparks["Position"])
