"""Reuse in JSON (graph/reuse.py): module scripts (used in two graphs, nested, in a
cycle, missing with a did-you-mean, found twice), emitter inheritance (overrides by
path, removals, inserts, a cycle), problems placed in the file they come from with the
chain of uses, the library path, and expansion bitwise equal to writing calls inline."""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import ASSETS, load_asset

import takifx
from takifx.graph import GraphError, compile_file

SCRIPT = {
    "module_script": "heavy_init",
    "doc": "mass, colour and a velocity kick",
    "inputs": {"mass": {"type": "float", "default": 2.0, "min": 0, "unit": "g"},
               "kick": {"type": "vec3", "default": [0, 0, 100]}},
    "modules": [{"module": "initialize_particle", "mass": {"input": "mass"}, "lifetime": 10.0},
                {"module": "add_velocity", "velocity": {"input": "kick"}}],
}


def _write(path, data):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2))
    return path


def _graph(particle_spawn, name="g", **emitter):
    return {"name": name, "seed": 3, "fixed_dt": 1 / 60, "emitters": [{
        "name": "E", "capacity": 64,
        "emitter_update": [{"module": "spawn_burst_instantaneous", "count": 20}],
        "particle_spawn": particle_spawn + [{"module": "sphere_location", "radius": 10.0}],
        "particle_update": [{"module": "gravity_force"}, {"module": "solve_forces_and_velocity"}],
        **emitter}]}


def _problems(path, **kw):
    with pytest.raises(GraphError) as e:
        compile_file(path, **kw)
    return [str(p) for p in e.value.problems], e.value.problems


def _modules(plan, stage="particle_spawn"):
    return [c["module"] for c in getattr(plan.emitters[0].spec, stage)]


def test_a_script_is_used_like_a_module_in_two_graphs(tmp_path):
    _write(tmp_path / "library" / "heavy_init.json", SCRIPT)
    a = _write(tmp_path / "a.json", _graph([{"module": "heavy_init", "mass": 5.0}]))
    b = _write(tmp_path / "shots" / "b.json", _graph([{"module": "heavy_init"}]))
    pa = compile_file(a)
    assert _modules(pa) == ["initialize_particle", "add_velocity", "sphere_location"]
    assert pa.emitters[0].spec.particle_spawn[0]["mass"] == 5.0
    assert pa.dependencies == (str(tmp_path / "library" / "heavy_init.json"),)
    # b is in another folder: the script comes from the library path
    problems, _ = _problems(b)
    assert "unknown module 'heavy_init'" in problems[0]
    pb = compile_file(b, library=[tmp_path / "library"])
    assert pb.emitters[0].spec.particle_spawn[0]["mass"] == 2.0  # the default
    cli = subprocess.run([str(Path(sys.executable).with_name("takifx")), "validate", str(b),
                          "--library", str(tmp_path / "library")], capture_output=True, text=True)
    assert cli.returncode == 0 and "ok (1 emitter(s))" in cli.stdout, cli.stderr
    os.environ["TAKIFX_LIBRARY"] = str(tmp_path / "library")
    try:
        assert compile_file(b).emitters[0].spec.particle_spawn[1]["velocity"] == [0, 0, 100]
    finally:
        del os.environ["TAKIFX_LIBRARY"]


def test_expanding_a_script_is_bitwise_writing_its_calls_inline(tmp_path):
    _write(tmp_path / "heavy_init.json", SCRIPT)
    with_script = _write(tmp_path / "s.json", _graph([
        {"module": "heavy_init", "mass": {"random_range": [1.0, 3.0]}, "kick": [5, 0, 50]}]))
    inline = _write(tmp_path / "i.json", _graph([
        {"module": "initialize_particle", "mass": {"random_range": [1.0, 3.0]}, "lifetime": 10.0},
        {"module": "add_velocity", "velocity": [5, 0, 50]}]))
    runs = []
    for path in (with_script, inline):
        sim = takifx.Simulation.from_file(path)
        sim.step(10)
        runs.append(sim.particles("E"))
    assert np.unique(runs[0]["Mass"]).size > 10  # the random draws are there
    for k in runs[1]:
        assert np.array_equal(runs[0][k], runs[1][k]), k


