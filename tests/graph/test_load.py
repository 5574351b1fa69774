"""The loader: every bad graph yields its messages with places; CLI exit code 2."""

import json
import subprocess
import sys

import pytest
from conftest import ASSETS, ROOT, load_asset, system

import takifx
from takifx.graph import GraphError, compile_data, compile_file

BAD = ROOT / "tests" / "bad_graphs"
EXPECTED = json.loads((BAD / "expected.json").read_text())


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_bad_graph_problems(name):
    with pytest.raises(GraphError) as e:
        compile_file(BAD / f"{name}.json")
    got = [(p.path, p.message, p.line) for p in e.value.problems]
    want = EXPECTED[name]
    assert len(got) == len(want), got
    for (path, msg, line), (wpath, wmsg, wline) in zip(got, want):
        assert path == wpath
        assert wmsg in msg
        assert line == wline
    for p in e.value.problems:
        assert p.file.endswith(f"{name}.json") and p.column >= 1


def test_every_bad_graph_has_expectations():
    assert sorted(p.stem for p in BAD.glob("*.json") if p.stem != "expected") == sorted(EXPECTED)


def test_validate_cli_exit_codes():
    bad = subprocess.run([sys.executable, "-m", "takifx.runtime.cli", "validate",
                          str(BAD / "misspelt_module.json")], capture_output=True, text=True)
    assert bad.returncode == 2
    assert "Traceback" not in bad.stderr
    assert "misspelt_module.json:74:21: emitters[0].particle_update[1].module: unknown module" \
        in bad.stderr
    good = subprocess.run([sys.executable, "-m", "takifx.runtime.cli", "validate",
                           str(ASSETS / "pbd_basic.json")], capture_output=True, text=True)
    assert good.returncode == 0, good.stderr


def test_from_dict_raises_graph_error_and_nothing_runs():
    g = system({"particle_spawn": [{"module": "initialize_particle", "mass": "heavy"}]})
    with pytest.raises(takifx.GraphError) as e:
        takifx.Simulation.from_dict(g)
    assert e.value.problems[0].path == "emitters[0].particle_spawn[0].mass"


def test_schema_key_accepted_and_schema_describes_modules():
    from takifx.graph.schema import json_schema

    data = load_asset("pbd_basic.json")
    assert "$schema" in data
    compile_data(data)
    s = json_schema()
    names = {d["title"] for k, d in s["$defs"].items() if k.startswith("module.")}
    assert {"pbd_particle_collision", "populate_neighbor_grid", "collision"} <= names
    pbd = s["$defs"]["module.pbd_particle_collision"]["properties"]
    assert "static_friction" in pbd and pbd["static_friction"]["description"]


def test_schema_validates_the_shipped_assets():
    jsonschema = pytest.importorskip("jsonschema", reason="jsonschema not installed")
    from takifx.graph.schema import json_schema

    s = json_schema()
    cls = jsonschema.validators.validator_for(s)
    cls.check_schema(s)  # once (1.4 s): jsonschema.validate checks the schema at every call
    validator = cls(s)
    for path in sorted(ASSETS.glob("*.json")) + sorted(ASSETS.glob("validation/*.json")):
        validator.validate(json.loads(path.read_text()))


