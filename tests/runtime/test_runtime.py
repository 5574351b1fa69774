"""The particle store: capacity, UniqueID, death and stable compaction, NaN kill, stats."""

from pathlib import Path

import numpy as np
import pytest
from conftest import system

import takifx


def test_spawn_beyond_capacity_is_dropped_counted_and_warned_once(caplog):
    g = system({"capacity": 50, "emitter_update": [{"module": "spawn_rate", "spawn_rate": 1800}],
                "particle_spawn": [{"module": "initialize_particle", "lifetime": 100}]})
    sim = takifx.Simulation.from_dict(g)
    sim.step(1)
    assert sim.stats("E")["spawned"] == 30 and sim.stats("E")["spawn_dropped"] == 0
    sim.step(1)
    s = sim.stats("E")
    assert (s["spawned"], s["spawn_dropped"], s["alive"]) == (20, 10, 50)
    sim.step(3)
    assert sim.stats("E")["spawn_dropped"] == 30
    assert sum("spawn_dropped" in m for m in sim.messages) == 1
    assert sum("spawn_dropped" in r.message for r in caplog.records) == 1


def test_death_and_stable_compaction_keep_uniqueid_order():
    g = system({"capacity": 400, "emitter_update": [{"module": "spawn_rate", "spawn_rate": 600}],
                "particle_spawn": [{"module": "initialize_particle",
                                    "lifetime": {"random_range": [0.05, 0.4]},
                                    "mass": {"expr": "Particles.UniqueID"}}]})
    sim = takifx.Simulation.from_dict(g)
    total_died = 0
    for _ in range(40):
        sim.step()
        total_died += sim.stats("E")["died"]
        p = sim.particles("E")
        ids = p["UniqueID"]
        assert np.all(np.diff(ids) > 0)
        assert np.array_equal(p["Mass"], ids.astype(np.float32))  # rows moved together
        assert np.all(p["Age"] < p["Lifetime"])
    assert total_died > 100
    assert sim.alive("E") + total_died == 40 * 10


def test_nan_particles_are_killed_counted_and_not_propagated():
    grid = {"type": "neighbor_grid_3d", "num_cells": [4, 4, 4], "world_bbox_size": [100, 100, 100]}
    g = system({
        "emitter_update": [{"module": "spawn_burst_instantaneous", "count": 20}],
        "particle_spawn": [
            {"module": "initialize_particle", "lifetime": 100,
             "mass": {"expr": "0.0 if Particles.UniqueID < 5 else 1.0"}},
            {"module": "set_parameters", "values": {"Particles.CollisionRadius": 5.0}},
            {"module": "sphere_location", "radius": 8.0}],
        "particle_update": [{"module": "gravity_force"}, {"module": "solve_forces_and_velocity"}],
        "simulation_stages": [
            {"name": "grid", "modules": [{"module": "populate_neighbor_grid", "grid": "G"}]},
            {"name": "pbd", "iterations": 4,
             "modules": [{"module": "pbd_particle_collision", "grid": "G"}]}],
        "data_interfaces": {"G": grid}})
    sim = takifx.Simulation.from_dict(g)
    sim.step(1)
    s = sim.stats("E")
    assert s["nan_count"] == 5 and s["died"] == 5 and s["alive"] == 15
    p = sim.particles("E")
    assert np.isfinite(p["Position"]).all() and np.isfinite(p["Velocity"]).all()
    assert list(p["UniqueID"]) == list(range(5, 20))
    assert any("nan_count" in m for m in sim.messages)
    sim.step(5)
    assert sim.stats("E")["nan_count"] == 0


def test_stats_keys_and_stage_timings():
    sim = takifx.Simulation.from_file("assets/pbd_basic.json")
    sim.step(2)
    s = sim.stats("Spheres")
    for key in ("alive", "spawned", "died", "spawn_dropped", "grid_out_of_grid", "grid_overflow",
                "contacts", "max_overlap", "nan_count", "ms"):
        assert key in s
    assert set(s["ms"]) >= {"particle_update", "Populate Grid", "Particle Collisions"}


