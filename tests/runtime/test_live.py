"""The preview loop in-process (runtime/preview.py `Live`), fed saves the way its
watcher delivers them: a new graph whose first frame fails is reverted, a graph that
fails its own frame halts until a save fixes it, referenced files are re-confined on
every change, and structural reloads do not grow memory."""

import json
import os
import shutil
import time

import numpy as np
import pytest
import taichi as ti
from conftest import ASSETS, load_asset, system

import takifx
from takifx.modules.api import (
    EMITTER_UPDATE,
    PARTICLE_UPDATE,
    Float,
    Lit,
    Module,
    ModuleInputs,
    Piece,
)
from takifx.runtime.preview import Live, _norm
from takifx.runtime.recorder import Recorder


@pytest.fixture(scope="module", autouse=True)
def failing_modules():
    """Two modules that fail on purpose, registered for this file's tests only."""
    from takifx.modules.api import REGISTRY

    class BrokenKernel(Module):
        """A module whose kernel code does not compile: the build succeeds, the first step
        fails inside Taichi (as a plugin with a bug would)."""

        name = "test_broken_kernel"
        stages = frozenset({PARTICLE_UPDATE})
        summary = "fails to compile (tests the preview's revert)"

        class Inputs(ModuleInputs):
            pass

        def build(self, ctx):
            @ti.func
            def body(i):
                no_such_function(i)  # noqa: F821
            return Piece(body)

    class FlakySpawn(Module):
        """An emitter script that raises once its emitter is older than `after`."""

        name = "test_flaky_spawn"
        stages = frozenset({EMITTER_UPDATE})
        summary = "raises after a while (tests the preview's halt)"

        class Inputs(ModuleInputs):
            after: Float = Lit(0.05)
            """emitter time after which it raises, s"""

        def spawn_count(self, ctx) -> float:
            if ctx.time > ctx.host(self.inputs.after):
                raise RuntimeError("flaky host script")
            return 0.0

    yield BrokenKernel, FlakySpawn
    for cls in (BrokenKernel, FlakySpawn):
        REGISTRY.pop(cls.name, None)


def live_of(tmp_path, g, name="live.json"):
    graph = tmp_path / name
    graph.write_text(json.dumps(g, indent=2))
    sim = takifx.Simulation.from_file(graph)
    rec = Recorder(sim, rrd=tmp_path / "live.rrd")
    said: list[str] = []
    return Live(graph, sim, rec, say=said.append), said


def save(live, g) -> None:
    """What the watcher puts on the queue for a save: the bytes at that moment."""
    live.events.put((time.perf_counter(), live.path, json.dumps(g).encode()))


def test_a_new_graph_that_fails_its_first_frame_is_reverted(tmp_path):
    g = load_asset("pbd_basic.json")
    live, said = live_of(tmp_path, g)
    for _ in range(3):
        assert live.frame()
    bad = json.loads(json.dumps(g))
    bad["emitters"][0]["particle_update"].insert(0, {"module": "test_broken_kernel"})
    save(live, bad)
    assert not live.frame()  # the frame failed and was undone
    assert any("recompiling Spheres" in s for s in said)
    (rejected,) = [s for s in said if "failed its first frame" in s]
    assert "live.json" in rejected and "no_such_function" in rejected
    assert live.sim.plan.emitters[0].spec.particle_update[0]["module"] != "test_broken_kernel"
    assert not live.halted and live.sim.frame == 3
    for _ in range(2):
        assert live.frame()
    ref = takifx.Simulation.from_file(_write(tmp_path / "ref.json", g))
    ref.step(5)
    got, want = live.sim.particles("Spheres"), ref.particles("Spheres")
    assert all(np.array_equal(got[k], want[k]) for k in want)  # bitwise: nothing leaked
    live.rec.close()


def _write(path, g):
    path.write_text(json.dumps(g))
    return path


def test_a_graph_that_fails_its_own_frame_waits_for_a_fixing_save(tmp_path):
    g = load_asset("pbd_basic.json")
    flaky = json.loads(json.dumps(g))
    flaky["emitters"][0]["emitter_update"].append({"module": "test_flaky_spawn", "after": 0.06})
    live, said = live_of(tmp_path, flaky)
    stepped = sum(live.frame() for _ in range(8))
    assert stepped == 4  # t = 0, 1/60, 2/60, 3/60 pass; 4/60 > 0.06 raises
    assert live.halted and live.sim.frame == 4
    (failed,) = [s for s in said if "failed:" in s]
    assert failed.startswith("frame 5 failed: RuntimeError: flaky host script")
    assert "waiting for a save that fixes it" in failed
    save(live, {**g, "emitters": "nope"})  # a bad save while halted: reported, still halted
    assert not live.frame() and live.halted
    assert any("still waiting for a save that runs" in s for s in said)
    save(live, g)
    assert live.frame() and not live.halted and live.sim.frame == 5
    live.rec.close()


