"""The GPU tier (`-m gpu`): every shipped asset, and scenes made to hit the defects found
on GPU backends, run on each GPU backend this machine has and against the CPU.

Which backends: TAKIFX_GPU_ARCHES (comma separated), else those of cuda and vulkan that
`backend.probe` finds here (`.ci/run` installs Mesa's lavapipe, a Vulkan on the CPU).
With TAKIFX_REQUIRE_GPU set, a backend it names that does not run fails the tier instead
of skipping it (CI: a tier that tests nothing must not pass).

What is compared (docs/design.md, "GPU backends"):
- scenes that are not chaotic: the same particles (UniqueIDs, counts every frame, every
  integer stat) and positions within POSITION_TOL cm of the CPU's;
- chaotic ones (dense PBD beds, where float rounding grows ~10x a frame): the same counts
  and, by statistics, the contacts, the deepest overlap, the mean speed and the extent;
- a GPU run is bitwise the same run to run on one device.
"""

import json
import os

import numpy as np
import pytest
from conftest import ASSETS, load_asset, system

import takifx
from takifx.runtime import backend

pytestmark = pytest.mark.gpu

# cm: float rounding of the GPU's sin, cos, sqrt and division, grown over the frames of
# a scene without dense contacts (30 frames measured on lavapipe: <= 7.7e-3)
POSITION_TOL = 0.02

# frames each asset runs (lavapipe costs ~5-10 ms a kernel launch: the PBD scenes are
# launch-bound, a few seconds a frame); chaotic: compared by statistics
FRAMES = {"grain_piles.json": 8, "pbd_pile.json": 6, "rockfall.json": 10, "sand_column.json": 1,
          "silo.json": 3, "pbd_10k.json": 12}
CHAOTIC = {"pbd_10k.json", "pbd_pile.json", "silo.json", "sand_column.json", "rockfall.json"}
DEFAULT_FRAMES = 20


def _arches() -> list[str]:
    named = os.environ.get("TAKIFX_GPU_ARCHES")
    return [a.strip() for a in named.split(",") if a.strip()] if named else ["vulkan", "cuda"]


_probed: dict[str, dict] = {}


@pytest.fixture(params=_arches())
def gpu(request) -> str:
    """A GPU backend that runs here (probed once per worker), else a skip or, for one
    TAKIFX_REQUIRE_GPU names, a failure."""
    arch = request.param
    if arch not in _probed:
        _probed[arch] = backend.probe(arch, timeout=120.0)
    got = _probed[arch]
    if got["problem"] or got["runs"] != arch:
        required = os.environ.get("TAKIFX_REQUIRE_GPU", "")
        if arch in [a.strip() for a in required.split(",")]:
            pytest.fail(f"{arch} is required (TAKIFX_REQUIRE_GPU) and does not run: "
                        f"{got['problem'] or got['runs']}")
        pytest.skip(f"no {arch} here: {got['problem'] or got['runs']}")
    return arch


def run(graph, arch: str, frames: int) -> dict:
    """Per frame: each emitter's stats; at the end: each emitter's particles."""
    sim = (takifx.Simulation.from_file(graph, arch=arch) if not isinstance(graph, dict)
           else takifx.Simulation.from_dict(graph, arch=arch))
    assert sim.arch == arch or arch == "cpu"
    stats = []
    for _ in range(frames):
        sim.step()
        stats.append({e: {k: v for k, v in sim.stats(e).items() if k != "ms"}
                      for e in sim.emitter_names})
    return {"stats": stats, "particles": {e: sim.particles(e) for e in sim.emitter_names}}


def integer_stats(frame: dict) -> dict:
    return {(e, k): v for e, s in frame.items() for k, v in s.items() if isinstance(v, int)}


def assert_same_particles(cpu: dict, other: dict, tol: float = POSITION_TOL) -> None:
    for e, p in cpu["particles"].items():
        q = other["particles"][e]
        assert np.array_equal(p["UniqueID"], q["UniqueID"]), e
        for name in ("Position", "Velocity"):
            if name in p and len(p[name]):
                scale = 1.0 if name == "Position" else 60.0  # a position error over a frame
                err = np.abs(p[name].astype(np.float64) - q[name]).max()
                assert err <= tol * scale, f"{e}.{name}: {err:.3g} off the CPU's"


def summary(result: dict) -> dict:
    """Per emitter: particles, contacts over the run, deepest overlap, NaNs, the mean
    speed and the largest distance from the origin at the end."""
    out = {}
    for e, p in result["particles"].items():
        frames = [s[e] for s in result["stats"]]
        speed = np.linalg.norm(p["Velocity"], axis=1) if "Velocity" in p else np.zeros(1)
        out[e] = {"alive": len(p["UniqueID"]),
                  "contacts": sum(f.get("contacts", 0) for f in frames),
                  "deepest": max(f.get("max_overlap", 0.0) for f in frames),
                  "nan": sum(f.get("nan_count", 0) for f in frames),
                  "speed": float(speed.mean()) if len(speed) else 0.0,
                  "extent": float(np.abs(p["Position"]).max()) if "Position" in p and len(p["Position"]) else 0.0}
    return out


