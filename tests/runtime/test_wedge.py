"""Wedges (runtime/wedge.py): axes and paths parsed, variants patched into the graph, and
the real thing on Ray: a two-node cluster on 127.0.0.1 started here (`ray start`), a
wedge run by the `takifx wedge` command on it, its variants compared bitwise with single
runs of their graphs, a failing and an unstable variant, resume; a local Ray instance
(the default) with a worker killed twice and Ctrl-C."""

import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import kernel_cache
from rrd import last_positions

from takifx.runtime.wedge import Axis, WedgeError, parse_axis, parse_path, parse_seeds, parse_values, variants

ROOT = Path(__file__).resolve().parents[2]
BASIC = ROOT / "assets" / "pbd_basic.json"
TAKIFX = str(Path(sys.executable).with_name("takifx"))
ENV = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", PYTHONUNBUFFERED="1")
FRICTION = "emitters.Spheres.simulation_stages[Particle Collisions].modules[0].static_friction"


# ---- axes, paths, variants (no Ray) -------------------------------------------------
def test_values_ranges_and_seeds():
    assert parse_values("100,200,400") == [100, 200, 400]
    assert parse_values("0:1:5") == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert parse_values("1000:4000:4") == [1000, 2000, 3000, 4000]  # integers stay integers
    assert parse_values("0:1:2,7") == [0.0, 1.0, 7]
    assert parse_values("[0,0,-980],[0,0,-490]") == [[0, 0, -980], [0, 0, -490]]
    assert parse_values("true,false,sphere") == [True, False, "sphere"]
    assert parse_seeds("1-4,10") == [1, 2, 3, 4, 10]
    axis = parse_axis("User.A = 1,2")
    assert (axis.path, axis.values) == ("User.A", [1, 2])
    for bad in ("1,,2", "0:1:0"):
        with pytest.raises(WedgeError):
            parse_values(bad)
    with pytest.raises(WedgeError, match="backwards"):
        parse_seeds("8-1")
    with pytest.raises(WedgeError, match="PATH=VALUES"):
        parse_axis("User.A")


def test_paths_name_places_and_say_what_is_wrong():
    assert parse_path(FRICTION) == ["emitters", "Spheres", "simulation_stages",
                                    "Particle Collisions", "modules", 0, "static_friction"]
    assert parse_path('emitters[0]["a.b"].x') == ["emitters", 0, "a.b", "x"]
    data = json.loads(BASIC.read_text())
    vs = variants(data, [Axis("User.AttractionStrength", [100, 200]), Axis(FRICTION, [0, 0.5]),
                         Axis("emitters.Spheres.particle_update.point_attraction_force.radius",
                              [500])], [3, 4], 30)
    assert len(vs) == 8 and [v.seed for v in vs[:2]] == [3, 4]  # product, seeds fastest
    v = vs[-1]
    assert v.data["user"]["AttractionStrength"] == 200 and v.data["seed"] == 4
    em = v.data["emitters"][0]
    assert em["simulation_stages"][1]["modules"][0]["static_friction"] == 0.5
    assert em["particle_update"][1]["radius"] == 500
    assert data["user"]["AttractionStrength"] == 400.0  # the graph itself is untouched
    zipped = variants(data, [Axis("User.AttractionStrength", [1, 2]), Axis("frames", [10, 20])],
                      None, 30, zip_axes=True)
    assert [(v.params["User.AttractionStrength"], v.frames, v.seed) for v in zipped] == \
        [(1, 10, 1), (2, 20, 1)]
    seeded = variants(data, [Axis("seed", [5, 6]), Axis("User.AttractionStrength", [1, 2])],
                      None, 30, zip_axes=True)  # the seed as an axis, zipped
    assert [(v.seed, v.data["seed"], v.data["user"]["AttractionStrength"]) for v in seeded] == \
        [(5, 5, 1), (6, 6, 2)]
    with pytest.raises(WedgeError) as e:
        variants(data, [Axis("User.AtractionStrength", [1]), Axis("emitters.Sphres.capacity", [1]),
                        Axis("emitters[3].capacity", [1]), Axis("frames", [-1]),
                        Axis("User.AttractionStrength", [1, 2]), Axis("fixed_dt", [1, 2, 3]),
                        Axis("seed", [1])], [1, 2], 30, zip_axes=True)
    text = "\n".join(e.value.problems)
    assert "did you mean 'User.AttractionStrength'?" in text
    assert "no element named 'Sphres'; did you mean 'Spheres'?" in text
    assert "emitters has 1 element(s); [3] is not one" in text
    assert "frame counts are integers" in text and "--zip: the axes have different lengths" in text
    assert "give the seeds one way" in text
    assert len(e.value.problems) == 6  # every problem at once