def test_scripts_nest_and_a_cycle_is_reported_with_its_chain(tmp_path):
    outer = {"module_script": "outer", "inputs": {"m": {"type": "float", "default": 1.0}},
             "modules": [{"module": "heavy_init", "mass": {"input": "m"}}]}
    _write(tmp_path / "outer.json", outer)
    _write(tmp_path / "heavy_init.json", SCRIPT)
    g = _write(tmp_path / "g.json", _graph([{"module": "outer", "m": 7.0}]))
    p = compile_file(g)
    assert _modules(p)[:2] == ["initialize_particle", "add_velocity"]
    assert p.emitters[0].spec.particle_spawn[0]["mass"] == 7.0
    _write(tmp_path / "heavy_init.json", {**SCRIPT, "modules": [{"module": "outer"}]})
    problems, _ = _problems(g)
    assert len(problems) == 1 and "module scripts use each other in a cycle: outer -> " \
        "heavy_init -> outer" in problems[0], problems
    assert "heavy_init.json" in problems[0]  # placed where the cycle closes


def test_a_mistyped_script_gets_a_did_you_mean_and_a_name_found_twice_names_both(tmp_path):
    _write(tmp_path / "heavy_init.json", SCRIPT)
    g = _write(tmp_path / "g.json", _graph([{"module": "heavy_int"}]))
    problems, found = _problems(g)
    assert problems == [f"{g}:{found[0].line}:{found[0].column}: emitters[0].particle_spawn[0]"
                        ".module: unknown module or module script 'heavy_int'; did you mean "
                        "module script 'heavy_init'?"]
    lib = _write(tmp_path / "lib" / "heavy_init.json", SCRIPT).parent
    _write(g, _graph([{"module": "heavy_init"}]))
    problems, _ = _problems(g, library=[lib])
    assert "module script 'heavy_init.json' is found twice" in problems[0]
    assert str(tmp_path / "heavy_init.json") in problems[0] and str(lib / "heavy_init.json") \
        in problems[0]


def test_a_problem_inside_a_script_is_placed_in_the_script_with_the_chain(tmp_path):
    bad = {**SCRIPT, "modules": [{"module": "initialize_particle", "mass": {"input": "mass"},
                                  "lifetime": -1.0},
                                 {"module": "add_velocity", "velocty": {"input": "kick"}}]}
    script = _write(tmp_path / "heavy_init.json", bad)
    g = _write(tmp_path / "g.json", _graph([{"module": "heavy_init", "mass": -3.0, "kik": 1}]))
    problems, found = _problems(g)
    text = "\n".join(problems)
    # the caller's own mistakes: in the graph, at the caller
    assert f"{g}:" in text and "module script heavy_init has no input 'kik'; did you mean " \
        "'kick'?" in text
    assert "heavy_init.mass: must be >= 0, got -3.0" in text
    # fix the caller: now the script's own problems show, in the script's file, each with
    # the place of the use that brought it in
    _write(g, _graph([{"module": "heavy_init", "mass": 3.0}]))
    problems, found = _problems(g)
    assert len(found) == 2, problems
    for p in found:
        assert p.file == str(script) and p.line is not None
        assert p.via and "g.json:" in p.via[0] and "emitters[0].particle_spawn[0] uses module " \
            "script heavy_init" in p.via[0]
    assert {p.path for p in found} == {"modules[0].lifetime", "modules[1].velocty"}
    assert any("did you mean 'velocity'" in s for s in problems)


