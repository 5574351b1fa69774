"""Files a graph names stay inside the graph's folder and the library folders (issue 41,
class 1): parents, module scripts, dynamic-input scripts, meshes and vector fields,
each through `--library`, TAKIFX_LIBRARY and a plugin's `takifx.library` folder. `..`
out of a root, an absolute path and a link inside a library to a file elsewhere are
refused with their place, before the file is opened; nothing of an outside file's
contents (SECRET_TOKEN) reaches a message. Names inside a library are relative to the
file that writes them."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ASSETS

from takifx.graph import GraphError, compile_file

SECRET = "SECRET_TOKEN"
REFUSED = "is outside the graph's folder and the library folders"
ABSOLUTE = "is an absolute path"


def _write(path: Path, data) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2))
    return path


def _emitter(name="E", spawn=(), update=(), **extra) -> dict:
    spawn = [*spawn, {"module": "sphere_location", "radius": 5.0}]
    return {"name": name, "capacity": 16,
            "emitter_update": [{"module": "spawn_burst_instantaneous", "count": 4}],
            "particle_spawn": [{"module": "initialize_particle", "lifetime": 5.0},
                               *spawn],
            "particle_update": [*update, {"module": "solve_forces_and_velocity"}], **extra}


def _graph(*emitters) -> dict:
    return {"name": "g", "seed": 1, "fixed_dt": 1 / 60, "emitters": list(emitters)}


def _mesh(file) -> dict:
    return {"module": "static_mesh_location", "file": file}


def _field(file) -> dict:
    return {"module": "vector_field_force", "file": file, "size": [50, 50, 50]}


@pytest.fixture
def world(tmp_path):
    """tmp/outside (secrets), tmp/studio/lib (the library), tmp/shots/shot (the graphs):
    `../../outside` leads out of both the library and the graph's folder."""
    out, lib, shot = tmp_path / "outside", tmp_path / "studio" / "lib", tmp_path / "shots" / "shot"
    for d in (out, lib / "meshes", lib / "fields", lib / "sub", shot):
        d.mkdir(parents=True, exist_ok=True)
    assert "." not in str(tmp_path)  # an absolute dynamic-input name holds no dot
    # Outside: files whose names fit what the graphs ask for, holding the token.
    _write(out / "secret.json", _graph(_emitter(SECRET)))
    _write(out / "secret_script.json", {"module_script": "linked_script",
                                        "inputs": {SECRET: {"type": "float", "default": 1}},
                                        "modules": [{"module": "initialize_particle"}]})
    _write(out / "secret_dyn.json", {"dynamic_input": "linked_dyn",
                                     "inputs": {SECRET: {"type": "float", "default": 1}},
                                     "value": 1.0})
    (out / "secret.obj").write_text(f"# {SECRET}\n" + (ASSETS / "meshes" / "cube.obj").read_text())
    np.save(out / "secret.npy", np.zeros((2, 2, 2, 3), np.float32))
    # The library: a parent, scripts, a dynamic input, a mesh and a field, and links out.
    shutil.copy(ASSETS / "meshes" / "cube.obj", lib / "meshes" / "rock.obj")
    np.save(lib / "fields" / "wind.npy", np.ones((2, 2, 2, 3), np.float32))
    _write(lib / "lib_base.json", _graph(
        _emitter("Rocks"),
        _emitter("Scatter", [_mesh("meshes/rock.obj")], [_field("fields/wind.npy")],
                 renderers=[{"type": "mesh", "mesh": "meshes/rock.obj"}]),
        _emitter("Escape", [_mesh("../../outside/secret.obj")]),
        _emitter("EscapeField", update=[_field("../../outside/secret.npy")]),
        _emitter("Linked", [_mesh("meshes/linked.obj")]),
        _emitter("LinkedField", update=[_field("fields/linked.npy")])))
    _write(lib / "sub" / "nested.json", {"name": "n", "emitters": [{"parent": "sibling.json"}]})
    _write(lib / "sub" / "sibling.json", _graph(_emitter("Sibling")))
    _write(lib / "sub" / "grandchild.json", {"name": "c", "emitters": [
        {"parent": "../lib_base.json#Scatter", "name": "Child"}]})
    _write(lib / "mesh_scatter.json", {
        "module_script": "mesh_scatter",
        "inputs": {"mesh": {"type": "any", "default": "meshes/rock.obj"}},
        "modules": [{"module": "static_mesh_location", "file": {"input": "mesh"}}]})
    _write(lib / "field_push.json", {
        "module_script": "field_push",
        "inputs": {"field": {"type": "any", "default": "fields/wind.npy"}},
        "modules": [{"module": "vector_field_force", "file": {"input": "field"},
                     "size": [50, 50, 50]}]})
    _write(lib / "tint.json", {"dynamic_input": "tint", "inputs": {}, "value": [1, 0, 0, 1]})
    for link, target in (("linked.json", "secret.json"), ("linked_script.json", "secret_script.json"),
                         ("linked_dyn.json", "secret_dyn.json"), ("meshes/linked.obj", "secret.obj"),
                         ("fields/linked.npy", "secret.npy")):
        (lib / link).symlink_to(out / target)
    return tmp_path, lib, shot


