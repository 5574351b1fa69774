"""`takifx preview` end to end in a subprocess: atomic saves of a value change, an
invalid file and a structural change while it runs."""

import json
import os
import subprocess
import sys
import time

import numpy as np
from conftest import load_asset
from rrd import by_frame, chunks_of


def save_atomically(path, text):
    tmp = path.with_suffix(".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)  # what editors do: the change arrives as "added"


def colors_by_frame(path, entity):
    return by_frame(path, entity, "Points3D:colors")


def wait_for(proc, needle, lines, timeout=60):
    end = time.time() + timeout
    while time.time() < end:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if needle in line:
            return True
    return False


def test_preview_hot_reload(tmp_path):
    g = load_asset("pbd_basic.json")
    up = g["emitters"][0]["particle_update"]
    up.insert(0, {"module": "set_parameters", "values": {"Particles.Color": [1.0, 0.0, 0.0, 1.0]}})
    graph = tmp_path / "live.json"
    graph.write_text(json.dumps(g, indent=2))
    out = tmp_path / "live.rrd"
    proc = subprocess.Popen([sys.executable, "-m", "takifx.runtime.cli", "preview", str(graph),
                             "--rrd", str(out), "--frames", "420"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "DISPLAY": ""})
    lines: list[str] = []
    try:
        assert wait_for(proc, "preview: running", lines), "".join(lines)
        time.sleep(0.5)
        g["emitters"][0]["particle_update"][0]["values"]["Particles.Color"] = [0.0, 1.0, 0.0, 1.0]
        g["user"]["AttractionStrength"] = 900.0
        save_atomically(graph, json.dumps(g, indent=2))
        assert wait_for(proc, "reload: values applied in place", lines), "".join(lines)
        save_atomically(graph, json.dumps(g, indent=2)[:-40])  # a broken save
        assert wait_for(proc, "the last good graph keeps running", lines), "".join(lines)
        g["emitters"][0]["particle_update"].insert(1, {"module": "drag", "drag": 1.0})
        save_atomically(graph, json.dumps(g, indent=2))
        assert wait_for(proc, "reload: structural change", lines), "".join(lines)
        g["emitters"][0]["capacity"] = 100  # within the preview's headroom (twice 64)
        save_atomically(graph, json.dumps(g, indent=2))
        assert wait_for(proc, "(Spheres: no kernel;", lines), "".join(lines)
        proc.wait(timeout=60)
    finally:
        proc.kill()
        lines += proc.stdout.readlines()
    text = "".join(lines)
    assert proc.returncode == 0, text
    values = next(ln for ln in lines if "values applied in place" in ln)
    assert "emitter builds so far: 1" in values  # no recompile
    assert "malformed JSON" in text and "Traceback" not in text
    structural = next(ln for ln in lines if "structural change" in ln)
    assert "emitter builds so far: 2" in structural
    capacity = next(ln for ln in lines if "(Spheres: no kernel;" in ln)
    assert "recompiling" not in "".join(lines[lines.index(structural) + 1:lines.index(capacity)])
    logged = [t for c in chunks_of(out) if str(c.entity_path) == "/pbd_basic/log"
              for t in c.to_record_batch().column("TextLog:text").to_pylist()]
    assert any("malformed JSON" in str(t) and "live.json:" in str(t) for t in logged)
    assert any("structural change" in str(t) for t in logged)
    colors = colors_by_frame(out, "/pbd_basic/Spheres/particles")
    frames = sorted(colors)
    assert frames[-1] == 420 and frames == list(range(1, 421))  # no frame lost
    red, green = 0xFF0000FF, 0x00FF00FF
    assert set(colors[frames[0]]) == {red}
    assert set(colors[frames[-1]]) == {green}
    switched = next(f for f in frames if set(colors[f]) == {green})
    assert all(set(colors[f]) == {green} for f in frames if f >= switched)
    assert np.isfinite(switched)


def test_a_changed_mesh_is_sent_again(tmp_path):
    import shutil
    import threading

    from conftest import ASSETS

    import takifx
    from takifx.runtime.preview import Live, referenced_files, watch
    from takifx.runtime.recorder import Recorder

    shutil.copytree(ASSETS / "meshes", tmp_path / "meshes")
    graph = tmp_path / "debris.json"
    shutil.copy(ASSETS / "debris.json", graph)
    sim = takifx.Simulation.from_file(graph)
    rec = Recorder(sim, rrd=tmp_path / "d.rrd")
    said = []
    live = Live(graph, sim, rec, say=said.append)
    mesh = (tmp_path / "meshes" / "cube.obj").resolve()
    assert referenced_files(sim.plan) == {mesh}
    live.frame()
    assert rec._meshes
    stop = threading.Event()
    t = watch(lambda: {graph.resolve()} | referenced_files(sim.plan), live.events, stop)
    time.sleep(0.5)
    mesh.write_text(mesh.read_text() + "\n")
    end = time.time() + 10
    while live.events.empty() and time.time() < end:
        time.sleep(0.05)
    stop.set()
    t.join(timeout=2)
    live.poll()
    assert not rec._meshes and any("cube.obj changed" in s for s in said)
    live.frame()
    assert rec._meshes
    rec.close()


def _killing_saves(g: dict) -> list[tuple[str, bytes]]:
    """The saves that each killed a preview (issue #16), as the bytes an editor writes."""
    def with_drag(expr):
        h = json.loads(json.dumps(g))
        h["emitters"][0]["particle_update"].insert(0, {"module": "drag", "drag": {"expr": expr}})
        return json.dumps(h, indent=2).encode()

    text = json.dumps(g, indent=2)
    user_inf = text.replace('"AttractionStrength": 200.0', '"AttractionStrength": Infinity')
    assert user_inf != text
    h = json.loads(text)
    h["emitters"][0]["name"] = "\ud800"
    return [
        ("900 '+' terms", with_drag(" + ".join(["0.001"] * 900))),
        ("a user value Infinity", user_inf.encode()),
        ("an emitter named '\\ud800'", json.dumps(h).encode()),  # ensure_ascii: valid JSON
        ("an invalid UTF-8 byte", text[:200].encode() + b"\xff" + text[200:].encode()),
        ("arrays nested 100,000 deep", text.replace('"user": {', '"deep": ' + "[" * 100_000
                                                    + "]" * 100_000 + ', "user": {').encode()),
        ("2,000 unary minus", with_drag("-" * 2000 + "0.001")),
        ("padded to 17 MiB", (text + " " * (17 << 20)).encode()),  # validate refuses it too
    ]


def test_no_save_kills_a_running_preview(tmp_path):
    """A real `takifx preview` through each save that used to kill it: each is reported,
    the last good graph keeps stepping (a value edit after each is applied), and Ctrl-C
    ends it cleanly with every frame recorded."""
    import signal

    g = load_asset("pbd_basic.json")
    g["user"]["AttractionStrength"] = 200.0
    graph = tmp_path / "live.json"
    graph.write_text(json.dumps(g, indent=2))
    out = tmp_path / "live.rrd"
    proc = subprocess.Popen([sys.executable, "-m", "takifx.runtime.cli", "preview", str(graph),
                             "--rrd", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "DISPLAY": "", "PYTHONUNBUFFERED": "1"})
    lines: list[str] = []
    try:
        assert wait_for(proc, "preview: running", lines), "".join(lines)
        for k, (what, raw) in enumerate(_killing_saves(g)):
            tmp = graph.with_suffix(".tmp")
            tmp.write_bytes(raw)
            os.replace(tmp, graph)
            assert wait_for(proc, "the last good graph keeps running", lines), (what, "".join(lines))
            assert proc.poll() is None, what
            g["user"]["AttractionStrength"] = 300.0 + k  # still alive and stepping?
            save_atomically(graph, json.dumps(g, indent=2))
            assert wait_for(proc, "reload: values applied in place", lines), (what, "".join(lines))
        time.sleep(1.0)  # ~60 more frames
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
    finally:
        proc.kill()
        lines += proc.stdout.readlines()
    text = "".join(lines)
    assert proc.returncode == 130, text
    assert "Traceback" not in text
    (stopped,) = [ln for ln in lines if ln.startswith("preview stopped")]
    assert stopped.startswith("preview stopped (SIGINT) after frame ") and "wrote " in stopped
    rejected = [ln for ln in lines if ln.startswith("reload rejected:")]
    for needle in ("expression of more than 1,024 operations", "AttractionStrength: infinite",
                   "lone UTF-16 surrogate", "not UTF-8: byte 0xff", "JSON nested too deeply",
                   "expression of more than 1,024 operations",
                   "; a graph may be at most 16.0 MiB (16,777,216 bytes)"):
        assert any(needle in ln for ln in rejected), (needle, text)
    frames = sorted(colors_by_frame(out, "/pbd_basic/Spheres/particles"))
    assert frames == list(range(1, frames[-1] + 1)) and frames[-1] > 60  # none lost, still stepping