def test_an_emitter_inherits_with_overrides_removals_and_inserts(tmp_path):
    parent = _graph([{"module": "initialize_particle", "mass": 1.0, "lifetime": 10.0}],
                    name="lib", data_interfaces={})
    parent["emitters"][0]["particle_update"].insert(1, {"module": "drag", "drag": 0.5})
    _write(tmp_path / "library" / "base.json", parent)
    child = {"name": "c", "emitters": [
        {"name": "Child", "parent": "base.json#E", "capacity": 128,
         "set": {"particle_spawn.initialize_particle.mass": 4.0,
                 "particle_spawn[1].radius": 25.0,
                 "emitter_update.spawn_burst_instantaneous.count": 40},
         "remove": ["particle_update.drag"],
         "insert": [{"into": "particle_update", "before": "solve_forces_and_velocity",
                     "items": [{"module": "linear_force", "force": [0, 10, 0]}]}]},
        {"name": "Twin", "parent": "#Child", "set": {"particle_spawn.initialize_particle.mass": 9.0}}]}
    p = compile_file(_write(tmp_path / "c.json", child))
    a, b = (em.spec for em in p.emitters)
    assert a.name == "Child" and a.capacity == 128
    assert a.particle_spawn[0]["mass"] == 4.0 and a.particle_spawn[1]["radius"] == 25.0
    assert a.emitter_update[0]["count"] == 40
    assert [c["module"] for c in a.particle_update] == ["gravity_force", "linear_force",
                                                         "solve_forces_and_velocity"]
    assert b.name == "Twin" and b.capacity == 128 and b.particle_spawn[0]["mass"] == 9.0  # this file
    assert p.dependencies == (str(tmp_path / "library" / "base.json"),)
    # the flat graph is what runs (and what a wedge varies)
    assert p.flat["emitters"][1]["particle_update"][1]["module"] == "linear_force"


def test_bad_inheritance_is_placed_in_the_child(tmp_path):
    _write(tmp_path / "base.json", _graph([], name="lib"))
    g = _write(tmp_path / "c.json", {"name": "c", "emitters": [
        {"parent": "base.json#EE"},
        {"parent": "bsae.json"},
        {"parent": "base.json", "set": {"particle_spawn.sphere_locaton.radius": 1},
         "remove": ["particle_update[7]"]},
        {"name": "X", "parent": "#Y"}, {"name": "Y", "parent": "#X"}]})
    problems, found = _problems(g)
    text = "\n".join(problems)
    assert all(p.file == str(g) for p in found), text
    assert "base.json has no emitter named 'EE'; did you mean 'E'?" in text
    assert "no parent file 'bsae.json'" in text and "did you mean 'base.json'?" in text
    assert "has no element named 'sphere_locaton'; did you mean 'sphere_location'?" in text
    assert "particle_update has 2 element(s); [7] is not one" in text
    assert "emitters inherit in a cycle" in text
    outside = _write(tmp_path.parent / f"{tmp_path.name}_out" / "o.json", _graph([]))
    _write(g, {"name": "c", "emitters": [{"parent": f"../{outside.parent.name}/o.json"}]})
    problems, _ = _problems(g)
    assert "is outside the graph's folder" in problems[0]
    assert compile_file(g, allow_outside_paths=True).emitters[0].spec.name == "E"


def test_shipped_assets_use_the_library(tmp_path):
    """pbd_unyielding is pbd_basic's emitter with a few changes; grain_piles derives two
    emitters from library/grains.json, which uses the size_and_radius_from_mass script."""
    p = compile_file(ASSETS / "pbd_unyielding.json")
    assert p.dependencies == (str(ASSETS / "pbd_basic.json"),)
    flat = load_asset("pbd_unyielding.json")
    assert flat["emitters"][0]["particle_spawn"][0]["values"] == {
        "Particles.Unyielding": {"random_chance": 0.33}}
    piles = compile_file(ASSETS / "grain_piles.json")
    assert set(piles.dependencies) == {str(ASSETS / "library" / n) for n in (
        "grains.json", "size_and_radius_from_mass.json", "color_by_speed.json")}
    sand, marbles = (em.spec for em in piles.emitters)
    assert [c["module"] for c in sand.particle_spawn][1:3] == [
        "calculate_size_and_rotational_inertia_by_mass", "set_parameters"]
    assert marbles.particle_spawn[1]["density"] == 0.012 and sand.particle_spawn[1]["density"] == 0.03
    # explain says where each call came from; the viewer's graph groups a script's calls
    from takifx.graph import describe
    from takifx.runtime.recorder import graph_of

    text = describe(piles)
    assert "from   size_and_radius_from_mass.json:11 modules[0]  (module script " \
        "size_and_radius_from_mass)" in text and "from   grains.json:" in text
    labels = graph_of(piles)[1]
    assert sum("⟨size_and_radius_from_mass⟩" in label for label in labels) == 4  # 2 x 2 emitters
    cli = subprocess.run([str(Path(sys.executable).with_name("takifx")), "modules", "--library",
                          str(ASSETS / "library")], capture_output=True, text=True)
    assert "size_and_radius_from_mass  [module script]" in cli.stdout
    assert "color_by_speed  [dynamic-input script]" in cli.stdout
    assert "max_speed                    float  300 in [0.001, inf]  cm/s" in cli.stdout
    # the JSON Schema with --library knows the scripts' inputs
    import jsonschema

    cli = subprocess.run([str(Path(sys.executable).with_name("takifx")), "schema", "--library",
                          str(ASSETS / "library")], capture_output=True, text=True)
    schema = json.loads(cli.stdout)
    grains = json.loads((ASSETS / "library" / "grains.json").read_text())
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)  # once: jsonschema.validate checks the schema at every call
    validator = cls(schema)
    validator.validate(grains)
    grains["emitters"][0]["particle_spawn"][1]["densty"] = 1.0
    with pytest.raises(jsonschema.ValidationError):
        validator.validate(grains)


