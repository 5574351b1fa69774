"""Simulation.reload: value edits in place (no recompile, particles kept), structural
edits rebind and restart the emitter."""

import copy

import numpy as np
from conftest import load_asset

import takifx
from takifx.graph import compile_data


def edited(g, fn):
    g = copy.deepcopy(g)
    fn(g)
    return compile_data(g)


def test_value_edits_apply_in_place_without_recompiling():
    g = load_asset("pbd_basic.json")
    g["emitters"][0]["particle_update"].insert(0, {"module": "set_parameters", "values": {
        "Particles.Color": [1.0, 0.0, 0.0, 1.0]}})
    # friction off side of zero: 0.1 -> 0.3 is a value (0 -> 0.3 recompiles, below)
    g["emitters"][0]["simulation_stages"][1]["modules"][0]["kinetic_friction"] = 0.1
    sim = takifx.Simulation.from_dict(g)
    sim.step(30)
    ids = sim.particles("Spheres")["UniqueID"]
    builds = sim.builds

    def edit(h):
        h["user"]["AttractionStrength"] = 1200.0
        h["emitters"][0]["particle_update"][0]["values"]["Particles.Color"] = [0.0, 1.0, 0.0, 1.0]
        h["emitters"][0]["simulation_stages"][1]["modules"][0]["kinetic_friction"] = 0.3

    r = sim.reload(edited(g, edit))
    assert r["kind"] == "values" and r["restarted"] == []
    sim.step(1)
    p = sim.particles("Spheres")
    assert sim.builds == builds
    assert np.array_equal(p["UniqueID"], ids)
    assert np.allclose(p["Color"], [0, 1, 0, 1])
    # the edit acts, and a reload is as deterministic as a run
    a = takifx.Simulation.from_dict(g)
    a.step(30)
    a.reload(edited(g, edit))
    a.step(5)
    b = takifx.Simulation.from_dict(g)
    b.step(30)
    b.reload(edited(g, edit))
    b.step(5)
    assert np.array_equal(a.particles("Spheres")["Position"], b.particles("Spheres")["Position"])
    c = takifx.Simulation.from_dict(g)
    c.step(35)
    assert not np.array_equal(a.particles("Spheres")["Position"], c.particles("Spheres")["Position"])


def test_structural_edits_rebind_and_restart():
    g = load_asset("fountain.json")
    sim = takifx.Simulation.from_dict(g)
    sim.step(20)
    builds = sim.builds

    def add_drag(h):
        h["emitters"][0]["particle_update"].insert(0, {"module": "drag", "drag": 2.0})

    r = sim.reload(edited(g, add_drag))
    assert r["kind"] == "structural" and r["restarted"] == ["Drops"]
    assert sim.builds == builds + 1
    assert sim.alive("Drops") == 0
    sim.step(10)
    assert sim.alive("Drops") > 0

    def new_expr(h):
        h["emitters"][0]["particle_spawn"][0]["mass"] = {"expr": "0.05 + 0.0 * Particles.UniqueID"}

    assert sim.reload(edited(g, new_expr))["kind"] == "structural"

    def capacity(h):
        h["emitters"][0]["capacity"] = 2000

    assert sim.reload(edited(g, capacity))["kind"] == "structural"


def test_curve_and_plane_values_are_live():
    g = load_asset("fountain.json")
    sim = takifx.Simulation.from_dict(g)
    sim.step(10)

    def edit(h):
        up = h["emitters"][0]["particle_update"]
        up[3]["planes"][0]["point"] = [0, 0, 5]
        up[4]["values"]["Particles.Color"]["curve"][0][1] = [1, 1, 1, 1]

    assert sim.reload(edited(g, edit))["kind"] == "values"


def friction(mu):
    def edit(h):
        pbd = h["emitters"][0]["simulation_stages"][1]["modules"][0]
        pbd["static_friction"], pbd["kinetic_friction"] = mu, 0.8 * mu
    return edit


def test_friction_from_zero_recompiles_its_stage_in_place_and_acts():
    """pbd_basic's literal zero friction compiles the friction code out: an edit to 0.5
    must recompile (as a value edit it was inert). Only the collision stage's kernel is
    compiled again, into the running program; the emitter restarts and then runs bitwise
    as the edited graph does from the start."""
    g = load_asset("pbd_basic.json")
    sim = takifx.Simulation.from_dict(g)
    sim.step(12)
    builds = sim.builds
    r = sim.reload(edited(g, friction(0.5)))
    assert r["kind"] == "structural" and r["restarted"] == ["Spheres"]
    assert r["recompiled"] == {"Spheres": ["Particle Collisions"]}
    assert sim.builds == builds + 1 and sim.alive("Spheres") == 0
    sim.step(40)
    fresh = takifx.Simulation(edited(g, friction(0.5)))
    fresh.step(40)
    frictionless = takifx.Simulation.from_dict(g)
    frictionless.step(40)
    p, q = sim.particles("Spheres"), fresh.particles("Spheres")
    for a in ("UniqueID", "Position", "Velocity"):
        assert np.array_equal(p[a], q[a]), a
    assert sim.stats("Spheres")["contacts"] == fresh.stats("Spheres")["contacts"]
    assert not np.array_equal(p["Position"], frictionless.particles("Spheres")["Position"])


