"""Third-party modules and input kinds as real installed distributions.

Each test builds a tiny distribution in a temp folder, `pip install`s it into a
target folder, and runs takifx in a subprocess that has it on its path — the way a
user's plugin reaches takifx, with no change to takifx.
"""

import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]

OSCILLATE = '''
"""{"oscillate": {"amplitude": a, "frequency": f, "offset": c}}: c + a sin(2 pi f t)."""
import math
from dataclasses import dataclass

from pydantic import BaseModel, ConfigDict

from takifx.modules.api import FLOAT, Helper, ti, vec_from


class Args(BaseModel):
    model_config = ConfigDict(extra="forbid")
    amplitude: float = 1.0
    frequency: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class Oscillate(Helper):
    args: dict

    key = "oscillate"
    gives = frozenset({FLOAT})
    summary = "a sine of Engine.Time"
    Args = Args

    def params(self, path):
        a = self.args
        return [(path, [a["amplitude"], a["frequency"], a["offset"]])]

    def compile(self, kind, ctx, path):
        base = ctx.param(self.params(path)[0][1], path)
        amp, freq, off = (vec_from(ctx.params, base + k, 1) for k in range(3))
        t = ctx.reader("Engine.Time")

        @ti.func
        def value(i):
            return off() + amp() * ti.sin(2.0 * math.pi * freq() * t(i))
        return value
'''


def docs_example(heading: str = "") -> str:
    """The first example of docs/modules.md (the wind module), or of its section
    `heading`, exactly as printed."""
    text = (ROOT / "docs" / "modules.md").read_text()
    return re.search(r"```python\n(.*?)```", text[text.index(heading):], re.S).group(1)


def install(tmp: Path, dist: str, files: dict[str, str], entry_points: dict[str, dict]) -> Path:
    """Build distribution `dist` from `files` (package-relative) and pip-install it into
    a target folder, which is returned (put it on PYTHONPATH)."""
    src = tmp / f"src-{dist}"
    pkg = dist.replace("-", "_")
    (src / pkg).mkdir(parents=True)
    (src / pkg / "__init__.py").write_text("")
    for name, text in files.items():
        (src / pkg / name).write_text(text)
    eps = "".join(f'\n[project.entry-points."{g}"]\n' + "".join(
        f'{k} = "{v}"\n' for k, v in group.items()) for g, group in entry_points.items())
    (src / "pyproject.toml").write_text(textwrap.dedent(f"""\
        [build-system]
        requires = ["setuptools>=70.1"]
        build-backend = "setuptools.build_meta"

        [project]
        name = "{dist}"
        version = "0.1.0"

        [tool.setuptools]
        packages = ["{pkg}"]

        [tool.setuptools.package-data]
        "{pkg}" = ["*.json"]
        """) + eps)
    target = tmp / "site"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                        "--no-build-isolation", "--no-index", "--target", str(target), str(src)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert list(target.glob(f"{pkg}-0.1.0.dist-info/entry_points.txt"))
    return target


def takifx(target: Path, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(target)}
    return subprocess.run([sys.executable, "-m", "takifx.runtime.cli", *args], capture_output=True,
                          text=True, env=env, cwd=cwd, timeout=300)


def python(target: Path, code: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(target)}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                          cwd=cwd, timeout=300)


GRAPH = {
    "name": "windy", "seed": 3, "fixed_dt": 0.02, "user": {"Gust": 2.0},
    "emitters": [{
        "name": "Leaves", "capacity": 16,
        "emitter_update": [{"module": "spawn_burst_instantaneous", "count": 8}],
        "particle_spawn": [{"module": "initialize_particle", "mass": {"random_range": [1, 2]},
                            "lifetime": 100},
                           {"module": "box_location", "size": [10, 10, 10]}],
        "particle_update": [
            {"module": "gust_force", "wind_velocity": [0, 500, 0],
             "air_resistance": {"user": "Gust"}},
            {"module": "set_parameters", "values": {
                "Particles.Flutter": {"oscillate": {"amplitude": 2, "frequency": 0.5}}}},
            {"module": "solve_forces_and_velocity"}],
    }],
}