def test_preview_reloads_when_a_parent_is_saved(tmp_path):
    from takifx.runtime.preview import Live, _norm
    from takifx.runtime.recorder import Recorder

    shutil.copy(ASSETS / "pbd_basic.json", tmp_path / "pbd_basic.json")
    child = tmp_path / "pbd_unyielding.json"
    shutil.copy(ASSETS / "pbd_unyielding.json", child)
    sim = takifx.Simulation.from_file(child)
    rec = Recorder(sim, rrd=tmp_path / "live.rrd")
    said: list[str] = []
    live = Live(child, sim, rec, say=said.append)
    assert live.frame()
    parent = json.loads((tmp_path / "pbd_basic.json").read_text())
    parent["user"]["AttractionStrength"] = 5.0  # the child has its own user block: unchanged
    parent["emitters"][0]["particle_update"][1]["radius"] = 777.0  # a value the child inherits
    (tmp_path / "pbd_basic.json").write_text(json.dumps(parent))
    live.events.put((time.perf_counter(), _norm(tmp_path / "pbd_basic.json"), None))
    assert live.frame()
    assert live.reloads and live.reloads[-1]["kind"] == "values"  # in place: no recompile
    assert live.sim.plan.emitters[0].spec.particle_update[1]["radius"] == 777.0
    assert live.sim.graph.user["AttractionStrength"] == 400.0
    rec.close()


def test_a_dynamic_input_script_stands_for_an_input_anywhere(tmp_path):
    shutil.copy(ASSETS / "library" / "color_by_speed.json", tmp_path / "color_by_speed.json")
    _write(tmp_path / "warm.json", {   # a dynamic input whose value uses another one
        "dynamic_input": "warm", "inputs": {"top": {"type": "float", "default": 100.0}},
        "value": {"color_by_speed": {"max_speed": {"input": "top"}, "fast": [1, 0.8, 0, 1]}}})
    update = [{"module": "gravity_force"}, {"module": "solve_forces_and_velocity"},
              {"module": "set_parameters", "values": {"Particles.Color": {
                  "color_by_speed": {"max_speed": 200, "slow": [0, 0, 1, 1]}}}},
              {"module": "set_parameters", "values": {"Particles.Heat": {
                  "expr": "length({})".format("Particles.Velocity")}}}]
    g = _write(tmp_path / "g.json", _graph([], particle_update=update))
    p = compile_file(g)
    color = p.emitters[0].spec.particle_update[2]["values"]["Particles.Color"]
    assert color == {"expr": "lerp(vec4(0.0, 0.0, 1.0, 1.0), vec4(1.0, 0.35, 0.1, 1.0), "
                             "clamp(length(Particles.Velocity) / 200.0, 0.0, 1.0))"}
    update[2]["values"]["Particles.Color"] = {"warm": {"top": 50}}
    _write(g, _graph([], particle_update=update))
    color = compile_file(g).emitters[0].spec.particle_update[2]["values"]["Particles.Color"]
    assert "vec4(1.0, 0.8, 0.0, 1.0)" in color["expr"] and "/ 50.0" in color["expr"]
    # the caller's mistakes are the caller's, with did-you-mean and the script input's range
    update[2]["values"]["Particles.Color"] = {"color_by_speed": {"max_sped": 1, "slow": [2, 0, 0, 1]}}
    _write(g, _graph([], particle_update=update))
    problems, found = _problems(g)
    assert all(p.file == str(g) for p in found)
    text = "\n".join(problems)
    assert "dynamic-input script color_by_speed has no input 'max_sped'; did you mean " \
        "'max_speed'?" in text
    assert "color_by_speed.slow: must be <= 1, got 2" in text
    # a form that has no expression spelling, used in the script's expression
    update[2]["values"]["Particles.Color"] = {"color_by_speed": {"max_speed": {
        "random_range": [1.0, 2.0]}}}
    _write(g, _graph([], particle_update=update))
    problems, _ = _problems(g)
    assert "input 'max_speed' is used in an expression of color_by_speed" in problems[0]
    # and the shipped asset that uses it runs
    sim = takifx.Simulation.from_file(ASSETS / "grain_piles.json")
    sim.step(30)
    c = sim.particles("Marbles")["Color"]
    assert len(c) and np.all(c >= 0) and np.all(c <= 1) and np.unique(c[:, 0]).size > 1