def _cases(tmp: Path, lib: Path) -> dict:
    """{graph name: (graph, "ok" or what its refusal says)}."""
    out = tmp / "outside"
    color = lambda v: {"module": "set_parameters", "values": {"Particles.Color": v}}  # noqa: E731
    return {
        # inside the roots: found, and names in the library are relative to the library
        "ok_parent": (_graph({"parent": "lib_base.json#Rocks"}), "ok"),
        "ok_nested_parent": (_graph({"parent": "sub/nested.json"}), "ok"),
        "ok_library_files": (_graph({"parent": "lib_base.json#Scatter"}), "ok"),
        "ok_grandparent_files": (_graph({"parent": "sub/grandchild.json"}), "ok"),
        "ok_script_files": (_graph(_emitter(spawn=[{"module": "mesh_scatter"}],
                                            update=[{"module": "field_push"}])), "ok"),
        "ok_dynamic": (_graph(_emitter(spawn=[color({"tint": {}})])), "ok"),
        # parents
        "parent_up": (_graph({"parent": "../../outside/secret.json#Nope"}), REFUSED),
        "parent_abs": (_graph({"parent": "/etc/passwd"}), ABSOLUTE),
        "parent_link": (_graph({"parent": "linked.json#Nope"}), REFUSED),
        # module scripts
        "script_up": (_graph(_emitter(spawn=[{"module": "../../outside/secret_script"}])), REFUSED),
        "script_abs": (_graph(_emitter(spawn=[{"module": str(out / "secret_script")}])), ABSOLUTE),
        "script_link": (_graph(_emitter(spawn=[{"module": "linked_script", "x": 1}])), REFUSED),
        # dynamic-input scripts (a name with a dot is no dynamic input: no `..`)
        "dynamic_abs": (_graph(_emitter(spawn=[color({str(out / "secret_dyn"): {}})])), ABSOLUTE),
        "dynamic_link": (_graph(_emitter(spawn=[color({"linked_dyn": {"x": 1}})])), REFUSED),
        # meshes: a script's input given by the graph, a library parent's own names
        "mesh_up": (_graph(_emitter(spawn=[{"module": "mesh_scatter",
                                            "mesh": "../../outside/secret.obj"}])), REFUSED),
        "mesh_abs": (_graph(_emitter(spawn=[{"module": "mesh_scatter", "mesh": "/etc/passwd"}])),
                     ABSOLUTE),
        "mesh_abs_inside": (_graph(_emitter(spawn=[{"module": "mesh_scatter", "mesh": str(
            lib / "meshes" / "rock.obj")}])), ABSOLUTE),
        "mesh_lib_up": (_graph({"parent": "lib_base.json#Escape"}), REFUSED),
        "mesh_link": (_graph({"parent": "lib_base.json#Linked"}), REFUSED),
        # vector fields
        "field_up": (_graph(_emitter(update=[{"module": "field_push",
                                              "field": "../../outside/secret.npy"}])), REFUSED),
        "field_abs": (_graph(_emitter(update=[{"module": "field_push", "field": "/etc/passwd"}])),
                      ABSOLUTE),
        "field_lib_up": (_graph({"parent": "lib_base.json#EscapeField"}), REFUSED),
        "field_link": (_graph({"parent": "lib_base.json#LinkedField"}), REFUSED),
    }


def _plugin(tmp: Path, lib: Path) -> Path:
    """A distribution, as pip installs one, whose `takifx.library` entry point names `lib`;
    the folder returned goes on PYTHONPATH."""
    site = tmp / "site"
    (site / "takifx_studio").mkdir(parents=True)
    (site / "takifx_studio" / "__init__.py").write_text(f"FOLDER = {str(lib)!r}\n")
    info = site / "takifx_studio-0.1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: takifx-studio\nVersion: 0.1.0\n")
    (info / "entry_points.txt").write_text("[takifx.library]\nstudio = takifx_studio:FOLDER\n")
    return site


def _validate(args: list, env: dict, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, **env}
    if "PYTHONPATH" in env and os.environ.get("PYTHONPATH"):  # the caller's path kept
        env["PYTHONPATH"] += os.pathsep + os.environ["PYTHONPATH"]
    return subprocess.run([sys.executable, "-m", "takifx.runtime.cli", "validate", *args],
                          capture_output=True, text=True, env=env, cwd=cwd, timeout=300)


def _blocks(r: subprocess.CompletedProcess, graphs: list[Path]) -> dict[str, str]:
    """What `validate` said about each graph: "ok", or its problems (the failing graphs'
    blocks come in order on stderr, each ending "…; nothing was run.")."""
    said = {g.stem: "ok" for g in graphs if f"{g}: ok" in r.stdout}
    blocks = [b for b in r.stderr.split("nothing was run.\n") if "problem" in b]
    failed = [g.stem for g in graphs if g.stem not in said]
    assert len(blocks) == len(failed), r.stderr
    return said | dict(zip(failed, blocks))


