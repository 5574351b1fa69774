"""Events between emitters: generate_event in a source, event_handlers in a receiver, the
payload read in particle_spawn; exact counts, payloads, capacity losses, frame order,
validation."""

import numpy as np
import pytest
from conftest import ASSETS, problems_after

import takifx
from takifx.graph.plan import describe

DT = 1.0 / 60.0


def events_graph(capacity=64, per=3, sparks_capacity=400) -> dict:
    """Rocks drift; each above z = 20 sends Hit (carrying its Color) every frame; Sparks,
    listed first, spawn `per` particles per Hit at the rock, with its velocity."""
    return {"name": "ev", "seed": 3, "fixed_dt": DT, "emitters": [
        {"name": "Sparks", "capacity": sparks_capacity,
         "event_handlers": [{"source": "Rocks", "event": "Hit", "spawn": per}],
         "particle_spawn": [{"module": "set_parameters", "values": {
             "Particles.Position": {"event": "Position"},
             "Particles.Velocity": {"event": "Velocity"},
             "Particles.SourceID": {"event": "UniqueID"},
             "Particles.Color": {"event": "Color"}}}]},
        {"name": "Rocks", "capacity": 50,
         "emitter_update": [{"module": "spawn_burst_instantaneous", "count": 30}],
         "particle_spawn": [
             {"module": "initialize_particle",
              "color": {"random_range": [[0, 0, 0, 1], [1, 1, 1, 1]]}},
             {"module": "box_location", "size": [100, 100, 100]},
             {"module": "add_velocity", "velocity": {"random_range": [[-60] * 3, [60] * 3]}}],
         "particle_update": [
             {"module": "solve_forces_and_velocity"},
             {"module": "generate_event", "event": "Hit", "capacity": capacity,
              "condition": {"expr": "Particles.Position.z > 20"},
              "payload": ["Particles.Color"]}]}]}


def test_events_spawn_per_event_with_their_sources_payload_in_the_same_frame():
    sim = takifx.Simulation.from_dict(events_graph())
    assert [[sim.plan.emitters[e].name for e in g] for g in sim.plan.groups] == \
        [["Rocks"], ["Sparks"]]  # the source runs first, whatever the graph's order
    before = 0
    for _ in range(4):
        sim.step(1)
        rocks, sparks = sim.particles("Rocks"), sim.particles("Sparks")
        hit = rocks["Position"][:, 2] > 20  # this frame's positions, in particle order
        assert sim.stats("Rocks")["events"] == hit.sum() > 0
        new = {k: v[before:] for k, v in sparks.items()}
        assert len(new["Position"]) == 3 * hit.sum()
        for k in ("Position", "Velocity", "Color"):
            assert np.array_equal(new[k], np.repeat(rocks[k][hit], 3, axis=0)), k
        assert np.array_equal(new["SourceID"], np.repeat(rocks["UniqueID"][hit], 3))
        before = len(sparks["Position"])
    assert sim.stats("Sparks")["spawn_dropped"] == 0


def test_a_random_range_spawns_a_count_drawn_per_event_from_the_seed():
    """K in lo..hi per event: the numpy twin of the draw (seed, handler, event place,
    frame) gives each event's count; the newborns are in event order with its payload."""
    from takifx.modules._rng import fnv1a32, np_uniform

    g = events_graph()
    g["emitters"][0]["event_handlers"][0]["spawn"] = {"random_range": [0, 3]}
    sim = takifx.Simulation.from_dict(g)
    before, seen = 0, set()
    for frame in range(4):
        sim.step(1)
        rocks, sparks = sim.particles("Rocks"), sim.particles("Sparks")
        hit = rocks["Position"][:, 2] > 20
        u = np_uniform(3, np.arange(hit.sum()), fnv1a32("Sparks.event_handlers[0]"), 0, frame)
        per = np.minimum((u * 4).astype(int), 3)
        seen |= set(per.tolist())
        new = {k: v[before:] for k, v in sparks.items()}
        assert len(new["Position"]) == per.sum()
        assert np.array_equal(new["SourceID"], np.repeat(rocks["UniqueID"][hit], per))
        assert np.array_equal(new["Velocity"], np.repeat(rocks["Velocity"][hit], per, axis=0))
        before = len(sparks["Position"])
    assert seen == {0, 1, 2, 3}  # every count of the range occurs
    assert "Rocks.Hit ×0..3" in describe(sim.plan)


