"""A real signal to a real `takifx run` / `preview` while one long kernel runs: the
process ends within the watchdog's grace (runtime/watchdog.py), says why in one line, and
the frames written before stay readable; a slow frame gets a progress line."""

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from rrd import last_positions

ASSETS = Path(__file__).resolve().parents[2] / "assets"


def pile(tmp_path: Path) -> Path:
    """pbd_basic with 16,000 spheres born at one point in frame 3: each PBD iteration is
    one kernel of ~10^8 pair tests (seconds on one core), and frames 1-2 are quick."""
    g = json.loads((ASSETS / "pbd_basic.json").read_text())
    e = g["emitters"][0]
    e["capacity"] = 16_000
    e["emitter_update"][0].update(count=16_000, spawn_time=0.04)
    e["particle_spawn"][2]["radius"] = 0.01
    path = tmp_path / "pile.json"
    path.write_text(json.dumps(g))
    return path


def signal_when(args: list[str], marker: str, sig: int) -> tuple[str, float, int]:
    """Start the CLI, send `sig` once a line holds `marker`; (output, seconds from the
    signal to the exit, return code)."""
    proc = subprocess.Popen([sys.executable, "-m", "takifx.runtime.cli", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(ln) for ln in proc.stdout] + [lines.put(None)],
                     daemon=True).start()
    seen = []
    try:
        while True:
            line = lines.get(timeout=240)
            if line is None:
                pytest.fail("it ended before the marker:\n" + "".join(seen))
            seen.append(line)
            if marker in line:
                break
        t0 = time.perf_counter()
        proc.send_signal(sig)
        proc.wait(timeout=60)
        took = time.perf_counter() - t0
        while (line := lines.get(timeout=10)) is not None:
            seen.append(line)
    finally:
        proc.kill()
    return "".join(seen), took, proc.returncode


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_a_long_kernel_ends_the_run(tmp_path, sig):
    rrd = tmp_path / "pile.rrd"
    text, took, rc = signal_when(["run", str(pile(tmp_path)), "--frames", "4", "--rrd", str(rrd)],
                                 "takifx: frame 3 has run 5 s", sig)
    assert rc == -signal.SIGKILL, (took, text)  # the watchdog's, not the frame's end
    assert "Traceback" not in text
    name = signal.Signals(sig).name
    assert (f"takifx: {name}: the process did not answer within 1.5 s (a kernel was running "
            f"in frame 3); ended it. Files keep the frames written before.") in text, text
    frame, _ = last_positions(rrd, "/pbd_basic/Spheres/particles")
    assert frame == 2  # frames 1-2 were streamed before


def test_a_signal_during_a_long_kernel_ends_the_preview(tmp_path):
    rrd = tmp_path / "pile.rrd"
    text, took, rc = signal_when(["preview", str(pile(tmp_path)), "--frames", "4", "--rrd",
                                  str(rrd), "--no-realtime"], "takifx: frame 3 has run 5 s",
                                 signal.SIGTERM)
    # in a kernel the watchdog ends it; between two (preview answers at once) the handler
    assert "Traceback" not in text, text
    assert (rc == -signal.SIGKILL and "takifx: SIGTERM: the process did not answer" in text
            or rc == 143 and "preview stopped (SIGTERM)" in text), (took, rc, text)


def test_a_signal_between_kernels_still_ends_cleanly(tmp_path):
    """The watchdog stands down when the handler runs: a quick frame ends the run at its
    boundary with the usual line and code (tests/runtime/test_recording.py has the rest)."""
    rrd = tmp_path / "b.rrd"
    text, took, rc = signal_when(["run", str(ASSETS / "pbd_basic.json"), "--frames", "100000",
                                  "--rrd", str(rrd)], "frame 1/100000: compiled", signal.SIGTERM)
    assert rc == 143, (took, text)
    assert "did not answer" not in text and "interrupted (SIGTERM) after frame" in text