def test_user_parameter_is_honoured():
    ends = []
    for strength in (100.0, 800.0):
        g = system({"emitter_update": [{"module": "spawn_burst_instantaneous", "count": 5}],
                    "particle_spawn": [{"module": "box_location", "size": [50, 50, 50],
                                        "center": [300, 0, 0]}],
                    "particle_update": [{"module": "point_attraction_force",
                                         "strength": {"user": "S"}, "radius": 1000},
                                        {"module": "solve_forces_and_velocity"}]},
                   user={"S": strength})
        sim = takifx.Simulation.from_dict(g)
        sim.step(10)
        ends.append(np.linalg.norm(sim.particles("E")["Velocity"], axis=1))
    assert np.allclose(ends[1], 8 * ends[0], rtol=1e-4)


def test_substeps_equal_frames_of_a_smaller_dt():
    def graph(substeps, dt):
        g = system({"substeps": substeps,
                    "emitter_update": [{"module": "spawn_burst_instantaneous", "count": 30}],
                    "particle_spawn": [
                        {"module": "initialize_particle", "lifetime": 100},
                        {"module": "set_parameters", "values": {"Particles.CollisionRadius": 4.0}},
                        {"module": "sphere_location", "radius": 15.0, "center": [0, 0, 20]}],
                    "particle_update": [{"module": "gravity_force"},
                                        {"module": "solve_forces_and_velocity"}],
                    "simulation_stages": [
                        {"name": "grid", "modules": [{"module": "populate_neighbor_grid", "grid": "G"}]},
                        {"name": "pbd", "iterations": 2, "modules": [
                            {"module": "pbd_particle_collision", "grid": "G"},
                            {"module": "collision", "planes": [{"normal": [0, 0, 1]}]}]}],
                    "data_interfaces": {"G": {"type": "neighbor_grid_3d", "num_cells": [8, 8, 8],
                                              "world_bbox_size": [80, 80, 80], "center": [0, 0, 30]}}},
                   fixed_dt=dt)
        return takifx.Simulation.from_dict(g)

    a, b = graph(4, 1 / 30), graph(1, 1 / 120)
    a.step(10)
    b.step(40)
    pa, pb = a.particles("E"), b.particles("E")
    assert np.abs(pa["Position"] - pb["Position"]).max() < 1e-4
    assert np.allclose(pa["Age"], 10 / 30)
    assert (pa["Position"][:, 2] > 3.0).all()  # the ground, inside the PBD stage, holds


def test_bind_prints_the_address_it_listens_on():
    """--bind 0.0.0.0 listens on every interface, and says so (it printed only a
    127.0.0.1 URL); the default listens on loopback only."""
    import shutil
    import subprocess

    from takifx.runtime.web import WebViewer

    for bind in ("0.0.0.0", "127.0.0.1"):
        v = WebViewer(bind)
        try:
            web_port = int(v.url.split(":")[2].split("/")[0])
            assert v.listening.startswith(f"{bind}:{web_port} (viewer)"), v.listening
            assert ("every interface" in v.listening) == (bind == "0.0.0.0")
            out = subprocess.run(["ss", "-ltnH", f"sport = :{web_port}"], capture_output=True,
                                 text=True).stdout if shutil.which("ss") else ""
            if out:
                assert f"{bind}:{web_port}" in out, out
        finally:
            v.close()


def test_names_are_free_text_end_to_end(tmp_path):
    """Unicode, spaces, '/' and '#' in system and emitter names: kernels compile (names
    reach Taichi only as ASCII identifiers), the recording keeps each name one entity
    path part."""
    from conftest import load_asset
    from rrd import entities

    from takifx.runtime.bind import kernel_identifier
    from takifx.runtime.recorder import Recorder

    assert kernel_identifier("Étincelles #1 / 日本.particle_update") == \
        "k__xc9_tincelles_x20__x23_1_x20__x2f__x20__x65e5__x672c__x2e_particle_update"
    g = load_asset("pbd_basic.json")
    g["name"], g["emitters"][0]["name"] = "sys tème/x", "Étincelles #1 / 日本"
    sim = takifx.Simulation.from_dict(g)
    rec = Recorder(sim, rrd=tmp_path / "u.rrd")
    sim.step(2)
    rec.log_frame()
    rec.close()
    assert sim.alive("Étincelles #1 / 日本") > 0
    assert "/sys\\ tème\\/x/Étincelles\\ \\#1\\ \\/\\ 日本/particles" in entities(tmp_path / "u.rrd")


