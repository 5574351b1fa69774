"""The extension points' contract: stable random streams, stats per call, expressions,
custom attributes of any input form, ranges, a light authoring import, the README table."""

import copy
import json
import re
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, system

import takifx
from takifx.graph import GraphError, compile_data


def two_emitters():
    def em(name, color):
        return {"name": name, "capacity": 32,
                "emitter_update": [{"module": "spawn_burst_instantaneous", "count": 20}],
                "particle_spawn": [{"module": "initialize_particle",
                                    "mass": {"random_range": [1.0, 3.0]}, "color": color}]}
    return {"name": "t", "seed": 5, "emitters": [em("A", [1, 0, 0, 1]), em("B", [0, 0, 1, 1])]}


def masses(sim):
    return {n: sim.particles(n)["Mass"].copy() for n in ("A", "B")}


def test_random_streams_survive_inserts_and_reloads():
    g = two_emitters()
    sim = takifx.Simulation.from_dict(g)
    sim.step(1)
    before = masses(sim)
    assert not np.array_equal(before["A"], before["B"])  # two emitters never share a stream
    # Insert a module (with random draws of its own) before A's initialize_particle.
    edited = copy.deepcopy(g)
    edited["emitters"][0]["particle_spawn"].insert(0, {"module": "box_location"})
    fresh = takifx.Simulation.from_dict(edited)
    fresh.step(1)
    assert all(np.array_equal(masses(fresh)[n], before[n]) for n in "AB")
    # The same edit as a live structural reload: A restarts with the same draws, B is untouched.
    assert sim.reload(compile_data(edited))["restarted"] == ["A"]
    sim.step(1)
    after = masses(sim)
    assert np.array_equal(after["A"], before["A"]) and np.array_equal(after["B"], before["B"])
    # Adding another input to the same call leaves the mass draws alone too.
    edited["emitters"][0]["particle_spawn"][1]["lifetime"] = {"random_range": [1.0, 9.0]}
    again = takifx.Simulation.from_dict(edited)
    again.step(1)
    assert np.array_equal(masses(again)["A"], before["A"])


def pbd_emitter(stages):
    return system({
        "capacity": 64,
        "emitter_update": [{"module": "spawn_burst_instantaneous", "count": 40}],
        "particle_spawn": [{"module": "box_location", "size": [30, 30, 30]},
                           {"module": "set_parameters", "values": {
                               "Particles.CollisionRadius": 4.0}}],
        "particle_update": [{"module": "solve_forces_and_velocity"}],
        "simulation_stages": [{"name": "Grid", "modules": [
            {"module": "populate_neighbor_grid", "grid": "G"}]}] + stages,
        "data_interfaces": {"G": {"type": "neighbor_grid_3d", "num_cells": [8, 8, 8],
                                  "world_bbox_size": [80, 80, 80]}}})


def test_two_pbd_stages_report_their_own_stats():
    pbd = {"module": "pbd_particle_collision", "grid": "G"}
    one = takifx.Simulation.from_dict(pbd_emitter([{"name": "P", "modules": [pbd]}]))
    one.step(1)
    first = one.stats("E")
    two = takifx.Simulation.from_dict(pbd_emitter([
        {"name": "P", "modules": [pbd]}, {"name": "Q", "modules": [dict(pbd, simulate=False)]}]))
    two.step(1)
    s = two.stats("E")
    assert s["P/pbd_particle_collision/contacts"] == first["contacts"] > 0
    q = s["Q/pbd_particle_collision/contacts"]
    assert q > 0  # the second stage counted the contacts the first left
    assert s["contacts"] == first["contacts"] + q  # "sum" across calls
    assert s["max_overlap"] == max(s["P/pbd_particle_collision/max_overlap"],
                                   s["Q/pbd_particle_collision/max_overlap"])


def expr_graph(expr, kind_attr="Particles.Out"):
    return system({
        "emitter_update": [{"module": "spawn_burst_instantaneous", "count": 4}],
        "particle_spawn": [{"module": "set_parameters", "values": {
            "Particles.Velocity": {"expr": "vec3(1.0, 2.0, 3.0) * Particles.UniqueID"},
            "Particles.Position": [1.0, -2.0, 0.5]}},
            {"module": "set_parameters", "values": {kind_attr: {"expr": expr}}}]})