# ---- Ray ------------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ray_start(args: list[str], cache: Path, token: Path) -> subprocess.Popen:
    """A Ray node with its own Taichi kernel cache, as a machine of its own has (and no
    other process locks it while its workers write it), and the cluster's token (Ray
    2.61 starts clusters with token authentication: every node and client needs it)."""
    env = dict(ENV, TI_OFFLINE_CACHE_FILE_PATH=str(cache), RAY_AUTH_TOKEN_PATH=str(token))
    p = subprocess.Popen(["ray", "start", "--node-ip-address", "127.0.0.1", "--num-cpus", "1",
                          "--disable-usage-stats", "--block", *args], env=env, text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
                         executable=str(Path(sys.executable).with_name("ray")))
    seen = []
    for line in p.stdout:
        seen.append(line)
        if "Ray runtime started" in line:
            return p
    raise RuntimeError("ray start failed:\n" + "".join(seen))


@pytest.fixture
def cluster(tmp_path):
    """A head node and a worker node (one CPU each) on 127.0.0.1, as `ray start` makes
    them on two machines."""
    port = _free_port()
    token = tmp_path / "ray_token"  # as `ray get-auth-token --generate` writes one
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    nodes = [_ray_start(["--head", "--port", str(port), "--include-dashboard", "false"],
                        kernel_cache(tmp_path / "head-cache"), token)]
    try:
        nodes.append(_ray_start(["--address", f"127.0.0.1:{port}"],
                                kernel_cache(tmp_path / "worker-cache"), token))
        yield f"127.0.0.1:{port}", token
    finally:
        for p in reversed(nodes):
            p.send_signal(signal.SIGTERM)
            p.wait(60)


def _wedge(*args, token: Path | None = None, **kw):
    env = ENV if token is None else dict(ENV, RAY_AUTH_TOKEN_PATH=str(token))
    return subprocess.run([TAKIFX, "wedge", *map(str, args)], env=env, capture_output=True,
                          text=True, timeout=300, **kw)


