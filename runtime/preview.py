"""`takifx preview`: run a graph in real time and re-load it on every save.

A watchfiles thread watches the folders of the graph, of the files it references and of
the parents and module scripts it is built from (a save of one of those is a save of
the graph, rebuilt on it; editors save atomically: write a temp file, rename it over
the graph, which arrives as an *added* event, so folders are watched and events
filtered by name). It reads the graph's bytes at the moment of each save, so every
save is judged, even those that a later one supersedes while a structural edit
compiles. Between frames the simulation thread takes the saves in order:
- each that does not load (bad bytes, bad JSON, a GraphError, any other exception in
  load, check or compile) is reported with its places on the terminal and in
  /<system>/log; the last good graph keeps running;
- the last good one is applied: values only (inputs, user parameters) are written in
  place, no recompile, particles kept; a structural change says "recompiling…", rebinds
  in a fresh Taichi program (nothing of the old one kept, see Simulation.reload) and
  restarts what changed;
- if applying it, or its first frame, fails, the simulation reverts to the graph before
  (Simulation.revert) and the failure is reported like a rejected save;
- if the last good graph's own frame fails, that is reported and the loop waits for the
  next save instead of stepping;
- a referenced file (a mesh) that changes is checked again as at load (symlinks
  resolved, confined to the graph's folder unless allowed) before it is re-sent; a
  refused one is reported and the viewer keeps the copy it has.
Each reload reports how long it took from the event to the first frame with it.
"""

from __future__ import annotations

import os
import queue
import threading
import time
import traceback
from pathlib import Path
from typing import Callable

from takifx.graph import GraphError, compile_bytes
from takifx.graph.check import file_problems
from takifx.graph.load import MAX_FILE_BYTES
from takifx.runtime import watchdog

Event = tuple[float, Path, "bytes | None"]  # (time seen, path, the graph's bytes then)


def _norm(p: str | Path) -> Path:
    """An absolute path with symlinks *not* followed: a watched name stays the name the
    graph uses even when it becomes a link (confinement is checked separately)."""
    return Path(os.path.normpath(os.path.abspath(p)))


def watch(paths: "Callable[[], set[Path]]", events: "queue.Queue[Event]",
          stop: threading.Event, read: "set[Path] | None" = None) -> threading.Thread:
    """Put (time.perf_counter(), path, contents) on `events` for every change of one of
    `paths()` (normalised, see _norm; folders watched: those of the paths at start).
    `contents` is the file's bytes read at once for the paths in `read`, else None."""
    import watchfiles

    folders = sorted({p.parent for p in paths()})
    read = read or set()

    def run() -> None:
        for changes in watchfiles.watch(*folders, stop_event=stop, debounce=30, step=10,
                                        rust_timeout=200, yield_on_timeout=True):
            now, wanted = time.perf_counter(), paths()
            for changed in sorted({_norm(p) for _, p in changes} & wanted):
                events.put((now, changed, _read(changed) if changed in read else None))

    t = threading.Thread(target=run, name="takifx-watch", daemon=True)
    t.start()
    return t


def _read(path: Path) -> bytes | None:
    """The file's bytes, at most one past the graph size limit (compile_bytes refuses
    such a file as validate does, saying its size)."""
    try:
        with open(path, "rb") as f:
            return f.read(MAX_FILE_BYTES + 1)
    except OSError:
        return None  # gone between the event and the read: the next event has it


def referenced_files(plan) -> set[Path]:
    """Files a plan's renderers (meshes) and modules (a vector field) read, by the names
    the graph gives them."""
    base = _norm(plan.source).parent if plan.source else _norm(Path.cwd())
    return {_norm(base / rel) for em in plan.emitters for r in em.spec.renderers
            for _, rel in r.files()} | module_files(plan)


def module_files(plan) -> set[Path]:
    """The files a plan's modules read when it loads (a change reloads the graph)."""
    base = _norm(plan.source).parent if plan.source else _norm(Path.cwd())
    return {_norm(base / rel) for em in plan.emitters
            for call in em.calls() for _, rel in call.module.files()}