# Every function and operator of the expression language against numpy, on the
# particles' UniqueID (0..3), Velocity (1, 2, 3) * id and Position (1, -2, 0.5).
ID = np.arange(4.0)
VEL = np.outer(ID, [1.0, 2.0, 3.0])
POS = np.array([1.0, -2.0, 0.5])
CASES = [
    ("Particles.UniqueID + 1.5", ID + 1.5), ("Particles.UniqueID - 1.5", ID - 1.5),
    ("Particles.UniqueID * 2.5", ID * 2.5), ("Particles.UniqueID / 4.0", ID / 4),
    ("-Particles.UniqueID", -ID), ("2.0 * 3.0 + 1.0 / 4.0", np.full(4, 6.25)),
    ("sin(Particles.UniqueID)", np.sin(ID)), ("cos(Particles.UniqueID)", np.cos(ID)),
    ("tan(Particles.UniqueID * 0.3)", np.tan(ID * 0.3)), ("sqrt(Particles.UniqueID)", np.sqrt(ID)),
    ("abs(Particles.UniqueID - 2)", np.abs(ID - 2)), ("exp(Particles.UniqueID)", np.exp(ID)),
    ("log(Particles.UniqueID + 1)", np.log(ID + 1)), ("floor(Particles.UniqueID / 3)", np.floor(ID / 3)),
    ("min(Particles.UniqueID, 1.5)", np.minimum(ID, 1.5)),
    ("max(Particles.UniqueID, 1.5)", np.maximum(ID, 1.5)),
    ("clamp(Particles.UniqueID, 1, 2)", np.clip(ID, 1, 2)),
    ("lerp(10, 20, Particles.UniqueID / 4)", 10 + 10 * ID / 4),
    ("length(Particles.Velocity)", np.linalg.norm(VEL, axis=1)),
    ("normalize(Particles.Velocity + vec3(1, 0, 0)).x",
     (VEL + [1, 0, 0])[:, 0] / np.linalg.norm(VEL + [1, 0, 0], axis=1)),
    ("dot(Particles.Velocity, Particles.Position)", VEL @ POS),
    ("cross(Particles.Velocity, Particles.Position).y", np.cross(VEL, POS)[:, 1]),
    ("Particles.Velocity.z + 1.0", VEL[:, 2] + 1), ("vec3(1, 2, 3).y", np.full(4, 2.0)),
    ("(Particles.Velocity - Particles.Position).x", VEL[:, 0] - 1),
    ("vec4(1, 2, 3, 4).w * pi", np.full(4, 4 * np.pi)),
    ("(Particles.Velocity * 2.0).z", VEL[:, 2] * 2),
    ("select(Particles.UniqueID > 1, 5.0, 7.0)", np.where(ID > 1, 5.0, 7.0)),
    ("1.0 if Particles.UniqueID >= 2 else 0.0", (ID >= 2) * 1.0),
    ("1.0 if Particles.UniqueID <= 2 else 0.0", (ID <= 2) * 1.0),
    ("1.0 if Particles.UniqueID < 2 else 0.0", (ID < 2) * 1.0),
    ("1.0 if Particles.UniqueID == 2 else 0.0", (ID == 2) * 1.0),
    ("1.0 if Particles.UniqueID != 2 else 0.0", (ID != 2) * 1.0),
    ("1.0 if Particles.UniqueID > 0 and Particles.UniqueID < 3 else 0.0", ((ID > 0) & (ID < 3)) * 1.0),
    ("1.0 if Particles.UniqueID < 1 or Particles.UniqueID > 2 else 0.0", ((ID < 1) | (ID > 2)) * 1.0),
    ("1.0 if not (Particles.UniqueID > 1) else 0.0", (ID <= 1) * 1.0),
    ("1.0 if true == (Particles.UniqueID > 1) else 0.0", (ID > 1) * 1.0),
    ("Engine.DeltaTime * 60", np.ones(4)),
]


