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


def watch(paths: "Callable[[], set[Path]]", events: "queue.Queue[tuple[float, Path]]",
          stop: threading.Event) -> threading.Thread:
    """Put (time.perf_counter(), path) on `events` for every change of one of `paths()`
    (resolved paths; the folders watched are those of the paths at start)."""
    import watchfiles

    folders = sorted({p.parent for p in paths()})

    def run() -> None:
        for changes in watchfiles.watch(*folders, stop_event=stop, debounce=30, step=10,
                                        rust_timeout=200, yield_on_timeout=True):
            now, wanted = time.perf_counter(), paths()
            for changed in {Path(p).resolve() for _, p in changes} & wanted:
                events.put((now, changed))

    t = threading.Thread(target=run, name="takifx-watch", daemon=True)
    t.start()
    return t


def referenced_files(plan) -> set[Path]:
    """Files a plan's renderers read (meshes), resolved against the graph's folder."""
    base = Path(plan.source).resolve().parent if plan.source else Path.cwd()
    return {(base / rel).resolve() for em in plan.emitters for r in em.spec.renderers
            for _, rel in r.files()}


class Live:
    """The preview loop: a Simulation, a Recorder, and the reload logic."""

    def __init__(self, path: Path, sim, recorder, say: Callable[[str], None] = print,
                 allow_outside: bool = False):
        self.path, self.sim, self.rec, self.say = Path(path), sim, recorder, say
        self.allow_outside = allow_outside
        self.events: queue.Queue[tuple[float, Path]] = queue.Queue()
        self.stop = threading.Event()
        self.reloads: list[dict] = []
        self._pending: tuple[float, dict] | None = None

    def _note(self, text: str, level: str = "INFO") -> None:
        self.say(text)
        self.rec.log_text(text, level)

    def poll(self) -> None:
        """Apply the latest change of the graph, if any (several saves: the last one)."""
        seen, graph_changed, target = None, False, self.path.resolve()
        while True:
            try:
                seen, changed = self.events.get_nowait()
            except queue.Empty:
                break
            if changed == target:
                graph_changed = True
            else:
                self.rec.refresh_assets()
                self._note(f"reload: {changed.name} changed; re-sent to the viewer")
        if not graph_changed:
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
        watcher = watch(lambda: {self.path.resolve()} | referenced_files(self.sim.plan),
                        self.events, self.stop)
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