def test_a_solver_edit_relays_the_grid_and_runs_as_a_fresh_build():
    """Gauss-Seidel stores its grid by columns (plan.column_grids), which the populating
    stage's kernel is compiled for: an edit of the solver rebinds the emitter, the grid
    laid out anew, and runs bitwise as the edited graph does from the start."""
    g = load_asset("pbd_basic.json")

    def seidel(h):
        h["emitters"][0]["simulation_stages"][1]["modules"][0]["solver"] = "gauss_seidel"
    sim = takifx.Simulation.from_dict(g)
    sim.step(5)
    r = sim.reload(edited(g, seidel))
    assert r["kind"] == "structural" and r["restarted"] == ["Spheres"]
    assert "Spheres" not in r.get("recompiled", {})  # bound anew, not a stage in place
    grid = next(iter(sim.emitters["Spheres"].interfaces.values()))
    assert grid.columns
    sim.step(30)
    fresh = takifx.Simulation(edited(g, seidel))
    fresh.step(30)
    p, q = sim.particles("Spheres"), fresh.particles("Spheres")
    for a in ("UniqueID", "Position", "Velocity"):
        assert np.array_equal(p[a], q[a]), a


def test_an_in_place_recompile_reverts_and_its_kernels_are_reused_and_bounded(monkeypatch):
    from takifx.runtime import simulation

    g = load_asset("pbd_basic.json")
    sim = takifx.Simulation.from_dict(g)
    sim.step(12)
    before = sim.particles("Spheres")
    sim.reload(edited(g, friction(0.5)))
    assert sim.revert() and sim.alive("Spheres") == len(before["UniqueID"])
    for a, v in sim.particles("Spheres").items():
        assert np.array_equal(v, before[a]), a
    sim.step(5)
    never = takifx.Simulation.from_dict(g)
    never.step(17)
    assert np.array_equal(sim.particles("Spheres")["Position"], never.particles("Spheres")["Position"])
    # an edit back and forth takes the kernels it compiled before: nothing new is compiled
    spheres = sim.emitters["Spheres"]
    for mu in (0.5, 0.0, 0.5, 0.0):
        assert sim.reload(edited(g, friction(mu)))["recompiled"] == {"Spheres": ["Particle Collisions"]}
        sim.step(1)
    assert spheres.recompiled == 1
    # an edit that would compile past RECOMPILE_LIMIT kernels into the program rebuilds
    # in a fresh one instead (which frees them); one to kernels made before does not
    monkeypatch.setattr(simulation, "RECOMPILE_LIMIT", 1)
    assert sim.reload(edited(g, friction(0.3)))["recompiled"]  # 0.3 > 0 compiles as 0.5

    def bouncy(h):
        h["emitters"][0]["simulation_stages"][1]["modules"][0]["restitution"] = 0.5

    assert sim.reload(edited(g, bouncy))["recompiled"] == {}
    sim.step(1)
    assert sim.reload(edited(g, friction(0.5)))["recompiled"] == {"Spheres": ["Particle Collisions"]}
    sim.step(1)
    assert spheres.recompiled == 1


def test_an_in_place_recompile_leaves_the_other_emitters_running():
    """Two emitters (each its own grid): B's collision stage recompiles in place and B
    restarts; A keeps its particles and its kernels and runs on bitwise as if nothing
    had been edited."""
    g = load_asset("pbd_basic.json")
    b = copy.deepcopy(g["emitters"][0])
    b["name"] = "B"
    g["emitters"].append(b)
    sim = takifx.Simulation.from_dict(g)
    sim.step(10)
    kernels = sim.emitters["Spheres"].kernels

    def b_friction(h):
        pbd = h["emitters"][1]["simulation_stages"][1]["modules"][0]
        pbd["static_friction"] = pbd["kinetic_friction"] = 0.4

    r = sim.reload(edited(g, b_friction))
    assert r["restarted"] == ["B"] and r["recompiled"] == {"B": ["Particle Collisions"]}
    assert sim.emitters["Spheres"].kernels == kernels and sim.alive("B") == 0
    sim.step(10)
    never = takifx.Simulation.from_dict(g)
    never.step(20)
    for a in ("UniqueID", "Position", "Velocity"):
        assert np.array_equal(sim.particles("Spheres")[a], never.particles("Spheres")[a]), a
    assert sim.alive("B") == 10