def assert_alike(cpu: dict, other: dict) -> None:
    """The statistics of a chaotic scene: what the three broken rows of the GPU issue
    got wrong (no contacts found, 2.4x the deepest overlap, twice the mean speed, grains
    flung 60x higher, NaNs counted where there were none) is far outside these bounds."""
    a, b = summary(cpu), summary(other)
    for e in a:
        x, y = a[e], b[e]
        assert y["alive"] == x["alive"] and y["nan"] == x["nan"], (e, x, y)
        assert abs(y["contacts"] - x["contacts"]) <= 0.1 * x["contacts"] + 10, (e, x, y)
        assert y["deepest"] <= 1.3 * x["deepest"] + 1e-3, (e, x, y)
        assert abs(y["speed"] - x["speed"]) <= 0.2 * x["speed"] + 0.5, (e, x, y)
        assert y["extent"] <= 1.1 * x["extent"] + 1.0, (e, x, y)


ALL = sorted(p.name for p in ASSETS.glob("*.json"))


@pytest.mark.parametrize("asset", ALL)
def test_every_shipped_asset_runs_on_the_gpu_as_on_the_cpu(gpu, asset):
    if asset == "rockfall.json":
        pytest.importorskip("trimesh")
    frames = FRAMES.get(asset, DEFAULT_FRAMES)
    cpu = run(ASSETS / asset, "cpu", frames)
    got = run(ASSETS / asset, gpu, frames)
    if asset in CHAOTIC:
        assert_alike(cpu, got)
        return
    for k, (a, b) in enumerate(zip(cpu["stats"], got["stats"])):
        assert integer_stats(a) == integer_stats(b), f"frame {k + 1}"
    assert_same_particles(cpu, got)


def overlapping_pair_of_emitters() -> dict:
    """Two emitters of the grains library, spawned overlapping on a floor: contacts (so
    an overlap sum) from the first frame, and counters of both emitters side by side (the
    64-bit overlap sum was written over the field before it: nan_count 1,329,533)."""
    g = load_asset("grain_piles.json")
    for k, e in enumerate(g["emitters"]):
        e["capacity"] = 40
        e["emitter_update"] = [{"module": "spawn_burst_instantaneous", "count": 40}]
        loc = next(m for m in e["particle_spawn"] if m["module"] == "sphere_location")
        loc["radius"] = 3.0
        loc["center"] = [-60.0 + 120.0 * k, 0.0, 3.0]
    return g


def test_counters_beside_a_64_bit_sum_stay_exact(gpu):
    g = overlapping_pair_of_emitters()
    cpu, got = run(g, "cpu", 4), run(g, gpu, 4)
    assert all(cpu["stats"][0][e]["contacts"] > 100 for e in ("Sand", "Marbles"))
    for a, b in zip(cpu["stats"], got["stats"]):
        assert integer_stats(a) == integer_stats(b)
    assert_same_particles(cpu, got)


def gauss_seidel_bed(n: int = 450, substeps: int = 8) -> dict:
    """sand_column's grains and solver (Gauss-Seidel, rolling, sleep), a small bed: the
    GPU sweep found almost no contact (an atomic in its loops) and flung grains up."""
    g = load_asset("sand_column.json")
    e = g["emitters"][0]
    e["capacity"], e["substeps"] = n, substeps
    e["emitter_update"][0]["count"] = n
    loc = next(m for m in e["particle_spawn"] if m["module"] == "random_packing_location")
    loc.update(size=[30.0, 12.0, 20.0], center=[15.0, 0.0, 10.0], count=n)
    return g


def test_a_gauss_seidel_bed_settles_on_the_gpu_as_on_the_cpu(gpu):
    g = gauss_seidel_bed()
    cpu, got = run(g, "cpu", 9), run(g, gpu, 9)
    assert summary(cpu)["Sand"]["contacts"] > 3000
    assert_alike(cpu, got)
    z = got["particles"]["Sand"]["Position"][:, 2]
    assert z.max() <= cpu["particles"]["Sand"]["Position"][:, 2].max() + 1.0


def test_a_grid_of_more_cells_than_a_thread_loops_over(gpu):
    """pbd_10k's grid has 125,000 cells: its prefix sum on one thread ran past lavapipe's
    65,535 loop iterations and stopped, so no particle had a cell list (no contact)."""
    g = load_asset("pbd_10k.json")
    e = g["emitters"][0]
    e["capacity"] = 2000
    e["emitter_update"] = [{"module": "spawn_burst_instantaneous", "count": 2000}]
    cpu, got = run(g, "cpu", 2), run(g, gpu, 2)
    assert cpu["stats"][0]["Spheres"]["contacts"] > 100
    assert_alike(cpu, got)


