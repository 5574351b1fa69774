"""`takifx preview`: run a graph in real time and re-load it on every save.

A watchfiles thread watches the graph's folder (editors save atomically: write a temp
file, rename it over the graph, which arrives as an *added* event, so the folder is
watched and events are filtered by name). The simulation thread polls for a change
between frames:
- values only (inputs, user parameters): written in place, no recompile, particles kept;
- a structural change: the emitter is rebound (recompiled) and restarted;
- an invalid save (bad JSON, a GraphError): its problems go to /<system>/log and the
  terminal, and the last good graph keeps running.
Each reload reports how long it took from the event to the first frame with it.
"""

from __future__ import annotations

import queue
import threading
import time
from pathlib import Path
from typing import Callable

from takifx.graph import GraphError, compile_file


def watch(path: Path, events: "queue.Queue[float]", stop: threading.Event) -> threading.Thread:
    """Put time.perf_counter() on `events` for every change of `path`."""
    import watchfiles

    target = path.resolve()

    def run() -> None:
        for changes in watchfiles.watch(target.parent, stop_event=stop, debounce=30, step=10,
                                        rust_timeout=200, yield_on_timeout=True):
            if any(Path(p).resolve() == target for _, p in changes):
                events.put(time.perf_counter())

    t = threading.Thread(target=run, name="takifx-watch", daemon=True)
    t.start()
    return t


class Live:
    """The preview loop: a Simulation, a Recorder, and the reload logic."""

    def __init__(self, path: Path, sim, recorder, say: Callable[[str], None] = print,
                 allow_outside: bool = False):
        self.path, self.sim, self.rec, self.say = Path(path), sim, recorder, say
        self.allow_outside = allow_outside
        self.events: queue.Queue[float] = queue.Queue()
        self.stop = threading.Event()
        self.reloads: list[dict] = []
        self._pending: tuple[float, dict] | None = None

    def _note(self, text: str, level: str = "INFO") -> None:
        self.say(text)
        self.rec.log_text(text, level)

    def poll(self) -> None:
        """Apply the latest change of the graph, if any (several saves: the last one)."""
        seen = None
        while True:
            try:
                seen = self.events.get_nowait()
            except queue.Empty:
                break
        if seen is None:
            return
        try:
            plan = compile_file(self.path, allow_outside_paths=self.allow_outside)
        except GraphError as e:
            for p in e.problems:
                self._note(f"reload rejected: {p}", "ERROR")
            self._note(f"reload: {len(e.problems)} problem(s); the last good graph keeps "
                       "running", "WARN")
            return
        result = self.sim.reload(plan)
        self._pending = (seen, result)

    def frame(self) -> None:
        self.poll()
        self.sim.step()
        self.rec.log_frame()
        if self._pending is not None:
            seen, result = self._pending
            self._pending = None
            result["latency_ms"] = (time.perf_counter() - seen) * 1e3
            result["builds"] = self.sim.builds
            self.reloads.append(result)
            if result["kind"] == "values":
                what = "values applied in place (no recompile, particles kept)"
            else:
                what = f"structural change: recompiled and restarted {', '.join(result['restarted'])}"
            self._note(f"reload: {what}; {result['ms']:.1f} ms to apply, first frame "
                       f"{result['latency_ms']:.1f} ms after the save was seen "
                       f"(emitter builds so far: {result['builds']})")

    def _sleep_or_wake(self, seconds: float) -> None:
        """Pace to real time, but a save ends the wait: its frame comes at once."""
        try:
            seen = self.events.get(timeout=seconds)
        except queue.Empty:
            return
        self.events.put(seen)

    def run(self, frames: int | None = None, realtime: bool = True) -> None:
        watcher = watch(self.path, self.events, self.stop)
        dt = self.sim.dt
        start = time.perf_counter()
        n = 0
        try:
            while frames is None or n < frames:
                self.frame()
                n += 1
                if n == 1:
                    self.say(f"preview: running {self.path} (edit and save it; Ctrl-C stops)")
                if realtime:
                    late = start + n * dt - time.perf_counter()
                    if late > 0:
                        self._sleep_or_wake(late)
                    elif late < -0.25:  # too slow for real time: do not try to catch up
                        start = time.perf_counter() - n * dt
        except KeyboardInterrupt:
            pass
        finally:
            self.stop.set()
            watcher.join(timeout=2)
