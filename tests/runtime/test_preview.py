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