def test_files_a_parent_names_are_relative_to_the_parent(tmp_path):
    """debris.json as a parent in a library folder outside the graph's, its mesh next to
    it: the child finds the mesh (the library is trusted), the recorder logs it."""
    lib = tmp_path / "studio_lib"
    shutil.copytree(ASSETS / "meshes", lib / "meshes")
    shutil.copy(ASSETS / "debris.json", lib / "debris.json")
    shot = tmp_path / "shot"
    g = _write(shot / "g.json", {"name": "shot", "emitters": [
        {"parent": "debris.json#Chunks", "capacity": 50}]})
    problems, _ = _problems(g)
    assert "no parent file 'debris.json'" in problems[0]
    p = compile_file(g, library=[lib])
    assert p.emitters[0].spec.renderers[0].mesh == os.path.relpath(lib / "meshes" / "cube.obj",
                                                                     shot)
    from takifx.graph.check import file_problems

    assert file_problems(p) == []
    sim = takifx.Simulation(p)
    with sim.recording(rrd=tmp_path / "shot.rrd"):
        sim.step(3)
    from rrd import entities

    assert "/shot/Chunks/mesh" in entities(tmp_path / "shot.rrd")
    # a library folder is trusted, a relative path out of the graph's folder is not
    _write(g, {"name": "shot", "emitters": [{"parent": "../studio_lib/debris.json#Chunks"}]})
    problems, _ = _problems(g)
    assert "is outside the graph's folder" in problems[0]