def test_module_and_input_kind_from_a_distribution(tmp_path):
    target = install(tmp_path, "takifx-wind", {"gust_force.py": docs_example(),
                                               "oscillate.py": OSCILLATE},
                     {"takifx.modules": {"gust_force": "takifx_wind.gust_force:GustForce"},
                      "takifx.inputs": {"oscillate": "takifx_wind.oscillate:Oscillate"}})
    graph = tmp_path / "windy.json"
    graph.write_text(json.dumps(GRAPH))

    r = takifx(target, "modules", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert re.search(r"gust_force  \[particle_update\]  \(takifx-wind 0\.1\.0\)", r.stdout)
    assert "air_resistance" in r.stdout and "in [0, inf)" in r.stdout
    assert "drag  [particle_update]  (built-in)" in r.stdout
    r = takifx(target, "inputs", cwd=tmp_path)
    assert "oscillate  gives float  (takifx-wind 0.1.0)" in r.stdout, r.stdout
    assert "amplitude" in r.stdout
    r = takifx(target, "schema", cwd=tmp_path)
    schema = json.loads(r.stdout)
    assert "module.gust_force" in schema["$defs"]
    assert "oscillate" in json.dumps(schema["$defs"]["module.drag"])
    assert takifx(target, "validate", str(graph), cwd=tmp_path).returncode == 0

    bad = json.loads(json.dumps(GRAPH))
    bad["emitters"][0]["particle_update"][0]["air_resistance"] = -1.0
    bad["emitters"][0]["particle_update"][0]["wind_velocty"] = [0, 0, 0]
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    r = takifx(target, "validate", str(tmp_path / "bad.json"), cwd=tmp_path)
    assert r.returncode == 2
    assert "particle_update[0].air_resistance: must be >= 0, got -1" in r.stdout + r.stderr
    assert "did you mean 'wind_velocity'" in r.stdout + r.stderr

    # The Python API runs it; compare with a numpy reference of both plugin pieces.
    r = python(target, textwrap.dedent(f"""
        import json, numpy as np, takifx
        sim = takifx.Simulation.from_file({str(graph)!r})
        sim.step(10)
        p = sim.particles("Leaves")
        np.savez({str(tmp_path / "out.npz")!r}, **p)
        """), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    p = np.load(tmp_path / "out.npz")
    m, dt, k = p["Mass"].astype(np.float64), 0.02, 2.0
    v = np.zeros((8, 3))
    for _ in range(10):  # wind force, then semi-implicit Euler
        v = v + k * (np.array([0, 500, 0]) - v) / m[:, None] * dt
    assert np.allclose(p["Velocity"], v, rtol=1e-4, atol=1e-3)
    t_last = 9 * dt  # Engine.Time during the last frame
    assert np.allclose(p["Flutter"], 2 * np.sin(2 * np.pi * 0.5 * t_last), atol=1e-5)


def test_broken_and_clashing_plugins_are_reported_and_harmless(tmp_path):
    clash = docs_example().replace('name = "gust_force"', 'name = "drag"')
    target = install(tmp_path, "takifx-bad", {
        "broken.py": "raise ImportError('this plugin needs numpy 99')\n", "clash.py": clash},
        {"takifx.modules": {"broken": "takifx_bad.broken:Broken",
                            "drag": "takifx_bad.clash:GustForce"}})
    r = takifx(target, "modules", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "plugin takifx-bad 0.1.0 (takifx.modules: broken = takifx_bad.broken:Broken) not " \
           "loaded: ImportError: this plugin needs numpy 99" in out
    assert "module 'drag' from takifx-bad 0.1.0 (takifx_bad.clash.GustForce) clashes with " \
           "'drag' from built-in (takifx.modules.drag.Drag)" in out
    assert "drag  [particle_update]  (built-in)" in out
    r = takifx(target, "run", str(ROOT / "assets" / "pbd_basic.json"), "--frames", "3",
               "--rrd", str(tmp_path / "x.rrd"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "not loaded" in r.stderr  # the run says so once, and goes on


@pytest.mark.parametrize("where", ["attr", "reader"])
def test_undeclared_attribute_is_refused_naming_the_file(tmp_path, where):
    src = docs_example().replace('velocity = ctx.reader("Particles.Velocity")',
                                f'velocity = ctx.{where}("Particles.Mass")')
    if where == "attr":
        src = src.replace("velocity(i))", "velocity[i])")
    target = install(tmp_path, "takifx-sloppy", {"gust_force.py": src},
                     {"takifx.modules": {"gust_force": "takifx_sloppy.gust_force:GustForce"}})
    graph = tmp_path / "windy.json"
    g = json.loads(json.dumps(GRAPH))
    del g["emitters"][0]["particle_update"][1]
    graph.write_text(json.dumps(g))
    r = python(target, f"import takifx; takifx.Simulation.from_file({str(graph)!r})", tmp_path)
    assert r.returncode != 0
    assert re.search(r"takifx_sloppy/gust_force\.py: module 'gust_force' uses Particles\.Mass "
                     rf"through ctx\.{where} but does not declare it", r.stderr), r.stderr[-2000:]
    r = takifx(target, "run", str(graph), "--frames", "1", "--rrd", str(tmp_path / "x.rrd"),
               cwd=tmp_path)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert re.search(r"^error: .*takifx_sloppy/gust_force\.py: module 'gust_force' uses "
                     r"Particles\.Mass", r.stderr, re.M), r.stderr


ARROWS = '''
"""Arrows (Rerun Arrows3D) from each particle along a vec3 attribute."""
from typing import Literal

from takifx.modules.api import Renderer


class ArrowRenderer(Renderer):
    type: Literal["arrows"]
    vector: str = "Particles.Velocity"
    """a vec3 attribute"""
    scale: float = 0.1
    """arrow length per unit of the vector"""
    ATTRS = {**Renderer.ATTRS, "vector": ("vec3", None)}

    def log(self, out):
        out.rec.log(f"{out.base}/arrows{out.suffix}", out.rr.Arrows3D(
            origins=out.p["Position"], vectors=self.scale * out.attr(self.vector, 3),
            colors=out.colors))
'''

TALLY = '''
"""A data interface that counts, and a module that counts particles into it."""
from typing import Literal

from takifx.modules.api import (INT, PARTICLE_UPDATE, Block, DataInterface, Module,
                                ModuleInputs, Piece, Stat, ti)


class Tally(DataInterface):
    type: Literal["tally"]
    stats = {"tallied": Stat(INT, "sum", "particles counted this frame")}

    def create(self, name, capacity):
        return TallyFields()


class TallyFields:
    def __init__(self):
        self.count = ti.field(ti.i32, ())

    def counters(self):
        return {"tallied": int(self.count[None])}


class CountParticles(Module):
    name = "count_particles"
    stages = frozenset({PARTICLE_UPDATE})
    summary = "count the particles into a tally"

    class Inputs(ModuleInputs):
        tally: str

    def interfaces(self):
        return {"tally": self.inputs.tally}

    def build(self, ctx):
        t = ctx.interface(self.inputs.tally)

        @ti.func
        def reset(_):
            t.count[None] = 0

        @ti.func
        def body(i):
            ti.atomic_add(t.count[None], 1)
        return Piece(body, pre=[Block(reset, 1)])
'''


def test_renderer_and_data_interface_from_a_distribution(tmp_path):
    poles = docs_example("## Adding a collider shape")
    target = install(tmp_path, "takifx-extras", {"arrows.py": ARROWS, "tally.py": TALLY,
                                                 "poles.py": poles},
                     {"takifx.renderers": {"arrows": "takifx_extras.arrows:ArrowRenderer"},
                      "takifx.data_interfaces": {"tally": "takifx_extras.tally:Tally"},
                      "takifx.colliders": {"poles": "takifx_extras.poles:Pole"},
                      "takifx.modules": {"count_particles": "takifx_extras.tally:CountParticles"}})
    g = json.loads(json.dumps(GRAPH))
    em = g["emitters"][0]
    em["particle_update"] = [{"module": "count_particles", "tally": "Count"},
                             {"module": "solve_forces_and_velocity"},
                             {"module": "collision", "planes": [], "poles": [{"x": 1e4}]}]
    em["particle_spawn"].append({"module": "add_velocity", "velocity": [10, 0, 0]})
    em["data_interfaces"] = {"Count": {"type": "tally"}}
    em["renderers"] = [{"type": "arrows", "scale": 0.5}]
    graph = tmp_path / "extras.json"
    graph.write_text(json.dumps(g))
    r = takifx(target, "run", str(graph), "--frames", "4", "--rrd", str(tmp_path / "x.rrd"),
               cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "tallied=8" in r.stdout  # the data interface's stat, reported like any other
    r = python(target, textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(ROOT / "tests")!r})
        import numpy as np
        from rrd import by_frame
        v = by_frame({str(tmp_path / "x.rrd")!r}, "/windy/Leaves/arrows", "Arrows3D:vectors")
        assert np.allclose(np.array(v[4]), [[5.0, 0.0, 0.0]] * 8, atol=1e-3), v
        n = by_frame({str(tmp_path / "x.rrd")!r}, "/windy/stats/Leaves/Count/tallied",
                     "Scalars:scalars")
        assert n[4] == [8.0], n
        """), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    bad = json.loads(json.dumps(g))
    bad["emitters"][0]["renderers"] = [{"type": "arrows", "vector": "Particles.Mass"}]
    bad["emitters"][0]["data_interfaces"] = {"Count": {"type": "taly"}}
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    r = takifx(target, "validate", str(tmp_path / "bad.json"), cwd=tmp_path)
    assert r.returncode == 2
    assert "data_interfaces.Count.type: unknown type 'taly'; did you mean 'tally'?" in r.stderr, \
        r.stderr
    shared = json.loads(json.dumps(g))  # a tally is not shareable: not at the system level
    shared["data_interfaces"] = shared["emitters"][0].pop("data_interfaces")
    (tmp_path / "shared.json").write_text(json.dumps(shared))
    r = takifx(target, "validate", str(tmp_path / "shared.json"), cwd=tmp_path)
    assert r.returncode == 2
    assert "data_interfaces.Count.type: a tally cannot be shared by emitters" in r.stderr, \
        r.stderr


def test_a_plugin_ships_module_scripts_on_the_library_path(tmp_path):
    """A distribution's `takifx.library` entry point names a folder of scripts: graphs
    use them by name, `takifx modules` lists them."""
    script = {"module_script": "plugin_heavy", "doc": "heavy particles from a plugin",
              "inputs": {"mass": {"type": "float", "default": 5.0, "min": 0}},
              "modules": [{"module": "initialize_particle", "mass": {"input": "mass"}}]}
    target = install(tmp_path, "takifx-scriptlib", {
        "plugin_heavy.json": json.dumps(script),
        "lib.py": "from pathlib import Path\nFOLDER = str(Path(__file__).parent)\n"},
        {"takifx.library": {"scriptlib": "takifx_scriptlib.lib:FOLDER"}})
    graph = {"name": "p", "emitters": [{"name": "E", "capacity": 8,
             "emitter_update": [{"module": "spawn_burst_instantaneous", "count": 4}],
             "particle_spawn": [{"module": "plugin_heavy", "mass": 2.0}]}]}
    (tmp_path / "g.json").write_text(json.dumps(graph))
    r = takifx(target, "validate", "g.json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    r = takifx(target, "modules", cwd=tmp_path)
    assert "plugin_heavy  [module script]" in r.stdout and "takifx_scriptlib" in r.stdout
    r = takifx(Path(tmp_path / "nowhere"), "validate", "g.json", cwd=tmp_path)
    assert r.returncode == 2 and "unknown module 'plugin_heavy'" in r.stderr  # not installed