def test_cli_arch_version_and_a_missing_backend(tmp_path):
    import subprocess
    import sys

    from conftest import ASSETS

    import os

    from conftest import kernel_cache

    # a kernel cache of its own (warm: conftest.kernel_cache): the shared one may be
    # locked by another test's process at this one's exit, and Taichi then warns
    # ("[W ...] Lock ... failed"), not takifx
    env = dict(os.environ, TI_OFFLINE_CACHE_FILE_PATH=str(kernel_cache(tmp_path / "kernels")))

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "takifx.runtime.cli", *args],
                              capture_output=True, text=True, env=env)

    v = cli("--version")
    assert v.returncode == 0 and v.stdout.strip() == f"takifx {takifx.__version__}"
    bad = cli("run", str(ASSETS / "pbd_basic.json"), "--arch", "banana")
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert "'banana' is not one of 'cpu', 'gpu', 'cuda'" in " ".join(bad.stderr.replace("│", " ").split())
    r = cli("run", str(ASSETS / "pbd_basic.json"), "--arch", "cuda", "--frames", "2",
            "--rrd", str(tmp_path / "c.rrd"))
    assert r.returncode == 0, r.stderr
    if "arch x64" in r.stdout or "arch arm64" in r.stdout:  # no CUDA here: said once, plainly
        said = [ln for ln in r.stderr.splitlines() if "cuda" in ln.lower()]
        assert said == ["takifx: cuda is not available on this machine; running on the CPU "
                        f"({'x64' if 'arch x64' in r.stdout else 'arm64'})"], r.stderr
        assert "[W " not in r.stderr
    assert "Simulation" in dir(takifx)


CACHED = """
from conftest import load_asset
import takifx
for name in ("pbd_10k.json", "sand_column.json"):
    g = load_asset(name)
    g["emitters"][0]["capacity"] = 32768  # graph.plan.CELL_ORDER_MIN_CAPACITY: in cell order
    takifx.Simulation.from_dict(g).step(1)
    takifx.runtime.backend.restart()
"""


def test_a_second_process_compiles_no_kernel_whatever_its_hash_seed(tmp_path):
    """Taichi keys a compiled kernel by its code and its fields' SNode ids, so fields
    made in a set's order (which follows the process's hash seed) gave the kernel another
    key in each new process, and it compiled again (the reorder of an emitter stored in
    cell order: ~0.5 s of every run at 32,768 particles and more). Emitters in cell
    order, solved by Jacobi and by Gauss-Seidel by columns: a process of hash seed 1
    (on the default kernel cache, so that the kernels compile once a machine), then one
    of hash seed 2 on a copy of that cache (conftest.kernel_cache) adds no kernel to it."""
    import os
    import subprocess
    import sys

    from conftest import kernel_cache

    def run(seed, **env):
        path = os.pathsep.join(filter(None, (str(Path(__file__).parents[1]), os.environ.get("PYTHONPATH"))))
        env = dict(os.environ, PYTHONHASHSEED=seed, PYTHONPATH=path, **env)
        r = subprocess.run([sys.executable, "-c", CACHED], capture_output=True, text=True, env=env)
        assert r.returncode == 0, r.stderr
        return r.stderr
    for _ in range(3):  # Taichi writes no index where its cache's lock stays taken (it warns)
        if "Lock" not in run("1"):
            break
    cache = kernel_cache(tmp_path / "kernels")
    before = {f.name for f in cache.glob("*.tic")}
    run("2", TI_OFFLINE_CACHE_FILE_PATH=str(cache))
    again = {f.name for f in cache.glob("*.tic")} - before
    assert not again, f"compiled again in a process of another hash seed: {len(again)} kernel(s)"


def test_set_user_and_reset_act_without_recompiling():
    from conftest import load_asset

    g = load_asset("pbd_basic.json")
    sim = takifx.Simulation.from_dict(g)
    sim.step(5)
    builds = sim.builds
    sim.reset()
    sim.set_user("AttractionStrength", 777.0)
    sim.step(30)
    g["user"]["AttractionStrength"] = 777.0
    fresh = takifx.Simulation.from_dict(g)
    fresh.step(30)
    a, b = sim.particles("Spheres"), fresh.particles("Spheres")
    assert all(np.array_equal(a[k], b[k]) for k in b)  # bitwise: as if built with it
    assert sim.builds == builds and sim.frame == 30
    with pytest.raises(KeyError, match="did you mean 'AttractionStrength'"):
        sim.set_user("AttractionStrenght", 1.0)
    with pytest.raises(ValueError, match="finite"):
        sim.set_user("AttractionStrength", float("inf"))
    with pytest.raises(TypeError):
        sim.set_user("AttractionStrength", [1.0, 2.0, 3.0])