@pytest.mark.parametrize("expr,want", CASES, ids=[c[0] for c in CASES])
def test_expression_table_against_numpy(expr, want):
    sim = takifx.Simulation.from_dict(expr_graph(expr))
    sim.step(1)
    assert np.allclose(sim.particles("E")["Out"], want, rtol=1e-5, atol=1e-5)


def test_long_and_deep_expressions_compile_against_numpy():
    """Expressions compile to a straight-line program: no nesting limit from Python's
    recursion (nested ti.funcs failed at ~50 terms)."""
    terms = [f"{k}.0 * Particles.UniqueID" for k in range(200)]
    nested = "sin(" * 100 + "Particles.UniqueID" + ")" * 100
    chain = "-" * 300 + "Particles.UniqueID"  # 300 negations: the identity
    got = {}
    for attr, expr in (("Particles.Sum", " + ".join(terms)), ("Particles.Deep", nested),
                       ("Particles.Neg", chain)):
        sim = takifx.Simulation.from_dict(expr_graph(expr, attr))
        sim.step(1)
        got[attr] = sim.particles("E")[attr.removeprefix("Particles.")]
    assert np.allclose(got["Particles.Sum"], ID * sum(range(200)), rtol=1e-5)
    want = ID.copy()
    for _ in range(100):
        want = np.sin(want)
    assert np.allclose(got["Particles.Deep"], want, rtol=1e-4, atol=1e-6)
    assert np.array_equal(got["Particles.Neg"], ID)


@pytest.mark.parametrize("expr,message", [
    ("1.0" + " + 1.0" * 600, "expr: expression of more than 1,024 operations"),
    ("1" * 20_001, "expr: expression of 20,001 characters; the limit is 20,000"),
])
def test_expression_limits_are_problems_with_places(expr, message):
    with pytest.raises(GraphError) as e:
        compile_data(expr_graph(expr))
    assert f"particle_spawn[1].values.Particles.Out: {message}" in str(e.value)


def test_expression_component_errors_have_places():
    with pytest.raises(GraphError) as e:
        compile_data(expr_graph("Particles.UniqueID.x + vec3(1, 2, 3).w"))
    assert "particle_spawn[1].values.Particles.Out: expr: Particles.UniqueID is an int: it has " \
           "no .x" in str(e.value)


def test_custom_attributes_from_any_input_form():
    g = system({
        "emitter_update": [{"module": "spawn_burst_instantaneous", "count": 50}],
        "particle_spawn": [{"module": "set_parameters", "values": {
            "Particles.Heat": {"random_range": [10.0, 20.0]},
            "Particles.Wobble": {"random_range": [[0, 0, 0], [1, 2, 3]]},
            "Particles.Hit": {"random_chance": 0.5}}},
            {"module": "initialize_particle", "lifetime": 2.0}],
        "particle_update": [{"module": "set_parameters", "values": {
            "Particles.Twice": {"expr": "Particles.Heat * 2.0"},
            "Particles.Copy": {"attribute": "Particles.Wobble"},
            "Particles.Flag": {"expr": "Particles.Hit and Particles.Heat > 15"},
            "Particles.Boost": {"user": "Boost"},
            "Particles.Glow": {"curve": [[0, [1, 0, 0, 1]], [1, [0, 1, 0, 1]]],
                               "of": "Particles.NormalizedAge"}}},
            {"module": "add_velocity", "velocity": {"expr": "Particles.Copy * Particles.Twice"}}],
        "renderers": [{"type": "sphere", "radius": "Particles.Heat", "color": "Particles.Glow"}]},
        user={"Boost": [1.0, 2.0, 3.0]})
    plan = compile_data(g)
    kinds = plan.emitters[0].attributes
    assert {k: kinds[f"Particles.{k}"] for k in ("Heat", "Wobble", "Hit", "Glow", "Twice", "Copy",
                                                 "Flag", "Boost")} == {
        "Heat": "float", "Wobble": "vec3", "Hit": "bool", "Glow": "vec4", "Twice": "float",
        "Copy": "vec3", "Flag": "bool", "Boost": "vec3"}
    sim = takifx.Simulation(plan)
    sim.step(1)
    p = sim.particles("E")
    assert ((p["Heat"] >= 10) & (p["Heat"] < 20)).all() and 0 < p["Hit"].sum() < 50
    assert np.allclose(p["Twice"], 2 * p["Heat"])
    assert np.array_equal(p["Flag"], p["Hit"] & (p["Heat"] > 15))
    assert np.allclose(p["Velocity"], p["Wobble"] * p["Twice"][:, None], rtol=1e-5)
    assert np.allclose(p["Boost"], [1, 2, 3])
    t = 1 / 60 / 2.0  # NormalizedAge after one frame
    assert np.allclose(p["Glow"], [1 - t, t, 0, 1], atol=1e-6)
    with pytest.raises(GraphError) as e:
        compile_data(system({"particle_spawn": [{"module": "set_parameters", "values": {
            "Particles.Heat": {"expr": "Particles.Hat * 2"}}}]}))
    assert "values.Particles.Heat: expr: unknown name 'Particles.Hat'" in str(e.value)