@pytest.mark.parametrize("asset", ["pbd_10k.json", "sand_column.json"])
def test_a_gpu_run_is_bitwise_the_same_run_to_run(gpu, asset):
    """No result on a GPU depends on thread timing: integer atomics, float atomics only
    for maxima, sums over neighbours in the cell lists' order (sorted), the Gauss-Seidel
    colours written by one thread each."""
    g = gauss_seidel_bed(200, 2) if asset == "sand_column.json" else load_asset(asset)
    if asset == "pbd_10k.json":
        g["emitters"][0]["capacity"] = 3000
        g["emitters"][0]["emitter_update"] = [{"module": "spawn_burst_instantaneous", "count": 3000}]
    a, b = run(g, gpu, 6), run(g, gpu, 6)
    assert a["stats"] == b["stats"]
    for e, p in a["particles"].items():
        for name, v in p.items():
            assert np.array_equal(v, b["particles"][e][name]), f"{e}.{name}"


def test_a_reload_in_place_on_the_gpu(gpu):
    """A value edit applies in place on a GPU backend as on the CPU (no rebuild), and the
    run goes on matching the CPU's."""
    g = load_asset("pbd_basic.json")
    out = {}
    for arch in ("cpu", gpu):
        sim = takifx.Simulation.from_dict(json.loads(json.dumps(g)), arch=arch)
        sim.step(10)
        edited = json.loads(json.dumps(g))
        edited["user"]["AttractionStrength"] = 50.0
        from takifx.graph.compile import compile_data
        from takifx.graph.load import Locator
        report = sim.reload(compile_data(edited, Locator(None, {})))
        sim.step(10)
        out[arch] = (report, {e: sim.particles(e) for e in sim.emitter_names})
    report = {k: v for k, v in out[gpu][0].items() if k != "ms"}
    assert report == {k: v for k, v in out["cpu"][0].items() if k != "ms"}
    assert report["kind"] == "values", report  # in place: nothing rebuilt
    assert_same_particles({"particles": out["cpu"][1]}, {"particles": out[gpu][1]})


def test_the_software_driver_is_named_once(gpu):
    """On lavapipe (or SwiftShader) `takifx run` says so once: slower than --arch cpu."""
    import subprocess
    import sys

    got = _probed[gpu]
    r = subprocess.run([sys.executable, "-m", "takifx.runtime.cli", "run",
                        str(ASSETS / "fountain.json"), "--frames", "2", "--arch", gpu,
                        "--rrd", os.devnull], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    said = [line for line in (r.stdout + r.stderr).splitlines() if "software" in line]
    if got["software"]:
        assert len(said) == 1 and "slower than --arch cpu" in said[0], said
    else:
        assert said == []


def test_doctor_lists_the_backends_that_run(gpu):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "takifx.runtime.cli", "doctor"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    line = next(x for x in r.stdout.splitlines() if x.strip().startswith(f"--arch {gpu} "))
    assert f"runs {gpu}" in line, line
    assert "--arch cpu     runs " in r.stdout


def test_a_wedge_runs_on_the_gpu_backend(gpu, tmp_path):
    """`takifx wedge --arch vulkan` ends (Ray counts no Vulkan device as a GPU: a task
    that asked for one would wait forever), names a software driver once and writes
    each variant's particles as a run of its graph on that backend gives them."""
    import subprocess
    import sys

    pytest.importorskip("ray")
    out = tmp_path / "w"
    r = subprocess.run([sys.executable, "-m", "takifx.runtime.cli", "wedge",
                        str(ASSETS / "fountain.json"), "--seeds", "1-2", "--frames", "5",
                        "--arch", gpu, "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "2 variant(s): 2 ok" in r.stdout, r.stdout + r.stderr
    said = [line for line in (r.stdout + r.stderr).splitlines() if "slower than --arch cpu" in line]
    assert len(said) == (1 if _probed[gpu]["software"] else 0), said


def test_more_particles_than_a_thread_loops_over_compact_as_on_the_cpu(gpu):
    """70,000 particles, a third dying each frame: the end-of-frame compaction (one CPU
    thread's walk over the places) runs on a GPU in runs of places, and an emitter the
    CPU stores in cell order (32,768 or more, populating a grid) stays in UniqueID order
    there; the survivors, their order and their attributes are the CPU's."""
    g = system({"capacity": 70000,
                "emitter_update": [{"module": "spawn_burst_instantaneous", "count": 70000}],
                "particle_spawn": [{"module": "initialize_particle", "mass": 1.0,
                                    "lifetime": {"random_range": [0.01, 0.06]}},
                                   {"module": "box_location", "size": [100.0, 100.0, 100.0]}],
                "particle_update": [{"module": "gravity_force"},
                                    {"module": "solve_forces_and_velocity"}],
                "simulation_stages": [{"name": "Grid", "modules": [
                    {"module": "populate_neighbor_grid", "grid": "G"}]}],
                "data_interfaces": {"G": {"type": "neighbor_grid_3d", "num_cells": [8, 8, 8],
                                          "world_bbox_size": [200.0, 200.0, 200.0]}}})
    cpu, got = run(g, "cpu", 3), run(g, gpu, 3)
    died = [s["E"]["died"] for s in cpu["stats"]]
    assert all(d > 1000 for d in died[1:]), died
    for a, b in zip(cpu["stats"], got["stats"]):
        assert integer_stats(a) == integer_stats(b)
    assert_same_particles(cpu, got)