def test_a_module_adding_an_attribute_recompiles_in_place():
    """drag inserted into pbd_basic's update adds Particles.PhysicsDrag: its field is made
    in the running program (no new Taichi program) and only the kernels that may touch it
    compile (the update, and the spawn defaults and NaN guards, which see every
    attribute); the collision stage's kernel is kept. The emitter restarts and runs
    bitwise as the edited graph does from the start. Removing drag again takes the
    kernels made before; revert goes back to the drag graph with its particles."""
    from takifx.runtime import backend

    g = load_asset("pbd_basic.json")

    def drag(h):
        h["emitters"][0]["particle_update"].insert(2, {"module": "drag", "drag": 0.5})

    sim = takifx.Simulation.from_dict(g)
    sim.step(12)
    generation, spheres = backend.generation(), sim.emitters["Spheres"]
    collide = spheres.kernels[3].compiled
    r = sim.reload(edited(g, drag))
    assert r["kind"] == "structural" and r["restarted"] == ["Spheres"]
    assert r["recompiled"] == {"Spheres": ["particle_spawn", "particle_update", "end_of_frame"]}
    assert backend.generation() == generation  # in place: the collision kernel is kept
    assert spheres.kernels[3].compiled is collide and sim.alive("Spheres") == 0
    sim.step(30)
    fresh = takifx.Simulation(edited(g, drag))
    fresh.step(30)
    undragged = takifx.Simulation.from_dict(g)
    undragged.step(30)
    p, q = sim.particles("Spheres"), fresh.particles("Spheres")
    assert set(p) == set(q) and "PhysicsDrag" in p
    for a in q:
        assert np.array_equal(p[a], q[a]), a
    assert sim.stats("Spheres")["contacts"] == fresh.stats("Spheres")["contacts"]
    assert not np.array_equal(p["Velocity"], undragged.particles("Spheres")["Velocity"])
    dragged = p
    # back to the asset: the kernels made for it before, nothing compiled
    made = spheres.recompiled
    r = sim.reload(compile_data(g))
    assert r["recompiled"] == {"Spheres": ["particle_spawn", "particle_update", "end_of_frame"]}
    assert spheres.recompiled == made and "PhysicsDrag" not in sim.particles("Spheres")
    assert sim.revert() and sim.alive("Spheres") == len(dragged["UniqueID"])
    for a, v in sim.particles("Spheres").items():  # the drag graph's particles, again
        assert np.array_equal(v, dragged[a]), a
    sim.step(5)
    fresh.step(5)
    for a, v in fresh.particles("Spheres").items():
        assert np.array_equal(sim.particles("Spheres")[a], v), a
    # drag off and on again, and again: the fields and kernels made for each set, kept
    made = spheres.recompiled
    for _ in range(3):
        assert sim.reload(compile_data(g))["recompiled"]
        sim.step(1)
        assert sim.reload(edited(g, drag))["recompiled"]
        sim.step(1)
    assert spheres.recompiled == made and backend.generation() == generation


def test_an_attribute_edit_of_an_emitter_another_reads_rebuilds():
    """R reads Spheres.Particles.Velocity: R's kernels hold Spheres' fields, so an edit
    that changes Spheres' attribute set rebuilds the system in a fresh program (and
    one that does not recompiles in place)."""
    from takifx.runtime import backend

    g = load_asset("pbd_basic.json")
    g["emitters"].append({"name": "R", "capacity": 8, "particle_update": [
        {"module": "set_parameters", "values": {"Particles.Velocity": {
            "attribute": "Spheres.Particles.Velocity"}}}]})
    sim = takifx.Simulation.from_dict(g)
    sim.step(3)

    def drag(h):
        h["emitters"][0]["particle_update"].insert(2, {"module": "drag", "drag": 0.5})

    generation = backend.generation()
    r = sim.reload(edited(g, drag))
    assert r["kind"] == "structural" and r["recompiled"] == {}
    assert backend.generation() == generation + 1
    sim.step(2)

    def drag_and_friction(h):
        drag(h)
        friction(0.5)(h)

    assert sim.reload(edited(g, drag_and_friction))["recompiled"] == {
        "Spheres": ["Particle Collisions"]}