def dependencies(plan) -> set[Path]:
    """The parent and module-script files a plan was built from (graph/reuse.py), and
    the files its modules read: a change of one rebuilds the graph."""
    return {_norm(p) for p in plan.dependencies} | module_files(plan)


def describe(e: BaseException) -> str:
    """One line for an unexpected exception: its type, message and where it was raised."""
    text = " ".join(str(e).split())
    if len(text) > 300:
        text = text[:300] + "…"
    tb = traceback.extract_tb(e.__traceback__)
    where = f" ({Path(tb[-1].filename).name}:{tb[-1].lineno})" if tb else ""
    return f"{type(e).__name__}: {text}{where}"


class Live:
    """The preview loop: a Simulation, a Recorder, and the reload logic."""

    def __init__(self, path: Path, sim, recorder, say: Callable[[str], None] = print,
                 allow_outside: bool = False):
        self.path, self.sim, self.rec, self.say = _norm(path), sim, recorder, say
        self.allow_outside = allow_outside
        self.events: queue.Queue[Event] = queue.Queue()
        self.stop = threading.Event()
        self.reloads: list[dict] = []
        self.rejected = 0  # saves reported as rejected (their problems were shown)
        self.halted = False  # the last good graph failed a frame: wait for a save
        self._pending: tuple[float, dict] | None = None

    def _note(self, text: str, level: str = "INFO") -> None:
        self.say(text)
        try:
            self.rec.log_text(text, level)
        except Exception as e:  # a broken sink must not end the preview either
            self.say(f"(could not log to the viewer: {describe(e)})")

    def _reject(self, lines: list[str]) -> None:
        self.rejected += 1
        for line in lines:
            self._note(f"reload rejected: {line}", "ERROR")
        self._note(f"reload: {len(lines)} problem(s); the last good graph keeps running"
                   if not self.halted else f"reload: {len(lines)} problem(s); still waiting "
                   "for a save that runs", "WARN")

    # ---- saves ----------------------------------------------------------------------
    def poll(self) -> None:
        """Judge every save since the last poll, in order; apply the last good one."""
        saves: list[tuple[float, bytes | None]] = []
        assets: list[Path] = []
        while True:
            try:
                seen, changed, raw = self.events.get_nowait()
            except queue.Empty:
                break
            if changed == self.path:
                saves.append((seen, raw if raw is not None else _read(changed)))
            elif changed in dependencies(self.sim.plan):  # a parent or a script: the graph
                saves.append((seen, _read(self.path)))  # as it is now, built on the new one
            elif changed not in assets:
                assets.append(changed)
        if assets:
            self._assets_changed(assets)
        good = None
        for seen, raw in saves:
            plan = self._compile(raw)
            if plan is not None:
                good = (seen, plan)
        if good is not None:
            self._apply(*good)

    def _compile(self, raw: bytes | None):
        if raw is None:  # gone between the save and both reads
            self._reject([f"{self.path}: could not be read"])
            return None
        try:
            return compile_bytes(raw, self.path, allow_outside_paths=self.allow_outside)
        except GraphError as e:
            self._reject([str(p) for p in e.problems])
        except Exception as e:  # a bug of ours or of a plugin: reported, never fatal
            self._reject([f"{self.path}: the graph could not be compiled: {describe(e)}"])
        return None

    def _apply(self, seen: float, plan) -> None:
        try:
            result = self.sim.reload(plan)  # on failure it has reverted itself
        except Exception as e:
            self._reject([f"{self.path}: the new graph could not be built: {describe(e)}"])
            return
        in_place = result.get("recompiled") or {}
        if result["kind"] == "structural" and (not in_place or any(in_place.values())):
            self._note(f"reload: recompiling {', '.join(result['restarted'])}… (frames pause "
                       "until it is done; saves meanwhile are all checked)")
        self._pending = (seen, result)

    def _assets_changed(self, changed: list[Path]) -> None:
        problems = file_problems(self.sim.plan)
        names = ", ".join(p.name for p in changed)
        if problems:
            self._reject([str(p) for p in problems])
            self._note(f"reload: {names} not re-sent; the viewer keeps its last good copy",
                       "WARN")
            return
        self.rec.refresh_assets()
        self._note(f"reload: {names} changed; re-sent to the viewer")

    # ---- frames ---------------------------------------------------------------------
    def frame(self) -> bool:
        """Poll, then step one frame and record it; False if no frame was stepped."""
        self.poll()
        if self.halted and self._pending is None:
            return False
        try:
            watchdog.frame(self.sim.frame + 1)
            self.sim.step()
        except Exception as e:
            self._frame_failed(e)
            return False
        finally:
            watchdog.frame(None)
        self.halted = False
        try:
            self.rec.log_frame()
        except Exception as e:
            self._note(f"recording frame {self.sim.frame} failed: {describe(e)}", "ERROR")
        if self._pending is not None:
            seen, result = self._pending
            self._pending = None
            result["latency_ms"] = (time.perf_counter() - seen) * 1e3
            result["builds"] = self.sim.builds
            self.reloads.append(result)
            if result["kind"] == "values":
                what = "values applied in place (no recompile, particles kept)"
            elif result.get("recompiled"):  # no label: a capacity within the headroom
                stages = "; ".join(f"{name}: {', '.join(labels) or 'no kernel'}"
                                   for name, labels in result["recompiled"].items())
                what = (f"structural change: recompiled in place ({stages}; every other kernel "
                        f"kept) and restarted {', '.join(result['restarted'])}")
            else:
                what = f"structural change: recompiled and restarted {', '.join(result['restarted'])}"
            self._note(f"reload: {what}; {result['ms']:.1f} ms to apply, first frame "
                       f"{result['latency_ms']:.1f} ms after the save was seen "
                       f"(emitter builds so far: {result['builds']})")
        return True

    def _frame_failed(self, e: Exception) -> None:
        if self._pending is not None:
            self._pending = None
            try:
                reverted = self.sim.revert()
            except Exception as again:
                self._note(f"reverting to the last good graph failed too: {describe(again)}",
                           "ERROR")
                self.halted = True
                return
            if reverted:
                self._reject([f"{self.path}: the new graph failed its first frame: "
                              f"{describe(e)}"])
                return
        self.halted = True
        self._note(f"frame {self.sim.frame + 1} failed: {describe(e)}; waiting for a save "
                   "that fixes it", "ERROR")

    def _sleep_or_wake(self, seconds: float) -> None:
        """Pace to real time, but a save ends the wait: its frame comes at once."""
        try:
            seen = self.events.get(timeout=seconds)
        except queue.Empty:
            return
        self.events.put(seen)

    def run(self, frames: int | None = None, realtime: bool = True) -> None:
        watcher = watch(lambda: {self.path} | referenced_files(self.sim.plan)
                        | dependencies(self.sim.plan), self.events, self.stop, read={self.path})
        dt = self.sim.dt
        start = time.perf_counter()
        n = 0
        try:
            while frames is None or n < frames:
                if not self.frame():
                    self._sleep_or_wake(0.1)  # halted or rejected: wait for the next save
                    start = time.perf_counter() - n * dt
                    continue
                n += 1
                if n == 1:
                    self.say(f"preview: running {self.path} (edit and save it; Ctrl-C stops)")
                if realtime:
                    late = start + n * dt - time.perf_counter()
                    if late > 0:
                        self._sleep_or_wake(late)
                    elif late < -0.25:  # too slow for real time: do not try to catch up
                        start = time.perf_counter() - n * dt
        finally:  # Ctrl-C (KeyboardInterrupt) goes on to the caller, which says so
            self.stop.set()
            watcher.join(timeout=2)