def test_a_wedge_on_a_cluster_equals_single_runs_and_resumes(cluster, tmp_path, monkeypatch):
    import pyarrow.parquet as pq
    from PIL import Image

    from takifx import Simulation

    out = tmp_path / "w"
    address, token = cluster
    args = [BASIC, "--set", "User.AttractionStrength=100,400,3e38", "--set", f"{FRICTION}=0.5,-1",
            "--seeds", "1-2", "--frames", 25, "--out", out, "--ray", address, "--usd"]
    r = _wedge(*args, token=token)
    assert r.returncode == 1, r.stderr  # some variants failed: the others ran
    assert "12 variant(s): 4 ok, 2 unstable (NaN), 6 failed" in r.stdout, r.stdout + r.stderr
    t = pq.read_table(out / "wedge.parquet").to_pylist()
    assert [row["variant"] for row in t] == list(range(12))
    status = {(row["User.AttractionStrength"], row[FRICTION], row["seed"]): row for row in t}
    for (strength, friction, _), row in status.items():
        if friction == -1:  # out of range: its graph's problem, with its place
            assert row["status"] == "failed" and "static_friction: must be >= 0, got -1" in row["error"]
            assert row["folder"] is None
        elif strength == 3e38:  # blew up: ran to the end, NaN particles removed and counted
            assert row["status"] == "unstable" and "nan_count" in row["error"]
            assert row["Spheres.nan_count.total"] == 10
        else:
            assert row["status"] == "ok" and row["error"] is None and row["Spheres.alive"] == 10
    ok = [row for row in t if row["status"] == "ok"]
    assert len({row["ray_node"] for row in ok + [r for r in t if r["status"] == "unstable"]}) == 2
    # each variant's particles are bitwise those of its graph.json run alone (2 threads here,
    # 1 in the tasks; the tasks after a worker's first reuse its Simulation)
    ran = ok + [r for r in t if r["status"] == "unstable"]  # the same kernels: a worker
    for worker in {(r["ray_node"], r["pid"]) for r in ran}:  # compiles them at most once
        mine = [(r["variant"], r["compiled"], r["compile_s"], r["compile_cpu_s"]) for r in ran
                if (r["ray_node"], r["pid"]) == worker]
        assert sum(c for _, c, _, _ in mine) <= 1, mine
    assert any(not r["compiled"] for r in ran)  # 6 variants on 2 one-CPU workers
    for row in ok:
        d = out / row["folder"]
        sim = Simulation.from_file(d / "graph.json", cpu_threads=2)
        sim.step(25)
        saved = np.load(d / "particles.npz")
        for attr, a in sim.particles("Spheres").items():
            assert np.array_equal(saved[f"Spheres/{attr}"], a), (row["label"], attr)
    # and its recording is the one `takifx run` writes
    d = out / ok[-1]["folder"]
    rrd = tmp_path / "alone.rrd"
    run = subprocess.run([TAKIFX, "run", d / "graph.json", "--frames", "25", "--rrd", rrd],
                         env=ENV, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    f1, p1 = last_positions(d / "recording.rrd", "/pbd_basic/Spheres/particles")
    f2, p2 = last_positions(rrd, "/pbd_basic/Spheres/particles")
    assert f1 == f2 == 25 and np.array_equal(p1, p2)
    from pxr import Usd

    stage = Usd.Stage.Open(str(d / "recording.usdc"))
    assert stage.GetEndTimeCode() == 25 and stage.GetPrimAtPath("/pbd_basic/Spheres")
    csv = (out / "wedge.csv").read_text().splitlines()
    assert len(csv) == 13 and csv[0].startswith("variant,key,status,label,User.AttractionStrength")
    with Image.open(out / "contact_sheet.png") as im:
        assert im.size[0] >= 4 * 200 and im.size[1] >= 3 * 200  # 12 thumbnails, 4 x 3
    # resume: the same command skips every variant that ran to its end
    before = {p: p.read_bytes() for p in out.glob("v*/result.json")}
    again = _wedge(*args, token=token)
    assert again.returncode == 1 and "4 ok (6 done before), 2 unstable" in again.stdout, again.stdout
    assert again.stderr.count("(done before)") == 6
    assert {p: p.read_bytes() for p in out.glob("v*/result.json")} == before  # none ran again
    assert pq.read_table(out / "wedge.parquet").num_rows == 12
    # the Python API is the same wedge: its keys find the command's variants
    import takifx

    monkeypatch.setenv("RAY_AUTH_TOKEN_PATH", str(token))
    table = takifx.wedge(BASIC, ["User.AttractionStrength=100,400,3e38", f"{FRICTION}=0.5,-1"],
                         seeds="1-2", frames=25, out=out, address=address, usd=True, sheet=False)
    assert table.column("resumed").to_pylist().count(True) == 6
    assert table.column("status").to_pylist() == [row["status"] for row in t]


def _wait_for(cond, timeout=120.0, what=""):
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout:
        v = cond()
        if v:
            return v
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def _task_pids() -> set[int]:
    ps = subprocess.run(["ps", "-eo", "pid,args"], capture_output=True, text=True).stdout
    return {int(line.split()[0]) for line in ps.splitlines() if "ray::run_variant" in line}


def test_a_killed_worker_fails_its_variant_and_ctrl_c_keeps_the_finished(tmp_path):
    """On the default local Ray: the worker of a long variant is killed (and its
    retries too): that variant fails with Ray's error, the others go on; then Ctrl-C
    cancels what is left, exits 130 and leaves the table and the finished variants."""
    import pyarrow.parquet as pq

    out = tmp_path / "w"
    log = tmp_path / "log"
    # its own kernel cache: a worker killed while it holds the cache's lock leaves the lock
    # file behind, and every later process on that cache would fail to write it
    env = dict(ENV, TI_OFFLINE_CACHE_FILE_PATH=str(kernel_cache(tmp_path / "kernels")))
    with open(log, "w") as err:
        p = subprocess.Popen([TAKIFX, "wedge", str(BASIC), "--set", "frames=20,1000000,1000000",
                              "--out", str(out), "--no-sheet"], env=env, stderr=err,
                             stdout=subprocess.PIPE, text=True)
        try:
            _wait_for(lambda: "[1/3] variant 0 ok" in log.read_text(), what="the short variant")
            first = _wait_for(lambda: _task_pids() if len(_task_pids()) == 2 else None,
                              what="two long tasks")
            victim = min(first)
            os.kill(victim, signal.SIGKILL)
            other = first - {victim}  # the other long variant's worker: left alone

            def kill_retries():
                """Kill whatever runs the victim's variant again until Ray gives it up (a
                worker killed while it starts, as on a loaded machine, may not count as
                the retry: its task is simply started once more)."""
                if "[2/3]" in log.read_text():
                    return True
                for pid in _task_pids() - other:
                    try:
                        os.kill(pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass
                return False
            _wait_for(kill_retries, what="the failed variant")
            p.send_signal(signal.SIGINT)
            p.wait(60)
        finally:
            if p.poll() is None:
                p.kill()
    text = log.read_text()
    assert p.returncode == 130, text
    assert "WorkerCrashedError" in text and "interrupted (SIGINT)" in text
    rows = pq.read_table(out / "wedge.parquet").to_pylist()
    assert [r["status"] for r in rows][0] == "ok"
    assert sorted(r["status"] for r in rows[1:]) == ["cancelled", "failed"]
    assert (out / rows[0]["folder"] / "recording.rrd").stat().st_size > 0
    _wait_for(lambda: not _task_pids(), timeout=30, what="Ray's workers to go")
