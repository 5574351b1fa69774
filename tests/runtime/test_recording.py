"""The .rrd a run writes, read back with Rerun's own reader (rerun.chunk.RrdReader)."""

import subprocess
import sys

import numpy as np
import pytest
from conftest import ASSETS, load_asset
from rrd import entities, last_positions

import takifx
from takifx.runtime.recorder import Recorder


def test_recording_last_frame_equals_sim_particles(tmp_path):
    out = tmp_path / "rec.rrd"
    sim = takifx.Simulation.from_file(ASSETS / "fountain.json")
    rec = Recorder(sim, rrd=out)
    for _ in range(90):
        sim.step()
        rec.log_frame()
    rec.close()
    frame, pos = last_positions(out, "/fountain/Drops/particles")
    assert frame == 90
    assert np.array_equal(pos, sim.particles("Drops")["Position"])
    ents = entities(out)
    assert {"/fountain/graph", "/fountain/stats/Drops/alive", "/fountain/stats/Drops/nan_count",
            "/fountain/stats/Drops/spawn_dropped"} <= ents
    # module and grid stats come from what declares them: the fountain has no PBD, no grid
    assert not any(e.endswith(("/contacts", "/grid_overflow")) for e in ents)


def test_cli_run_writes_rrd_and_says_how_to_open_it(tmp_path):
    out = tmp_path / "basic.rrd"
    r = subprocess.run([sys.executable, "-m", "takifx.runtime.cli", "run",
                        str(ASSETS / "pbd_basic.json"), "--frames", "30", "--rrd", str(out)],
                       capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert f"rerun {out}" in r.stdout
    frame, pos = last_positions(out, "/pbd_basic/Spheres/particles")
    assert frame == 30 and pos.shape == (10, 3)
    sim = takifx.Simulation.from_file(ASSETS / "pbd_basic.json")
    sim.step(30)
    assert np.array_equal(pos, sim.particles("Spheres")["Position"])
    assert "/pbd_basic/log" in entities(out)


def test_cli_run_without_flags_writes_name_rrd(tmp_path):
    r = subprocess.run([sys.executable, "-m", "takifx.runtime.cli", "run",
                        str(ASSETS / "pbd_basic.json"), "--frames", "3"],
                       capture_output=True, text=True, cwd=tmp_path,
                       env={**__import__("os").environ, "DISPLAY": ""})
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "pbd_basic.rrd").exists()
    assert "pbd_basic.rrd" in r.stdout