def test_capacity_edits_within_the_headroom_keep_every_field_and_kernel():
    """With headroom (as preview builds it) an emitter stores places to the end of its
    serial class (bind.headroom_capacity; pbd_basic's 64: SERIAL_BODY): an edit of the
    capacity within that, up or down, keeps every field and kernel (nothing compiles,
    the Taichi program stays) and restarts the emitter, which then spawns up to the new
    capacity (the rest dropped and counted) and runs bitwise as a fresh build of the
    edited graph without headroom; revert brings the particles back. Past the headroom
    the emitter is rebuilt. Without headroom a capacity edit down is in place."""
    from takifx.runtime import backend
    from takifx.runtime.bind import (HEADROOM_MOST, SERIAL_BODY, SERIAL_PARTICLES,
                                     headroom_capacity, serial_class)

    assert [headroom_capacity(n) for n in (1, 64, SERIAL_BODY, SERIAL_BODY + 1, 10_000,
                                           SERIAL_PARTICLES, 1 << 20)] == \
        [SERIAL_BODY, SERIAL_BODY, 2 * SERIAL_BODY, SERIAL_PARTICLES, 20_000,
         2 * SERIAL_PARTICLES, (1 << 20) + HEADROOM_MOST]

    g = load_asset("pbd_basic.json")
    cap = g["emitters"][0]["capacity"]
    burst = g["emitters"][0]["emitter_update"][0]["count"]

    def capacity(n):
        return edited(g, lambda h: h["emitters"][0].__setitem__("capacity", n))

    def same_as_fresh(sim, n, frames):
        fresh = takifx.Simulation(capacity(n))
        fresh.step(frames)
        p, q = sim.particles("Spheres"), fresh.particles("Spheres")
        assert len(q["UniqueID"]) == min(n, burst)
        for a in q:
            assert np.array_equal(p[a], q[a]), (n, a)

    sim = takifx.Simulation(compile_data(g), headroom=True)
    sim.step(12)
    generation, spheres = backend.generation(), sim.emitters["Spheres"]
    kernels, made = spheres.kernels, spheres.recompiled
    assert spheres.stored == headroom_capacity(cap) == SERIAL_BODY
    small, end = burst - 3, SERIAL_BODY
    for n in (small, end):  # down past the burst, then up to the headroom's end
        r = sim.reload(capacity(n))
        assert r["kind"] == "structural" and r["restarted"] == ["Spheres"]
        assert r["recompiled"] == {"Spheres": []}
        assert backend.generation() == generation and spheres.stored == SERIAL_BODY
        assert spheres.kernels == kernels and spheres.recompiled == made and sim.alive("Spheres") == 0
        sim.step(1)
        assert sim.stats("Spheres")["spawn_dropped"] == max(burst - n, 0)
        sim.step(19)
        same_as_fresh(sim, n, 20)
    last = sim.particles("Spheres")
    assert sim.reload(capacity(small))["recompiled"] == {"Spheres": []}
    assert sim.revert() and spheres.capacity == end  # the particles before the edit
    for a, v in sim.particles("Spheres").items():
        assert np.array_equal(v, last[a]), a
    sim.step(3)
    same_as_fresh(sim, end, 23)
    r = sim.reload(capacity(end + 1))  # past the headroom (and the serial class): bound anew
    assert r["recompiled"] == {} and backend.generation() > generation
    assert sim.emitters["Spheres"].stored == headroom_capacity(end + 1) == SERIAL_PARTICLES
    sim.step(10)
    same_as_fresh(sim, end + 1, 10)
    # without headroom the store is the capacity: down is in place, up rebuilds
    plain = takifx.Simulation(compile_data(g))
    assert plain.emitters["Spheres"].stored == cap
    assert plain.reload(capacity(small))["recompiled"] == {"Spheres": []}
    assert plain.reload(capacity(cap + 1))["recompiled"] == {}
    # nor where the capacity decides how the kernels compile (bind.serial_class: as a
    # fresh build of the new capacity would)
    big = SERIAL_BODY + 1
    plain.reload(capacity(big))
    assert serial_class(big) != serial_class(big - 1)
    assert plain.reload(capacity(big - 1))["recompiled"] == {}
    plain.step(5)
    same_as_fresh(plain, big - 1, 5)


def test_a_previews_headroom_compiles_the_pbd_scan_its_run_does(monkeypatch):
    """A preview stores an emitter of 600 in 16,384 places (headroom): its PBD scan is
    still the run-time loop a run of 600 compiles, not the unrolled one of 8,192 and more
    (1.5 s more to compile; the same bits: test_pbd)."""
    from takifx.modules.pbd import neighbours as pbd
    from takifx.runtime.bind import SERIAL_PARTICLES

    seen = []
    real = pbd.unrolled_scan
    monkeypatch.setattr(pbd, "unrolled_scan", lambda g, ctx: seen.append(real(g, ctx)) or seen[-1])
    g = load_asset("pbd_basic.json")
    for n, headroom in ((600, True), (600, False), (pbd.UNROLL_MIN_PARTICLES, False)):
        g["emitters"][0]["capacity"] = n
        sim = takifx.Simulation(compile_data(g), headroom=headroom)
        stored = sim.emitters["Spheres"].stored
        assert stored == (SERIAL_PARTICLES if headroom else n)
        del sim
    assert seen == [False, False, True]