def ranged(**inputs):
    return system({
        "particle_spawn": [{"module": "set_parameters", "values": {
            "Particles.CollisionRadius": 1.0, "Particles.Position": [0, 0, 0]}}],
        "particle_update": [{"module": "solve_forces_and_velocity"}],
        "simulation_stages": [
            {"name": "Grid", "modules": [{"module": "populate_neighbor_grid", "grid": "G"}]},
            {"name": "PBD", "modules": [{"module": "pbd_particle_collision", "grid": "G", **inputs}]}],
        "data_interfaces": {"G": {"type": "neighbor_grid_3d", "num_cells": [2, 2, 2],
                                  "world_bbox_size": [10, 10, 10]}}}, user={"U": 7.0})


@pytest.mark.parametrize("inputs,message", [
    ({"relaxation_amount": 0}, "relaxation_amount: must be > 0, got 0"),
    ({"unyielding_mass_percentage": 7}, "unyielding_mass_percentage: must be <= 1, got 7"),
    ({"unyielding_mass_percentage": {"user": "U"}}, "unyielding_mass_percentage: user parameter U: "
                                                    "must be <= 1, got 7"),
    ({"static_friction": {"random_range": [-1, 1]}}, "static_friction: must be >= 0, got -1"),
    ({"kinetic_friction": {"curve": [[0, 0.2], [1, -0.5]]}}, "kinetic_friction: must be >= 0"),
])
def test_ranges_are_checked_at_load_with_the_place(inputs, message):
    with pytest.raises(GraphError) as e:
        compile_data(ranged(**inputs))
    assert f"emitters[0].simulation_stages[1].modules[0].{message}" in str(e.value)
    assert len(e.value.problems) == 1


def test_ranges_in_the_json_schema():
    from takifx.graph.schema import json_schema

    props = json_schema()["$defs"]["module.pbd_particle_collision"]["properties"]
    assert props["relaxation_amount"]["anyOf"][0] == {"type": "number", "exclusiveMinimum": 0}
    assert props["unyielding_mass_percentage"]["anyOf"][0] == {"type": "number", "minimum": 0,
                                                               "maximum": 1}