def test_events_beyond_the_buffer_and_spawns_beyond_capacity_are_counted():
    sim = takifx.Simulation.from_dict(events_graph(capacity=4, per=2, sparks_capacity=20))
    sim.step(1)
    hits = int((sim.particles("Rocks")["Position"][:, 2] > 20).sum())
    assert hits > 4
    s = sim.stats("Rocks")
    assert s["events"] == 4 and s["event_overflow"] == hits - 4
    assert sim.alive("Sparks") == 8
    sim.step(2)  # 4 events a frame, 2 each: the third frame fills 20 and drops 4
    assert sim.alive("Sparks") == 20 and sim.stats("Sparks")["spawn_dropped"] == 4
    assert any("event_overflow" in m for m in sim.messages)
    assert any("spawn_dropped" in m for m in sim.messages)


def test_events_are_bitwise_across_runs():
    out = []
    for _ in range(2):
        sim = takifx.Simulation.from_dict(events_graph(capacity=8))
        sim.step(5)
        out.append(sim.particles("Sparks"))
    for k in out[0]:
        assert np.array_equal(out[0][k], out[1][k]), k


@pytest.mark.parametrize("edit,path,message", [
    (lambda g: g["emitters"][0]["event_handlers"][0].update(source="Rock"),
     "emitters[0].event_handlers[0].source", "no emitter 'Rock'; did you mean 'Rocks'?"),
    (lambda g: g["emitters"][0]["event_handlers"][0].update(event="Hits"),
     "emitters[0].event_handlers[0].event", "Rocks sends no event 'Hits'; did you mean 'Hit'?"),
    (lambda g: g["emitters"][0]["event_handlers"][0].update(source="Sparks"),
     "emitters[0].event_handlers[0].source", "an emitter handles another emitter's events"),
    (lambda g: g["emitters"][0]["particle_spawn"][0]["values"].update(
        {"Particles.Mass": {"event": "Mass"}}),
     "emitters[0].particle_spawn[0].values.Particles.Mass",
     "the event Rocks.Hit does not carry Particles.Mass (add it to its generate_event's payload)"),
    (lambda g: g["emitters"][0].update(particle_update=[{"module": "set_parameters", "values": {
        "Particles.Mass": {"event": "Position.x"}}}]),
     "emitters[0].particle_update[0].values.Particles.Mass", "is read in particle_spawn"),
    (lambda g: g["emitters"][1]["particle_update"].append(
        {"module": "generate_event", "event": "Hit"}),
     "emitters[1].particle_update[2].event", "event 'Hit' is already sent by "
     "emitters[1].particle_update[1]"),
    (lambda g: g["emitters"][1]["particle_update"][1].update(payload=["Particles.Heat"]),
     "emitters[1].particle_update[1].payload[0]", "no attribute Particles.Heat before this call"),
    (lambda g: g["emitters"][0]["event_handlers"][0].update(spawn={"random_range": [3, 1]}),
     "emitters[0].event_handlers[0].spawn", "0 <= lo <= hi"),
    (lambda g: (g["emitters"][0].update(particle_update=[{"module": "generate_event",
                                                          "event": "Back"}]),
                g["emitters"][1].update(event_handlers=[{"source": "Sparks", "event": "Back"}])),
     "emitters", "the event handlers form a cycle"),
])
def test_bad_events_are_one_problem_each_with_a_place(edit, path, message):
    got = problems_after(events_graph(), edit)
    assert message in got.get(path, ""), got


def test_explain_and_the_viewer_show_the_event_edge():
    from takifx.graph import compile_data
    from takifx.graph.plan import describe
    from takifx.runtime.recorder import graph_of

    p = compile_data(events_graph())
    text = describe(p)
    assert "event_handlers: Rocks.Hit ×3" in text
    assert "sends  event Hit (capacity 64; Position, Velocity, UniqueID, Color)" in text
    _, _, edges, _ = graph_of(p)
    assert ("Rocks/particle_update/2", "Sparks/particle_spawn/0") in edges  # after particle_state


@pytest.mark.parametrize("asset,source,receiver", [("sparks_on_impact.json", "Rocks", "Sparks"),
                                                   ("fountain_splash.json", "Drops", "Splash")])
def test_the_event_assets_spawn_from_their_sources(asset, source, receiver):
    sim = takifx.Simulation.from_file(ASSETS / asset)
    sent = spawned = dropped = 0
    for _ in range(150):
        sim.step(1)
        sent += sim.stats(source)["events"]
        spawned += sim.stats(receiver)["spawned"]
        dropped += sim.stats(receiver)["spawn_dropped"]
        assert sim.stats(source)["event_overflow"] == 0
    assert sent > 5
    handler = sim.plan.emitters[[e.name for e in sim.plan.emitters].index(receiver)] \
        .spec.event_handlers[0]
    fewest, most = handler.counts()
    assert fewest * sent <= spawned <= most * sent and dropped == 0
    if fewest < most:  # a count drawn per event: neither every fewest nor every most
        assert fewest * sent < spawned < most * sent