def test_malformed_reuse_and_files_are_one_line_each_not_a_traceback(tmp_path):
    """Issue 41, class 4: names over 255 characters (a parent, a module, a dynamic input),
    {"input": [...]} in a script, a script call with "simulation_stages": 1.5, a parent
    whose renderer type is a list, an .npz member that is not an .npy."""
    import zipfile

    long = "x" * 300
    set_color = {"module": "set_parameters", "values": {"Particles.Color": {long: {}}}}
    _write(tmp_path / "s_list.json", {"module_script": "s_list", "inputs": {}, "modules": [
        {"module": "initialize_particle", "mass": {"input": [1, 2]}}]})
    _write(tmp_path / "s_ok.json", {"module_script": "s_ok", "inputs": {},
                                    "modules": [{"module": "initialize_particle"}]})
    _write(tmp_path / "par.json", _graph([], renderers=[{"type": ["sprite"]}]))
    with zipfile.ZipFile(tmp_path / "bad.npz", "w") as z:
        z.writestr("field.npy", b"not an array")
    field = {"module": "vector_field_force", "file": "bad.npz"}
    cases = {
        "long_parent": ({"name": "g", "emitters": [{"parent": f"{long}.json"}]},
                        "no parent file"),
        "long_module": (_graph([{"module": long}]), "unknown module"),
        "long_dynamic": (_graph([], particle_update=[set_color, {"module": "gravity_force"}]),
                         "unknown dynamic input"),
        "input_list": (_graph([{"module": "s_list"}]),
                       "module script s_list has no input [1, 2] (an input is named by a string"),
        "stages_number": (_graph([{"module": "s_ok"}], simulation_stages=1.5),
                          "simulation_stages: expected a list"),
        "renderer_list": ({"name": "g", "emitters": [{"parent": "par.json"}]},
                          "renderers[0].type: unknown type"),
        "npz_member": (_graph([], particle_update=[field, {"module": "solve_forces_and_velocity"}]),
                       "'bad.npz': its member 'field' is not an .npy array"),
    }
    graphs = [_write(tmp_path / f"{name}.json", g) for name, (g, _) in cases.items()]
    r = subprocess.run([sys.executable, "-m", "takifx.runtime.cli", "validate",
                        *map(str, graphs)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    blocks = r.stderr.split("nothing was run.\n")[:-1]
    assert len(blocks) == len(cases), r.stderr
    for (name, (_, want)), block in zip(cases.items(), blocks):
        lines = block.splitlines()[:-1]  # (the last: "1 problem; ")
        assert len(lines) == 1 and want in lines[0], f"{name}: {block}"


SCALED = {"module_script": "scaled_mass", "inputs": {"m": {"type": "float", "default": 1.0}},
          "modules": [{"module": "initialize_particle", "lifetime": 10.0,
                       "mass": {"expr": "Input.m * 2.0"}}]}


def test_an_expression_argument_is_one_operand_or_refused(tmp_path):
    """Issue 41, class 8: an argument that would close the script's brackets
    (`1.0) * 0.0 + (5.0`) is refused at its place; a whole expression stays one operand."""
    _write(tmp_path / "scaled_mass.json", SCALED)
    bad = _write(tmp_path / "bad.json", _graph([{"module": "scaled_mass",
                                                 "m": {"expr": "1.0) * 0.0 + (5.0"}}]))
    said, problems = _problems(bad)
    assert len(said) == 1 and problems[0].path.endswith("particle_spawn[0].m.expr"), said
    assert "syntax error at column 4" in said[0] and "(input 'm' of scaled_mass: an argument is one whole expression)" in said[0]
    good = _write(tmp_path / "good.json", _graph([{"module": "scaled_mass",
                                                   "m": {"expr": "1.0 + 2.0"}}]))
    (call,) = [c for c in compile_file(good).emitters[0].spec.particle_spawn
               if c["module"] == "initialize_particle"]
    assert call["mass"] == {"expr": "(1.0 + 2.0) * 2.0"}


def test_an_expression_is_measured_before_its_inputs_are_put_in(tmp_path):
    """Issue 41, class 3: nested dynamic inputs doubling their argument passed 2 GB; the
    text with its inputs put in is measured first and refused past the limit."""
    for k in range(30):  # t_k doubles its argument and hands it to t_(k-1): 2^30 copies
        inner = {"expr": "Input.x + Input.x"}
        _write(tmp_path / f"t{k}.json", {
            "dynamic_input": f"t{k}", "inputs": {"x": {"type": "float", "default": 1.0}},
            "value": inner if k == 0 else {f"t{k - 1}": {"x": inner}}})
    g = _write(tmp_path / "g.json", _graph([{"module": "initialize_particle", "lifetime": 10.0,
                                             "mass": {"t29": {"x": {"expr": "Particles.Age"}}}}]))
    said, _ = _problems(g)  # before the measure: 2^30 copies built (tens of GB)
    assert any("would pass 20,000 characters (the limit)" in s for s in said), said


def test_script_calls_are_counted_as_they_are_expanded(tmp_path):
    """Issue 41, class 3: scripts of ten calls of the next, six deep, stand for 10^6
    calls (over 20 s and gigabytes to build); expansion stops past limits.modules."""
    _write(tmp_path / "s0.json", {"module_script": "s0", "modules": [
        {"module": "add_velocity", "velocity": [0, 0, 1]}] * 10})
    for k in range(1, 6):
        _write(tmp_path / f"s{k}.json", {"module_script": f"s{k}",
                                         "modules": [{"module": f"s{k - 1}"}] * 10})
    g = _write(tmp_path / "g.json", _graph([{"module": "s5"}]))
    said, problems = _problems(g)  # before the count: 10^6 calls built (minutes)
    (p,) = problems
    assert p.file.endswith("s0.json") and p.path == "modules[8]", p
    assert p.message == ("this stack, its module scripts expanded, holds more than 128 module "
                         "calls (limits.modules); the rest were not expanded"), p