def test_authoring_does_not_import_taichi():
    code = ("import sys, takifx, takifx.graph\n"
            "from takifx.graph.schema import json_schema, module_table\n"
            f"takifx.graph.compile_file({str(ROOT / 'assets' / 'pbd_basic.json')!r})\n"
            "json_schema(); module_table()\n"
            "assert 'taichi' not in sys.modules, 'taichi was imported'\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_readme_module_table_matches_the_registry():
    """The README's module table lists every built-in with its stages and inputs."""
    from takifx.modules.api import REGISTRY

    text = (ROOT / "README.md").read_text()
    table = text[text.index("| module | stages | inputs | writes |"):]
    rows = {}
    for line in table.splitlines()[2:]:
        if not line.startswith("|"):
            break
        name, stages, inputs, _ = (c.strip() for c in line.strip("|").split("|"))
        rows[name] = (stages, re.findall(r"(?:^|, )([a-z_]+)", inputs))
    builtin = {n: c for n, c in REGISTRY.items() if c.source == "built-in" and not c.builtin}
    assert set(rows) == set(builtin)
    inserted = text[text.index("| built-in | where | what it does |"):].split("\n\n")[0]
    assert {n for n, c in REGISTRY.items() if c.builtin} == set(
        re.findall(r"^\| ([a-z_]+) \|", inserted, re.M)) - {"built"}
    for name, cls in builtin.items():
        stages, inputs = rows[name]
        want = "any particle stage" if len(cls.stages) == 3 else ", ".join(
            s.replace("simulation_stage", "simulation stage") for s in sorted(
                cls.stages, key=["emitter_update", "particle_spawn", "particle_update",
                                 "simulation_stage"].index))
        assert stages == want, name
        assert inputs == list(cls.Inputs.model_fields), name


def test_expr_inputs_in_json_schema_are_valid_json():
    """Every value input of every module offers the expression form {"expr": string} in
    the JSON Schema, which survives JSON as it is; the schema then accepts an expression
    where the loader does and refuses one that is not a string, as the loader does."""
    jsonschema = pytest.importorskip("jsonschema", reason="jsonschema not installed")
    from takifx.graph.schema import json_schema
    from takifx.modules.api import REGISTRY, field_kind

    s = json_schema()
    assert json.loads(json.dumps(s)) == s
    expr = {"type": "object", "properties": {"expr": {"type": "string"}}, "required": ["expr"],
            "additionalProperties": False}
    seen = 0
    for name, cls in REGISTRY.items():
        if cls.builtin:
            continue
        props = s["$defs"][f"module.{name}"]["properties"]
        for field in cls.Inputs.model_fields:
            if field_kind(cls.Inputs, field) is not None:
                forms = props[field].get("anyOf", [props[field]])
                assert any(f == expr or f.get("anyOf") and expr in f["anyOf"] for f in forms), \
                    (name, field)
                seen += 1
    assert seen > 50
    g = system({"emitter_update": [{"module": "spawn_burst_instantaneous", "count": 3}],
                "particle_update": [{"module": "drag", "drag": {"expr": "2 + Engine.Time"}}]})
    validator = jsonschema.validators.validator_for(s)(s)
    validator.validate(g)
    compile_data(g)
    g["emitters"][0]["particle_update"][0]["drag"] = {"expr": 3}
    assert not validator.is_valid(g)
    with pytest.raises(GraphError):
        compile_data(g)


def test_builtins_are_modules_in_the_plan():
    from takifx.graph import describe

    plan = compile_data(system({
        "emitter_update": [{"module": "spawn_burst_instantaneous", "count": 3}],
        "particle_spawn": [{"module": "initialize_particle", "lifetime": 0.05}],
        "particle_update": [{"module": "add_velocity", "velocity": [1, 0, 0]}]}))
    kernels = {k.stage: [c.module.name for c in k.calls] for k in plan.emitters[0].kernels}
    assert kernels == {
        "particle_spawn": ["particle_defaults", "initialize_particle", "finite_guard"],
        "particle_update": ["particle_state", "add_velocity", "finite_guard"],
        "end_of_frame": ["finite_guard", "lifetime_kill"]}
    text = describe(plan)
    assert "particle_state  (built-in)" in text and "[runtime]" not in text
    sim = takifx.Simulation(plan)
    sim.step(3)  # Age 1/60, 2/60, 3/60 >= 0.05: all three die at the end of frame 3
    assert sim.stats("E")["died"] == 3 and sim.alive("E") == 0
    # Without Age and Lifetime there is nothing to age or kill.
    bare = compile_data(system({"particle_update": [{"module": "add_velocity"}]}))
    names = [c.module.name for k in bare.emitters[0].kernels for c in k.calls]
    assert "particle_state" not in names and "lifetime_kill" not in names
    with pytest.raises(GraphError) as e:
        compile_data(system({"particle_update": [{"module": "particle_state"}]}))
    assert "particle_update[0].module: particle_state is a built-in that takifx inserts" in str(e.value)