@pytest.mark.parametrize("route", ["--library", "TAKIFX_LIBRARY", "plugin"])
def test_every_file_a_graph_names_stays_inside_its_roots(world, route):
    tmp, lib, shot = world
    cases = _cases(tmp, lib)
    graphs = [_write(shot / f"{name}.json", g) for name, (g, _) in cases.items()]
    args, env = [str(g) for g in graphs], {"TAKIFX_LIBRARY": ""}
    if route == "--library":
        args += ["--library", str(lib)]
    elif route == "TAKIFX_LIBRARY":
        env["TAKIFX_LIBRARY"] = str(lib)
    else:
        env["PYTHONPATH"] = str(_plugin(tmp, lib))
    r = _validate(args, env, cwd=shot)
    assert "Traceback" not in r.stderr, r.stderr
    assert SECRET not in r.stdout + r.stderr, r.stderr
    said = _blocks(r, graphs)
    for name, (_, want) in cases.items():
        if want == "ok":
            assert said[name] == "ok", f"{name}: {said[name]}"
            continue
        lines = [ln for ln in said[name].splitlines() if "problem" not in ln.split(":")[-1]]
        assert len(lines) == 1 and want in lines[0] and "--allow-outside-paths" in lines[0], \
            f"{name}: {said[name]}"
        assert "malformed" not in lines[0] and "has no" not in lines[0], f"{name}: {lines[0]}"
        # placed: file:line:column: JSON path (the graph, or the library file naming it)
        head = lines[0].split(": ", 2)
        assert head[0].rsplit(":", 2)[-1].isdigit() and head[1].startswith("emitters["), lines[0]
        in_library = name.endswith("_lib_up") or (name.endswith("_link") and name[0] in "mf")
        if in_library:  # a library parent's own mesh or field: placed in the library file
            assert head[0].startswith(str(lib / "lib_base.json")) and "(via " in lines[0], lines[0]
            if name.endswith("_link"):  # the name as the library file writes it
                assert ("'meshes/linked.obj'" if name[0] == "m" else "'fields/linked.npy'") \
                    in lines[0], lines[0]
        else:
            assert head[0].startswith(str(shot / f"{name}.json")), lines[0]


def test_refused_files_are_never_opened_and_the_flag_lets_them_in(world):
    """In process, with an audit hook listing what is opened: no refused file is, and
    `allow_outside_paths=True` (`--allow-outside-paths`) reads the outside parent."""
    tmp, lib, shot = world
    out = tmp / "outside"
    opened: list[str] = []
    listening = [True]  # (a hook stays for the process: it stops listening at the end)

    def hook(event, args):
        if listening[0] and event == "open" and args and isinstance(args[0], (str, Path)):
            opened.append(str(args[0]))
    sys.addaudithook(hook)
    try:
        for name, (graph, want) in _cases(tmp, lib).items():
            if want == "ok":
                continue
            g = _write(shot / f"{name}.json", graph)
            opened.clear()
            with pytest.raises(GraphError) as e:
                compile_file(g, library=[lib])
            text = str(e.value)
            assert SECRET not in text and len(e.value.problems) == 1, text
            touched = [p for p in opened if p == "/etc/passwd" or Path(p).resolve().is_relative_to(out)]
            assert touched == [], f"{name} opened {touched}"
        g = _write(shot / "allowed.json", _graph({"parent": f"../../outside/secret.json#{SECRET}"}))
        with pytest.raises(GraphError):
            compile_file(g, library=[lib])
        opened.clear()
        plan = compile_file(g, library=[lib], allow_outside_paths=True)
        assert plan.emitters[0].spec.name == SECRET
        assert str(out / "secret.json") in opened  # (the hook sees what is opened)
    finally:
        listening[0] = False
    r = _validate([str(g), "--library", str(lib), "--allow-outside-paths"], {}, cwd=shot)
    assert r.returncode == 0, r.stderr


def test_a_graph_without_a_library_refuses_absolute_paths_to_its_own_files(tmp_path):
    """An absolute path is refused even where it leads into the graph's folder: names are
    relative, so a graph reads the same files wherever it is copied."""
    shutil.copy(ASSETS / "meshes" / "cube.obj", tmp_path / "cube.obj")
    g = _write(tmp_path / "g.json", _graph(_emitter(spawn=[_mesh(str(tmp_path / "cube.obj"))])))
    with pytest.raises(GraphError) as e:
        compile_file(g)
    assert ABSOLUTE in str(e.value) and "emitters[0].particle_spawn[1].file" in str(e.value)
    assert len(e.value.problems) == 1
    assert compile_file(g, allow_outside_paths=True).emitters
    _write(g, _graph(_emitter(spawn=[_mesh("cube.obj")])))
    assert compile_file(g).emitters