def test_every_save_is_judged_even_when_a_later_one_supersedes_it(tmp_path):
    g = load_asset("pbd_basic.json")
    live, said = live_of(tmp_path, g)
    live.frame()
    for k in range(3):  # saves that arrive while one frame (or a compile) is running
        bad = json.loads(json.dumps(g))
        bad["emitters"][0]["capacity"] = -k
        save(live, bad)
    good = json.loads(json.dumps(g))
    good["user"]["AttractionStrength"] = 123.0
    save(live, good)
    live.frame()
    assert live.rejected == 3
    assert sum("emitters[0].capacity" in s for s in said) == 3
    assert live.sim.graph.user["AttractionStrength"] == 123.0
    live.rec.close()


def test_referenced_files_are_confined_again_on_every_change(tmp_path):
    proj, outside = tmp_path / "proj", tmp_path / "outside"
    shutil.copytree(ASSETS / "meshes", proj / "meshes")
    outside.mkdir()
    secret = outside / "secret.obj"
    secret.write_text("# SECRET-4242\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    live, said = live_of(proj, load_asset("debris.json"), "debris.json")
    live.frame()
    cube = proj / "meshes" / "cube.obj"
    cube_bytes = cube.read_bytes()
    cube.unlink()
    os.symlink(secret, cube)  # replaced, while the preview runs, by a link to outside
    live.events.put((time.perf_counter(), _norm(cube), None))
    live.frame()
    rejected = [s for s in said if s.startswith("reload rejected:")]
    assert rejected and "renderers[0].mesh: 'meshes/cube.obj' is outside the graph's " \
        "folder" in rejected[0]
    assert any("not re-sent; the viewer keeps its last good copy" in s for s in said)
    live.rec.refresh_assets()  # even asked to send it again (a new viewer), it refuses
    live.frame()
    live.rec.close()
    from rrd import chunks_of

    blobs = [b for c in chunks_of(tmp_path / "proj" / "live.rrd")
             if "Asset3D:blob" in c.to_record_batch().schema.names
             for b in c.to_record_batch().column("Asset3D:blob").to_pylist()]
    assert blobs and all(bytes(np.asarray(b[0] if isinstance(b[0], list) else b,
                                          np.uint8)) == cube_bytes for b in blobs)


@pytest.mark.parametrize("how", ["recompiled in place", "rebuilt"])
def test_structural_reloads_do_not_grow_memory(tmp_path, how):
    """Taichi frees fields and kernels only with its program. An edit of stage kernels
    compiles them into the running program, and an edit back takes them again; any other
    structural reload rebuilds in a fresh program (it grew ~25 MB per reload when
    rebinding in place)."""
    g = system({"emitter_update": [{"module": "spawn_burst_instantaneous", "count": 500}],
                "particle_spawn": [{"module": "initialize_particle", "lifetime": 100.0},
                                   {"module": "box_location", "size": [10.0, 10.0, 10.0]}],
                "particle_update": [{"module": "drag", "drag": {"expr": "0.5"}},
                                    {"module": "solve_forces_and_velocity"}]})
    g["emitters"][0]["capacity"] = 20_000
    live, said = live_of(tmp_path, g)
    live.frame()

    def rss_mb() -> float:
        return int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20

    after = []
    # 20 reloads: the leak this guards against (25 MB each) would pass 10% after two;
    # two structures in turn, so that after the first two the kernels load from the cache
    for k in range(20):
        if how == "rebuilt":
            g["emitters"][0]["substeps"] = 1 + (k + 1) % 2  # (a capacity edit is in place)
        else:
            g["emitters"][0]["particle_update"][0]["drag"] = {"expr": f"0.5 + {k % 2}.0 * 0.001"}
        save(live, g)
        assert live.frame()
        assert live.reloads[-1]["kind"] == "structural"
        assert bool(live.reloads[-1]["recompiled"]) == (how != "rebuilt")
        after.append(rss_mb())
    assert after[-1] < after[0] * 1.10, after
    live.rec.close()