def test_cli_arch_gpu_falls_back_to_cpu_with_one_warning(tmp_path):
    r = subprocess.run([sys.executable, "-m", "takifx.runtime.cli", "run",
                        str(ASSETS / "pbd_basic.json"), "--frames", "2", "--arch", "gpu",
                        "--rrd", str(tmp_path / "g.rrd")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    if "arch x64" in r.stdout or "arch arm64" in r.stdout:  # no GPU here
        assert r.stderr.count("takifx: no GPU backend (CUDA, Vulkan, Metal) is available") == 1
    else:  # a GPU backend ran (lavapipe where .ci/run installed it): a software one is named once
        software = any(n in r.stderr for n in ("llvmpipe", "lavapipe", "SwiftShader"))
        assert r.stderr.count("slower than --arch cpu") == (1 if software else 0), r.stderr


def test_blueprint_and_dataflow_graph_are_recorded(tmp_path):
    from rerun.chunk import RrdReader

    from takifx.runtime.recorder import graph_of

    out = tmp_path / "bp.rrd"
    sim = takifx.Simulation.from_file(ASSETS / "pbd_basic.json")
    rec = Recorder(sim, rrd=out)
    sim.step()
    rec.log_frame()
    rec.close()
    assert {s.kind for s in RrdReader(str(out)).blueprints()} == {"blueprint"}
    ids, labels, edges, pos = graph_of(sim.plan)
    # laid out: no two nodes within a row's height of each other (they piled up before)
    p = np.array(pos)
    d = np.hypot(*(p[:, None, :] - p[None, :, :]).transpose(2, 0, 1))
    assert len(pos) == len(ids) and d[~np.eye(len(p), dtype=bool)].min() >= 100.0
    # the stats are grouped by unit for their plots: counts, cm (stage times apart)
    groups = rec._stat_groups()
    assert set(groups) == {"counts", "cm", "counts by source", "cm by source"}
    assert groups["cm"] == ["/pbd_basic/stats/Spheres/max_overlap",
                            "/pbd_basic/stats/Spheres/mean_overlap"]
    assert groups["cm by source"] == [
        f"/pbd_basic/stats/Spheres/Particle\\ Collisions/pbd_particle_collision/{s}"
        for s in ("max_overlap", "mean_overlap")]
    assert "/pbd_basic/stats/Spheres/alive" in groups["counts"]
    assert all("/" not in p.split("/Spheres/")[1] for p in groups["counts"])  # short legends
    # solve_forces_and_velocity writes Previous.Position, which the PBD stage reads
    solve = next(i for i, lab in zip(ids, labels) if "solve_forces_and_velocity" in lab)
    pbd = next(i for i, lab in zip(ids, labels) if "pbd_particle_collision" in lab)
    via = f"{solve}->Particles.Previous.Position"
    assert (solve, via) in edges and (via, pbd) in edges
    assert labels[ids.index(via)] == "Previous.Position"
    # the built-ins that run are in the graph too
    for builtin in ("particle_defaults", "particle_state", "finite_guard", "lifetime_kill"):
        assert any(f"{builtin} (built-in)" in lab for lab in labels), builtin
    nodes = [c for c in __import__("rrd").chunks_of(out) if str(c.entity_path) == "/pbd_basic/graph"]
    assert nodes and all(c.is_static for c in nodes)
    logged = [v for c in nodes if "GraphNodes:positions" in c.to_record_batch().schema.names
              for v in c.to_record_batch().column("GraphNodes:positions").to_pylist()]
    assert np.allclose(np.array(logged[0]), p)


def test_packed_colours_follow_the_srgb_curve_within_one_level():
    """pack_colors' table against the exact IEC 61966-2-1 curve (srgb8) on random and
    dark colours, out-of-range values clipped; alpha linear and exact."""
    from takifx.runtime.recorder import pack_colors, srgb8

    rng = np.random.default_rng(3)
    c = rng.random((50_000, 4)).astype(np.float32)
    c[:5000, :3] *= 0.005  # the linear segment and the knee
    c[-10:] = [[-0.5, 1.5, 0.0031308, 2.0]] * 10
    p = pack_colors(c)
    got = np.stack([(p >> s) & 255 for s in (24, 16, 8, 0)], axis=1).astype(int)
    cc = np.clip(c, 0.0, 1.0)
    exact = srgb8(cc[:, :3]).astype(int)
    assert np.abs(got[:, :3] - exact).max() <= 1
    assert (got[:, :3] != exact).mean() < 0.01
    assert np.array_equal(got[:, 3], (cc[:, 3] * 255.0 + 0.5).astype(np.uint8))
    assert got[-1].tolist() == [0, 255, srgb8(np.float32(0.0031308)), 255]


def test_viewer_colours_are_srgb_and_log_rows_carry_both_timelines(tmp_path):
    from takifx.runtime.recorder import pack_colors

    # linear [0.2, 0.4, 1.0] is sRGB (124, 170, 255); alpha stays linear
    assert hex(pack_colors(np.array([[0.2, 0.4, 1.0, 0.5]]))[0]) == "0x7caaff80"
    out = tmp_path / "t.rrd"
    sim = takifx.Simulation.from_file(ASSETS / "pbd_basic.json")
    rec = Recorder(sim, rrd=out)
    rec.log_text("takifx run … (the command line)")
    for _ in range(2):
        sim.step()
        rec.log_frame()
    rec.close()
    rows = [c.to_record_batch() for c in __import__("rrd").chunks_of(out)
            if str(c.entity_path) == "/pbd_basic/log"]
    assert rows and all({"frame", "sim_time"} <= set(b.schema.names) for b in rows)
    texts = [t for b in rows for t in b.column("TextLog:text").to_pylist()]
    assert any("frame 1 compiled its kernels" in str(t) for t in texts)
    ms = __import__("rrd").by_frame(out, "/pbd_basic/stats/Spheres/ms/particle_update",
                                    "Scalars:scalars")
    assert sorted(ms) == [2]  # frame 1 was the JIT: not plotted as a stage time


def test_usd_bake_matches_the_simulation(tmp_path):
    from pxr import Usd, UsdGeom

    from takifx.runtime.usd import UsdBake

    out = tmp_path / "f.usdc"
    sim = takifx.Simulation.from_file(ASSETS / "fountain.json")
    bake = UsdBake(sim, out)
    seen = {}
    for _ in range(40):
        sim.step()
        bake.log_frame()
        if sim.frame in (20, 40):
            seen[sim.frame] = sim.particles("Drops")
    bake.close()
    stage = Usd.Stage.Open(str(out))
    assert UsdGeom.GetStageMetersPerUnit(stage) == 0.01
    assert stage.GetTimeCodesPerSecond() == 60.0 and stage.GetFramesPerSecond() == 60.0
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1.0, 40.0)
    assert stage.GetDefaultPrim().GetPath() == "/fountain"
    pts = UsdGeom.Points(stage.GetPrimAtPath("/fountain/Drops"))
    color = UsdGeom.PrimvarsAPI(pts).GetPrimvar("displayColor")
    opacity = UsdGeom.PrimvarsAPI(pts).GetPrimvar("displayOpacity")
    assert color.GetInterpolation() == opacity.GetInterpolation() == UsdGeom.Tokens.vertex
    for frame, p in seen.items():
        got = np.array(pts.GetPointsAttr().Get(frame), dtype=np.float32)
        assert got.shape == p["Position"].shape
        assert np.array_equal(got, p["Position"])
        assert list(pts.GetIdsAttr().Get(frame)) == list(p["UniqueID"])
        assert np.allclose(np.array(pts.GetWidthsAttr().Get(frame)), 2 * p["CollisionRadius"])
        assert np.array_equal(np.array(pts.GetVelocitiesAttr().Get(frame), np.float32),
                              p["Velocity"])
        assert np.array_equal(np.array(color.Get(frame), np.float32), p["Color"][:, :3])
        assert np.array_equal(np.array(opacity.Get(frame), np.float32), p["Color"][:, 3])
        lo, hi = np.array(pts.GetExtentAttr().Get(frame))
        r = p["CollisionRadius"][:, None]
        assert np.all(p["Position"] - r >= lo - 1e-3) and np.all(p["Position"] + r <= hi + 1e-3)
    # accelerations: the change of each id's velocity over one frame
    v19 = {i: v for i, v in zip(pts.GetIdsAttr().Get(19), np.array(pts.GetVelocitiesAttr().Get(19)))}
    a20 = np.array(pts.GetAccelerationsAttr().Get(20))
    for i, v, a in zip(pts.GetIdsAttr().Get(20), np.array(pts.GetVelocitiesAttr().Get(20)), a20):
        want = (v - v19[i]) * 60.0 if i in v19 else np.zeros(3)
        assert np.allclose(a, want, rtol=1e-3, atol=1e-2)
    from pxr import UsdValidation

    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    assert validators
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    assert [e.GetMessage() for e in errors] == []


def test_the_usd_layer_is_saved_as_the_bake_goes(tmp_path):
    """Every save_every frames the stage is on disk, valid, without close() (read in
    another process: this one's layer registry would hand back the open layer)."""
    from takifx.runtime.usd import UsdBake

    def on_disk() -> float:
        r = subprocess.run([sys.executable, "-c", "import sys; from pxr import Usd; "
                            "print(Usd.Stage.Open(sys.argv[1]).GetEndTimeCode())", str(out)],
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        return float(r.stdout)

    out = tmp_path / "p.usdc"
    sim = takifx.Simulation.from_file(ASSETS / "fountain.json")
    bake = UsdBake(sim, out, save_every=5)
    for _ in range(7):
        sim.step()
        bake.log_frame()
    assert on_disk() == 5  # the last save: frames 1-5
    bake.close()
    assert on_disk() == 7


def test_frame_rates_are_exact():
    from takifx.runtime.usd import frame_rate

    assert frame_rate(0.016666667) == 60.0 and frame_rate(1 / 24) == 24.0
    assert frame_rate(1001 / 30000) == pytest.approx(30000 / 1001, rel=1e-12)
    assert frame_rate(0.013) == pytest.approx(76.923, rel=1e-4)  # not snapped


def test_an_emitter_without_positions_is_recorded_without_drawing(tmp_path, caplog):
    """Nothing writes Particles.Position: the emitter steps, its stats are recorded, it
    is not drawn, and that is said once (the recorder raised KeyError: 'Position')."""
    from conftest import system

    g = system({"emitter_update": [{"module": "spawn_burst_instantaneous", "count": 5}],
                "particle_spawn": [{"module": "set_parameters",
                                    "values": {"Particles.Heat": 1.0}}]})
    sim = takifx.Simulation.from_dict(g)
    assert "Position" not in sim.particles("E")
    rec = Recorder(sim, rrd=tmp_path / "n.rrd")
    for _ in range(3):
        sim.step()
        rec.log_frame()
    rec.close()
    said = [r.getMessage() for r in caplog.records if "Particles.Position" in r.getMessage()]
    assert said == ["E: nothing writes Particles.Position, so it is not drawn (its stats are "
                    "recorded)"]
    ents = entities(tmp_path / "n.rrd")
    assert f"/{g['name']}/stats/E/alive" in ents
    assert not any(e.startswith(f"/{g['name']}/E/") for e in ents)


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_an_interrupted_run_keeps_every_finished_frame(tmp_path, sig):
    """A real signal to a real `takifx run --rrd --usd`: one line saying where it
    stopped and what it wrote, no traceback, a valid USD stage and .rrd with those frames."""
    import os
    import signal
    import time

    from pxr import Usd

    usd, rrd = tmp_path / "b.usdc", tmp_path / "b.rrd"
    proc = subprocess.Popen([sys.executable, "-m", "takifx.runtime.cli", "run",
                             str(ASSETS / "fountain.json"), "--frames", "100000", "--usd",
                             str(usd), "--rrd", str(rrd)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    lines = []
    try:
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("frame 1/100000: compiled and ran in"):
                break
        time.sleep(1.0)
        proc.send_signal(getattr(signal, sig))
        out, _ = proc.communicate(timeout=60)
    finally:
        proc.kill()
    text = "".join(lines) + out
    assert proc.returncode == (130 if sig == "SIGINT" else 143), text
    assert "Traceback" not in text
    (said,) = [ln for ln in text.splitlines() if ln.startswith("interrupted")]
    done = int(said.split("after frame ")[1].split()[0])
    assert said == (f"interrupted ({sig}) after frame {done} of 100000; wrote {rrd}, {usd} "
                    f"(valid, frames 1-{done})")
    assert done > 10
    stage = Usd.Stage.Open(str(usd))
    assert stage.GetEndTimeCode() == done
    assert stage.GetPrimAtPath("/fountain/Drops").GetAttribute("points").Get(done) is not None
    f, _ = last_positions(rrd, "/fountain/Drops/particles")
    assert f == done


def test_every_sink_gets_every_frame(tmp_path):
    """A file and a viewer at once (`--web --rrd`, `--connect ADDR --rrd`): both hold all
    frames. The viewer is a real Rerun gRPC server saving what it receives."""
    import signal
    import time

    from takifx.runtime.web import _free_port, _listening, rerun_binary

    port = _free_port("127.0.0.1")
    got = tmp_path / "viewer.rrd"
    # SIGINT at its default in the server: a pytest-xdist worker may ignore it, and an
    # ignored signal stays ignored across exec (the server then never saved nor exited)
    srv = subprocess.Popen([rerun_binary(), "--port", str(port), "--save", str(got)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        for _ in range(200):
            if _listening("127.0.0.1", port):
                break
            time.sleep(0.05)
        sim = takifx.Simulation.from_file(ASSETS / "pbd_basic.json")
        rec = Recorder(sim, rrd=tmp_path / "file.rrd", connect=f"rerun+http://127.0.0.1:{port}/proxy")
        for _ in range(20):
            sim.step()
            rec.log_frame()
        rec.close()
        time.sleep(0.5)
    finally:
        srv.send_signal(signal.SIGINT)
        try:
            srv.wait(timeout=60)  # it saves what it got first: slow on a busy machine
        finally:
            srv.kill()
    for path in (tmp_path / "file.rrd", got):
        f, p = last_positions(path, "/pbd_basic/Spheres/particles")
        assert f == 20 and np.array_equal(p, sim.particles("Spheres")["Position"]), path


def test_the_camera_frames_the_grids_or_where_the_particles_went(tmp_path):
    from takifx.runtime.recorder import FRAME_AFTER, view_bounds

    lo, hi = view_bounds(takifx.graph.compile_file(ASSETS / "pbd_basic.json"))
    assert np.allclose(lo, -200) and np.allclose(hi, 200)  # its grid's box
    sim = takifx.Simulation.from_file(ASSETS / "fountain.json")
    lo, hi = view_bounds(sim.plan)  # before any frame: its spawn sphere
    assert np.allclose(lo, [-3, -3, 7]) and np.allclose(hi, [3, 3, 13])
    rec = Recorder(sim, rrd=tmp_path / "f.rrd")
    top = -np.inf
    for _ in range(FRAME_AFTER):
        sim.step()
        rec.log_frame()
        top = max(top, sim.particles("Drops")["Position"][:, 2].max())
    rec.close()
    lo, hi = rec._bounds  # framed where the drops have been, not their spawn sphere
    assert hi[2] == pytest.approx(top, abs=1e-3) and hi[2] > 13 + 50


def test_the_read_back_kernel_packs_colours_as_pack_colors_does():
    """Simulation.particles(packed=) packs RGBA in the read-back kernel with
    pack_colors' table, in the store's cell order gathered back to UniqueID order: every
    channel within one level of pack_colors (f32 rounding at a step's edge), nearly all
    equal; NaN and infinities as pack_colors takes them."""
    from takifx.graph.plan import CELL_ORDER_MIN_CAPACITY
    from takifx.runtime.recorder import pack_colors

    g = load_asset("pbd_10k.json")
    g["emitters"][0]["emitter_update"][0]["count"] = 3000
    g["emitters"][0]["capacity"] = CELL_ORDER_MIN_CAPACITY  # stored in cell order
    sim = takifx.Simulation.from_dict(g)
    sim.step(2)
    n = sim.alive(sim.emitter_names[0])
    rng = np.random.default_rng(3)
    c = rng.uniform(-0.2, 1.2, (n, 4)).astype(np.float32)
    c[:7] = [[np.nan, 0.5, 0.5, 1.0], [np.inf, -np.inf, 0.0, 0.5], [0.0031308, 1.0, 0.0, np.nan],
             [1.0, 1.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0], [0.5, 0.25, 0.125, 0.75],
             [1e-30, 0.9999999, 0.04045, 0.2]]
    name = sim.emitter_names[0]
    sim.set_particles(name, {"Color": c})
    e = sim.emitters[name]
    assert e.plan.cell_order and e.unique_id_order is not None  # the gather is exercised
    p = sim.particles(name, ["Color", "UniqueID"], packed=["Color"])
    linear = sim.particles(name, ["Color"])["Color"]
    assert p["Color"].dtype == np.uint32 and p["Color"].shape == (n,)
    want = pack_colors(linear)
    got_b, want_b = (x.view(np.uint8).reshape(n, 4).astype(int) for x in (p["Color"], want))
    assert np.abs(got_b - want_b).max() <= 1
    assert (p["Color"] == want).mean() > 0.999
    assert (p["Color"][:7] == want[:7]).all()