def test_the_readme_python_snippet_runs_as_written(tmp_path):
    import os
    import re
    import shutil
    import subprocess
    import sys

    from conftest import ROOT

    text = (ROOT / "README.md").read_text()
    block = text[text.index("## Python API"):]
    code = re.search(r"```python\n(.*?)```", block, re.S).group(1)
    shutil.copytree(ROOT / "assets", tmp_path / "assets")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                       text=True, env={**os.environ, "DISPLAY": ""})
    assert r.returncode == 0, r.stderr
    assert "(10, 3)" in r.stdout
    from pxr import Usd

    assert Usd.Stage.Open(str(tmp_path / "pbd_basic.usdc")).GetEndTimeCode() == 60
    from rrd import last_positions

    assert last_positions(tmp_path / "pbd_basic.rrd", "/pbd_basic/Spheres/particles")[0] == 60


def test_lint_warns_of_a_stack_that_never_moves_and_explain_lists_optional_reads(tmp_path):
    import json
    import subprocess
    import sys

    from conftest import ASSETS

    g = system({"emitter_update": [{"module": "spawn_burst_instantaneous", "count": 4}],
                "particle_spawn": [{"module": "initialize_particle"}],
                "particle_update": [{"module": "gravity_force"}]})
    path = tmp_path / "still.json"
    path.write_text(json.dumps(g))
    r = subprocess.run([sys.executable, "-m", "takifx.runtime.cli", "validate", str(path)],
                       capture_output=True, text=True)
    assert r.returncode == 0
    assert "warning: emitters[0] (E): velocities or forces change but nothing moves the " \
           "particles" in r.stderr
    assets = sorted(ASSETS.glob("*.json"))  # the shipped assets are clean: one process
    r = subprocess.run([sys.executable, "-m", "takifx.runtime.cli", "validate",
                        *map(str, assets)], capture_output=True, text=True)
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr
    assert r.stdout.count(": ok (") == len(assets) > 10
    # several graphs: each said, exit 2 after the last where one fails
    bad = Path(__file__).parents[1] / "bad_graphs" / "misspelt_module.json"
    r = subprocess.run([sys.executable, "-m", "takifx.runtime.cli", "validate", str(bad),
                        str(path), str(bad)], capture_output=True, text=True)
    assert r.returncode == 2 and f"{path}: ok (1 emitter(s))" in r.stdout
    assert r.stderr.count("did you mean 'point_attraction_force'") == 2
    assert r.stderr.rstrip().endswith("2 of 3 graphs failed.")
    from takifx.graph import compile_file, describe

    text = describe(compile_file(ASSETS / "pbd_basic.json"))
    assert "reads if present  Particles.Mass, Particles.PhysicsDrag (absent: its default)" in text


def test_a_loss_warning_names_the_frame_it_is_recorded_at():
    g = system({"emitter_update": [{"module": "spawn_burst_instantaneous", "count": 8,
                                    "spawn_time": 0.05}]})
    g["emitters"][0]["capacity"] = 5
    sim = takifx.Simulation.from_dict(g)
    while not sim.messages:
        sim.step()
    assert sim.stats("E")["spawn_dropped"] == 3
    assert f"spawn_dropped at frame {sim.frame}:" in sim.messages[0]  # sim.frame: as recorded


def test_a_taichi_error_keeps_its_file_line_and_caret():
    """runtime/backend.py lightens Taichi's front end (its error locations are no longer
    wrapped with textwrap): a compile error still names the file, line and function, and
    points at the code."""
    import inspect

    import taichi as ti

    x = ti.field(ti.f32, 4)

    @ti.kernel
    def broken():
        for i in x:
            x[i] = not_a_name + 1.0  # noqa: F821

    line = inspect.getsourcelines(broken)[1] + 3  # the decorator's line + 3
    with pytest.raises(Exception) as e:
        broken()
    msg = str(e.value)
    assert f'File "{__file__}", line {line}, in broken:' in msg, msg
    assert "x[i] = not_a_name + 1.0" in msg and "^^^^^^^^^^" in msg, msg
    assert 'Name "not_a_name" is not defined' in msg, msg