def test_the_shipped_schema_is_current_and_the_assets_point_at_it(tmp_path):
    """assets/schema/system.schema.json is `takifx schema -o` output of this version;
    every asset's "$schema" names a file that exists; defaults are written as a graph
    writes them (a number, not {"value": ...})."""
    from takifx.graph.schema import json_schema

    shipped = ASSETS / "schema" / "system.schema.json"
    assert json.loads(shipped.read_text()) == json_schema(), \
        "regenerate it: takifx schema -o assets/schema/system.schema.json"
    for path in ASSETS.glob("*.json"):
        ref = json.loads(path.read_text()).get("$schema")
        assert ref and (path.parent / ref).resolve() == shipped.resolve(), path
    drag = json_schema()["$defs"]["module.drag"]["properties"]
    out = tmp_path / "s.json"
    r = subprocess.run([sys.executable, "-m", "takifx.runtime.cli", "schema", "-o", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0 and json.loads(out.read_text()) == json_schema()
    coll = json_schema()["$defs"]["module.collision"]["properties"]
    assert coll["restitution"]["default"] == 0.0 and "drag" in drag


@pytest.mark.parametrize("bad,fragment", [
    ({"user": {"K": "x"}}, "a user parameter is a number"),
    ({"fixed_dt": 0}, "greater than or equal to 0.000001"),
    ({"emitters": []}, "at least 1 item"),
])
def test_top_level_problems(bad, fragment):
    g = {**system({}), **bad}
    with pytest.raises(GraphError) as e:
        compile_data(g)
    assert any(fragment in p.message for p in e.value.problems), e.value.problems


@pytest.mark.parametrize("call,fragment", [
    ({"module": "set_parameters", "values": {"Particles.Colr": [1, 0, 0, 1]}},
     "did you mean 'Particles.Color'"),
    ({"module": "set_parameters", "values": {"Particles.Mass": {"random_rnge": [1, 2]}}},
     "unknown dynamic input 'random_rnge'; did you mean 'random_range'?"),
    ({"module": "set_parameters", "values": {"Particles.Mass": {"expr": "Particles.Mas * 2"}}},
     "did you mean 'Particles.Mass'"),
    ({"module": "set_parameters", "values": {"Particles.Mass": {"expr": "Particles.Color * 2"}}},
     "expr gives a vec4, this input needs a float"),
    ({"module": "set_parameters", "values": {"Particles.Unyielding": {"random_range": [0, 1]}}},
     "use random_chance for a bool"),
    ({"module": "initialize_particle", "mass": {"curve": [[1, 1], [0, 2]]}}, "increasing t"),
    ({"module": "initialize_particle", "mass": {"user": "Nope"}}, "unknown user parameter 'Nope'"),
])
def test_input_problems(call, fragment):
    g = system({"particle_spawn": [{"module": "initialize_particle"}, call]})
    with pytest.raises(GraphError) as e:
        compile_data(g)
    assert any(fragment in p.message for p in e.value.problems), e.value.problems
    assert all(p.path.startswith("emitters[0].particle_spawn[1]") for p in e.value.problems)


def test_grid_read_before_populated_and_emitter_inputs():
    g = system({
        "emitter_update": [{"module": "spawn_rate", "spawn_rate": {"random_range": [1, 2]}}],
        "particle_spawn": [{"module": "set_parameters", "values": {
            "Particles.Position": [0, 0, 0], "Particles.CollisionRadius": 1.0}}],
        "particle_update": [{"module": "solve_forces_and_velocity"}],
        "simulation_stages": [{"name": "s", "modules": [
            {"module": "pbd_particle_collision", "grid": "G"},
            {"module": "populate_neighbor_grid", "grid": "G"}]}],
        "data_interfaces": {"G": {"type": "neighbor_grid_3d", "num_cells": [2, 2, 2],
                                  "world_bbox_size": [10, 10, 10]}}})
    with pytest.raises(GraphError) as e:
        compile_data(g)
    msgs = [p.message for p in e.value.problems]
    assert any("read before it is populated" in m for m in msgs)
    assert any("emitter_update input takes a literal" in m for m in msgs)


def test_explain_lists_kernels_and_attributes():
    from takifx.graph import describe

    text = describe(compile_file(ASSETS / "pbd_basic.json"))
    assert "kernel Spheres.Particle_Collisions x4" in text
    assert "Particles.CollisionRadius" in text and "bool" in text


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_cli_validate_each_bad_graph(name):
    r = subprocess.run([sys.executable, "-m", "takifx.runtime.cli", "validate",
                        str(BAD / f"{name}.json")], capture_output=True, text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr + r.stdout
    for path, msg, line in EXPECTED[name]:
        assert f"{name}.json:{line}:" in r.stderr and f"{path}: " in r.stderr and msg in r.stderr


# ---- what no schema sees: encodings, sizes, nesting, non-finite numbers -------------

def _problems_of(tmp_path, raw: bytes) -> list:
    p = tmp_path / "g.json"
    p.write_bytes(raw)
    with pytest.raises(GraphError) as e:
        compile_file(p)
    return e.value.problems


def _text(g) -> str:
    return json.dumps(g, indent=1)


@pytest.mark.parametrize("raw,line,message", [
    (_text(load_asset("pbd_basic.json")).encode("utf-16"), 1, "the file is UTF-16"),
    (b'{\n  "name": "a\xffb"}', 2, "not UTF-8: byte 0xff at offset 14"),
    (bytes(range(256)), 2, "not UTF-8: byte 0x80 at offset 128"),  # 0x0a is a newline
    (b'{"name": "x", "seed": ' + b"9" * 5000 + b', "emitters": []}', 1,
     "a number of 5,000 digits (at most 30 are read)"),
    (b'{"name": "x", "emitters": ' + b"[" * 100_000 + b"]" * 100_000 + b"}", None,
     "JSON nested too deeply to read"),
])
def test_undecodable_files_are_one_problem_with_a_place(tmp_path, raw, line, message):
    (p,) = _problems_of(tmp_path, raw)
    assert message in p.message and p.line == line


def test_places_in_a_large_file_escaped_keys_and_a_key_given_twice(tmp_path):
    """A problem's line:column is where its value (or key) starts, whatever the file's
    size (a 3 MB one: once past a pure-Python source map's 1 MiB, key paths only), through
    escaped keys, and at the last of a key given twice (the one json.loads keeps)."""
    g = load_asset("pbd_basic.json")
    em = g["emitters"][0]
    em["capacity"] = -5
    em["particle_update"].insert(0, {"module": "drag", "dr\u00e4g": 1.0})
    text = json.dumps(g, indent=1).replace('"capacity": -5',
                                           '"capacity": 7,' + " " * 3_000_000 + '"capacity": -5')
    assert text.count('"dr\\u00e4g"') == 1  # the key stays escaped in the file
    problems = {p.path: p for p in _problems_of(tmp_path, text.encode())}
    cap = problems["emitters[0].capacity"]
    at = text.index('-5')
    assert (cap.line, cap.column) == (text.count("\n", 0, at) + 1,
                                      at - text.rfind("\n", 0, at))
    (key,) = [p for k, p in problems.items() if k.startswith("emitters[0].particle_update[0]")]
    at = text.index('"dr\\u00e4g"')
    assert (key.line, key.column) == (text.count("\n", 0, at) + 1,
                                      at - text.rfind("\n", 0, at)), key


def test_a_utf8_byte_order_mark_is_accepted(tmp_path):
    p = tmp_path / "g.json"
    p.write_bytes(b"\xef\xbb\xbf" + _text(load_asset("pbd_basic.json")).encode())
    compile_file(p)


def test_a_file_over_the_size_limit_is_refused_before_reading(tmp_path, monkeypatch):
    from takifx.graph import load

    monkeypatch.setattr(load, "MAX_FILE_BYTES", 1000)
    (p,) = _problems_of(tmp_path, b" " * 1001 + b"{}")
    assert p.message == "the file is 0.0 MiB (1,003 bytes); a graph may be at most 0.0 MiB " \
                        "(1,000 bytes)"


def test_non_finite_numbers_surrogates_and_deep_nesting_are_refused_at_their_places():
    g = load_asset("pbd_basic.json")
    g["fixed_dt"] = float("nan")
    g["user"]["AttractionStrength"] = float("inf")
    g["user"]["Huge"] = 1e39  # infinite as float32
    g["emitters"][0]["data_interfaces"]["Grid"]["center"] = [float("nan"), 0.0, 0.0]
    g["emitters"][0]["particle_spawn"][0]["mass"] = {"expr": "1e39 * Particles.UniqueID"}
    g["emitters"][0]["name"] = "\ud800"
    with pytest.raises(GraphError) as e:
        compile_data(g)
    got = {p.path: p.message for p in e.value.problems}
    assert got == {
        "fixed_dt": "NaN is not a number takifx can simulate (finite, at most 3.403e+38 in size)",
        "user.AttractionStrength": "infinite is not a number takifx can simulate (finite, at "
                                   "most 3.403e+38 in size)",
        "user.Huge": "1e+39 is not a number takifx can simulate (finite, at most 3.403e+38 "
                     "in size)",
        "emitters[0].data_interfaces.Grid.center[0]": "NaN is not a number takifx can simulate "
                                                      "(finite, at most 3.403e+38 in size)",
        "emitters[0].name": "'\\ud800' holds a lone UTF-16 surrogate, which no file or "
                            "terminal can hold"}
    del g["emitters"][0]["data_interfaces"]["Grid"]["center"], g["user"]["Huge"]
    g["fixed_dt"], g["user"]["AttractionStrength"], g["emitters"][0]["name"] = 0.01, 1.0, "E"
    with pytest.raises(GraphError) as e:
        compile_data(g)
    assert [(p.path, p.message) for p in e.value.problems] == [
        ("emitters[0].particle_spawn[0].mass", "expr: 1e39 is beyond float32 (at most 3.4e38)")]
    deep: list = []
    g["emitters"][0]["particle_spawn"][0]["mass"] = deep
    for _ in range(200):
        deep.append([])
        deep = deep[0]
    with pytest.raises(GraphError) as e:
        compile_data(g)
    assert [(p.path, p.message) for p in e.value.problems] == [
        ("emitters[0].particle_spawn", "nested more than 64 levels deep")]


# ---- what the machine cannot do: limits, memory, paths -------------------------------

def _problems(g) -> list[tuple[str, str]]:
    with pytest.raises(GraphError) as e:
        compile_data(g)
    return [(p.path, p.message) for p in e.value.problems]


@pytest.mark.parametrize("edit,path,message", [
    (lambda g: g["emitters"][0].update(capacity=1_000_000_000_000), "emitters[0].capacity",
     "1,000,000,000,000 particles is over the most takifx can index (536,870,912"),
    (lambda g: g["emitters"][0].update(capacity=2**31), "emitters[0].capacity",
     "2,147,483,648 particles is over the most takifx can index"),
    (lambda g: g["emitters"][0].update(capacity=2**63), "emitters[0].capacity",
     "9,223,372,036,854,775,808 particles is over the most takifx can index"),
    (lambda g: g["emitters"][0].update(capacity=1_000_000_000), "emitters[0].capacity",
     "1,000,000,000 particles is over the most takifx can index"),
    (lambda g: g["emitters"][0].update(capacity=20_000_000), "emitters[0].capacity",
     '20,000,000 particles is over the limit of 16,777,216 (raise it explicitly with '
     '"limits": {"capacity": 20000000} in the graph)'),
    (lambda g: g["emitters"][0]["simulation_stages"][0].update(iterations=10**9),
     "emitters[0].simulation_stages[0].iterations", "1,000,000,000 iterations is over the limit of 64"),
    (lambda g: g["emitters"][0].update(substeps=10**6), "emitters[0].substeps",
     "1,000,000 substeps is over the limit of 64"),
    (lambda g: g["emitters"][0]["data_interfaces"]["Grid"].update(num_cells=[512] * 3),
     "emitters[0].data_interfaces.Grid", "134,217,728 cells is over the limit of 16,777,216"),
    (lambda g: g["emitters"][0]["particle_update"].extend([{"module": "drag", "drag": 0.1}] * 9000),
     "emitters[0].particle_update", "9,003 module calls is over the limit of 128"),
    (lambda g: g.update(fixed_dt=1e12), "fixed_dt", "less than or equal to 1"),
    (lambda g: g.update(fixed_dt=1e-9), "fixed_dt", "greater than or equal to 0.000001"),
])
def test_sizes_beyond_the_limits_are_refused_with_the_number(edit, path, message):
    g = load_asset("pbd_basic.json")
    edit(g)
    ((got_path, got),) = _problems(g)
    assert got_path == path and message in got, got


def test_limits_can_be_raised_and_memory_is_checked_against_a_budget(monkeypatch):
    g = load_asset("pbd_basic.json")
    g["emitters"][0]["capacity"] = 20_000_000
    g["limits"] = {"capacity": 20_000_000}
    monkeypatch.setenv("TAKIFX_MAX_MEMORY", "1000000")  # 1 TB: the raised limit passes
    compile_data(g)
    monkeypatch.setenv("TAKIFX_MAX_MEMORY", "100")
    ((path, message),) = _problems(g)
    assert path == "emitters[0].capacity"
    assert message.startswith("the graph needs at least 3.4 GB (this emitter 3.4 GB: "
                              "20,000,000 particles × 27 values, plus its data interfaces "
                              "and the buffers of its cell order) "
                              "but the budget is 0.1 GB (TAKIFX_MAX_MEMORY"), message
    g["limits"]["memory_mb"] = 10_000  # the graph's own budget wins
    compile_data(g)


def test_validate_cli_max_memory():
    r = subprocess.run([sys.executable, "-m", "takifx.runtime.cli", "validate",
                        str(ASSETS / "pbd_10k.json"), "--max-memory", "1"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "but the budget is 0.0 GB (TAKIFX_MAX_MEMORY" in r.stderr


@pytest.mark.parametrize("mesh,message", [
    ("meshes/a\x00b.obj", "cannot use 'meshes/a\\x00b.obj' as a path: embedded null byte"),
    ("loop.obj", "cannot use 'loop.obj' as a path"),
    ("x" * 300 + ".obj", "File name too long"),
    ("meshes", "'meshes' is a folder, not a file"),
])
def test_bad_mesh_paths_are_one_line_with_the_place(tmp_path, mesh, message):
    import os
    import shutil

    shutil.copytree(ASSETS / "meshes", tmp_path / "meshes")
    os.symlink(tmp_path / "loop.obj", tmp_path / "loop.obj")  # a link to itself
    g = load_asset("debris.json")
    g["emitters"][0]["renderers"][0]["mesh"] = mesh
    graph = tmp_path / "g.json"
    graph.write_text(json.dumps(g))
    with pytest.raises(GraphError) as e:
        compile_file(graph)
    ((p),) = e.value.problems
    assert p.path == "emitters[0].renderers[0].mesh" and message in p.message, p.message


@pytest.mark.parametrize("expr", [
    "sin(" * 1000 + "Particles.UniqueID" + ")" * 1000, "1.0 if " + "not " * 1000 + "true else 0.0",
    "1.0" + " + 1.0" * 1000, "1.0 if true else " * 1000 + "2.0", "(" * 5000 + "1.0" + ")" * 5000,
])
def test_deep_expressions_validate_without_recursion_errors(expr):
    g = load_asset("pbd_basic.json")
    g["emitters"][0]["particle_spawn"][0]["mass"] = {"expr": expr}
    try:
        compile_data(g)  # accepted: it compiles too (tests/modules/test_api.py)
    except GraphError as e:
        ((path, message),) = \
            [(p.path, p.message) for p in e.problems]
        assert path == "emitters[0].particle_spawn[0].mass"
        assert "expression of more than 1,024 operations" in message


@pytest.mark.parametrize("kind", ["user", "emitters", "modules", "expression", "curve"])
def test_huge_graphs_are_refused_at_once_with_the_limit(tmp_path, kind):
    g = load_asset("pbd_basic.json")
    em = g["emitters"][0]
    if kind == "user":
        g["user"] = {f"P{i}": float(i) for i in range(2_000_000)}
    elif kind == "emitters":
        g["emitters"] = [dict(em, name=f"E{i}") for i in range(30_000)]
    elif kind == "modules":
        em["particle_update"] = [{"module": "drag", "drag": 0.1}] * 400_000
    elif kind == "expression":
        em["particle_spawn"][0]["mass"] = {"expr": "1.0 + " * 2_000_000 + "1.0"}
    else:
        em["particle_update"].insert(0, {"module": "drag", "drag": {
            "curve": [[i * 1e-6, 0.1] for i in range(1_000_000)], "of": "Particles.Age"}})
    path = tmp_path / "big.json"
    path.write_text(json.dumps(g))
    with pytest.raises(GraphError) as e:
        compile_file(path)
    (p,) = e.value.problems
    assert ("a graph may be at most 16.0 MiB" in p.message or
            "at most 10,000 are allowed in one list or object" in p.message or
            "the limit is 20,000" in p.message), p