def test_a_field_left_unplaced_still_names_the_line_that_declared_it():
    """runtime/backend.py keeps a field's declaration place as the innermost frames
    (not the whole stack, formatted): Taichi's "not placed" error still names the file,
    line, function and source line that declared the field."""
    import inspect

    import taichi as ti

    from takifx.runtime import backend

    def declare():
        return ti.field(ti.f32)  # no shape: never placed

    line = inspect.getsourcelines(declare)[1] + 1
    try:
        declare()
        with pytest.raises(RuntimeError) as e:
            ti.lang.impl.get_runtime().materialize()
        msg = str(e.value)
        assert "not placed" in msg, msg
        assert f'File "{__file__}", line {line}, in declare' in msg, msg
        assert "return ti.field(ti.f32)  # no shape: never placed" in msg, msg
        assert msg.count('File "') <= backend.TRACEBACK_FRAMES, msg
    finally:
        backend.restart()  # the program holds the unplaced field


def test_traced_vector_reductions_compute_what_taichis_pyfuncs_do_bitwise():
    """runtime/backend.py traces v.norm(), dot, cross, normalized, sum, norm_sqr,
    norm_inv, max and min in a kernel as plain Python instead of Taichi's pyfuncs: the
    same numbers, bitwise, as Taichi's own on random vectors (fast-math included), and
    Taichi's argument checks still refuse a scalar."""
    import numpy as np
    import taichi as ti
    from taichi.lang import matrix_ops

    names = ("sum", "norm_sqr", "norm", "norm_inv", "normalized", "dot", "cross", "max", "min")
    assert all(getattr(matrix_ops, n).__module__.startswith("taichi") for n in names)
    rng = np.random.default_rng(3)
    a_np = rng.normal(size=(64, 3)).astype(np.float32) * 10
    b_np = rng.normal(size=(64, 3)).astype(np.float32)

    def run() -> np.ndarray:
        a, b = ti.Vector.field(3, ti.f32, 64), ti.Vector.field(3, ti.f32, 64)
        out = ti.field(ti.f32, (64, 16))
        a.from_numpy(a_np)
        b.from_numpy(b_np)

        @ti.kernel
        def k():
            for i in range(64):
                x, y = a[i], b[i] * 2.0 + a[i]
                c, n = x.cross(y), (x - y).normalized()
                vals = [x.norm(), x.norm_sqr(), x.dot(y), x.sum(), (x * y).max(), y.min(),
                        c[0], c[1], c[2], n[0], n[1], n[2], x.norm_inv(), x.norm(1e-3),
                        ti.math.dot(c, n), (a[i] + b[i]).norm()]
                for j in ti.static(range(16)):
                    out[i, j] = vals[j]
        k()
        return out.to_numpy()

    def refusal() -> str:
        @ti.kernel
        def scalar_dot() -> ti.f32:
            v = ti.Vector([1.0, 2.0])
            return matrix_ops.dot(v, 1.0)
        with pytest.raises(Exception) as e:
            scalar_dot()
        return str(e.value).split("\n")[-1]

    mine, mine_refused = run(), refusal()
    saved = {n: getattr(matrix_ops, n) for n in names}
    try:
        for n in names:  # Taichi's own, under its checks
            setattr(matrix_ops, n, saved[n].__wrapped__)
        theirs, theirs_refused = run(), refusal()
    finally:
        for n in names:
            setattr(matrix_ops, n, saved[n])
    assert np.isfinite(mine).all()
    assert mine.tobytes() == theirs.tobytes()
    assert mine_refused == theirs_refused == "rhs for dot is not a vector"


def test_the_direct_launch_is_the_kernel_call():
    """runtime/backend.py's Launcher launches a scalar-argument kernel without Taichi's
    Python argument path after its first call: the same results as the kernel's own
    call (i32 and f32 arguments, negative and fractional), the wrong argument count
    refused, other argument types left to Taichi, and the direct path dropped at a
    re-init (its kernel data dies with the program)."""
    import numpy as np
    import taichi as ti

    from takifx.runtime import backend

    x = ti.field(ti.f32, 8)
    n = ti.field(ti.i32, 8)

    def body(a: ti.i32, b: ti.f32, c: ti.i32, d: ti.i32):
        for i in range(a, c):
            x[i] += b * i
            n[i] += d

    direct = backend.Launcher(ti.kernel(body))
    calls = [(0, 1.25, 8, 3), (2, -0.1, 7, -5), (1, 3.0e-3, 5, -70000), (3, 1 / 3, 8, 2**30)]
    for args in calls:
        direct(*args)
    assert direct._go  # the later calls took the direct path
    fast = x.to_numpy(), n.to_numpy()
    x.fill(0.0)
    n.fill(0)
    plain = ti.kernel(body)
    for args in calls:
        plain(*args)
    assert np.array_equal(x.to_numpy().view(np.uint32), fast[0].view(np.uint32))
    assert np.array_equal(n.to_numpy(), fast[1])
    with pytest.raises(TypeError, match="takes 4 arguments"):
        direct(1, 2.0, 3)

    @ti.kernel
    def with_array(a: ti.types.ndarray(dtype=ti.f32, ndim=1)):
        for i in range(a.shape[0]):
            x[i] = a[i]
    other = backend.Launcher(with_array)
    for _ in range(2):
        other(np.arange(8, dtype=np.float32))
    assert other._go is False and x.to_numpy()[7] == 7.0
    backend.restart()
    assert direct._go is None


def test_a_scalar_reads_and_writes_what_the_field_holds():
    """runtime/backend.py's Scalar: a 0-d field's value read and written from Python as
    field[None] does (i32 with negatives, f32 to its bits), from the first access on
    (before and after its direct path is set up), as a kernel sees it."""
    import numpy as np
    import taichi as ti

    from takifx.runtime import backend

    i, f = ti.field(ti.i32, ()), ti.field(ti.f32, ())
    si, sf = backend.Scalar(i), backend.Scalar(f)
    assert si.get() == 0 and sf.get() == 0.0  # the first access: Taichi's own

    @ti.kernel
    def bump():
        i[None] += 1
        f[None] *= 3.0

    for v, w in ((-7, 0.1), (2**31 - 1 - 1, -2.5e-8), (12, 1 / 3)):
        si.set(v)
        sf.set(w)
        bump()
        assert si.get() == i[None] == v + 1
        assert np.float32(sf.get()).view(np.uint32) == np.float32(f[None]).view(np.uint32) \
            == (np.float32(w) * np.float32(3.0)).view(np.uint32)


def test_the_emitters_view_reads_the_running_simulation():
    """Simulation.emitters: each emitter's capacity, places, alive count, next UniqueID,
    kernels and store as they are now (a view kept across steps follows them), read-only."""
    g = system({"capacity": 100, "emitter_update": [{"module": "spawn_rate", "spawn_rate": 600}],
                "particle_spawn": [{"module": "initialize_particle", "lifetime": 0.1}],
                "particle_update": [{"module": "add_velocity", "velocity": [1, 0, 0]}]})
    sim = takifx.Simulation.from_dict(g)
    assert list(sim.emitters) == sim.emitter_names == ["E"] and len(sim.emitters) == 1
    e = sim.emitters["E"]
    assert (e.capacity, e.stored, e.alive, e.next_unique_id) == (100, 100, 0, 0)
    sim.step(8)  # 10 a frame, each living 6 frames: some have died
    ids = sim.particles("E")["UniqueID"]
    assert e.alive == sim.alive("E") == len(ids) < 80 and e.next_unique_id == 80 > ids.max()
    assert [k.label for k in e.kernels] == list(sim.stats("E")["ms"])
    assert e.plan.name == "E" and e.attributes["Particles.Velocity"] == "vec3"
    assert e.unique_id_order is None  # stored in UniqueID order: the store is particles()
    store = e.store(["Velocity", "UniqueID"])
    assert set(store) == {"Velocity", "UniqueID"} and np.array_equal(store["UniqueID"], ids)
    assert set(e.store()) == set(sim.particles("E"))
    with pytest.raises(TypeError):
        e.attributes["Particles.Mass"] = "int"
    with pytest.raises(AttributeError):
        e.capacity = 3
    with pytest.raises(KeyError, match="emitters: E"):
        sim.emitters["F"]
