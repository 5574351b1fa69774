"""The Python API: Simulation.from_file / from_dict, step, particles, stats.

One frame (DESIGN "Stage order"): engine values; per emitter: spawn scripts decide the
newborn count (clipped to capacity, the rest counted as spawn_dropped), the spawn
kernel runs on the newborn range, particle_update on all, each simulation stage its
`iterations` times, then the end-of-frame kernel (built-ins: finite guard, lifetime
kill) marks what goes and a stable compaction keeps the rest in UniqueID order.

Emitters that share a data interface (a lockstep group, Plan.groups) do each step
together: all spawn, then per substep all run particle_update, then the simulation
stages stage by stage and iteration by iteration (a stage that uses a shared interface
as one kernel for all of them), then all end their frame.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from takifx.graph import Plan, compile_data, compile_file
from takifx.graph.load import Locator
from takifx.graph.plan import changed_kernels, foreign_reads, same_kernels
from takifx.modules._rng import fnv1a32, np_uniform
from takifx.modules.api import BOOL, FLOAT32_MAX, INT, WIDTH, default_of
from takifx.modules.emitter_motion import EmitterMotion

from . import backend
from .bind import (CompiledEmitter, CompiledGroup, SystemFields, attribute_set, param_block,
                   user_floats)
from .emitters import Emitters

log = logging.getLogger("takifx")

LOSSES = {  # the runtime's own; modules and data interfaces declare theirs (Stat.loss)
    "spawn_dropped": "spawns beyond capacity {capacity} were dropped",
}


class _HostCtx:
    """What an emitter script (spawn count) sees on the host: its time (the loop's age
    after an emitter_state), the emitter's age, and the seconds to spawn for."""

    def __init__(self, graph, t: float, dt: float, age: float | None = None,
                 path: tuple | None = None, share: float = 1.0):
        self.graph, self.time, self.dt = graph, t, dt
        self.age = t if age is None else age
        self.path = path  # the emitter's position at the frame's start and end, or None
        self.share = share  # of the frame this piece is (an emitter_state cuts frames)

    def host(self, dyn) -> Any:
        return dyn.host_value(self.graph.user, self)


# A store in cell order is put back in its grid's order every this many frames (and in
# any frame with removals): the permutation costs about 10% of a 1M PBD frame and the
# order decays slowly (docs/benchmarks.md).
REORDER_EVERY = 4
# Kernels a structural reload may compile into the running program (Simulation.
# _recompile) before the next one rebuilds in a fresh program: Taichi frees a compiled
# kernel only with its program, so this bounds what live edits hold (~0.5-1 MB each).
RECOMPILE_LIMIT = 16


class _EmitterRun:
    def __init__(self, bound: CompiledEmitter, t0: float = 0.0):
        self.b = bound
        self._start(t0)

    def restart(self, t0: float) -> None:
        """No particles, from simulation time t0 on, its stats at zero: as it starts when
        newly bound."""
        self._start(t0)  # (no particles: the spawn kernel clears a newborn's dead flag)
        self.b.f.alive[None] = 0
        for _, _, f in self.b.f.stat_fields.values():  # counters over frames (flux) too
            f[None] = 0

    def _start(self, t0: float) -> None:
        self.t0 = t0  # simulation time at which this emitter (re)started
        self.n = 0
        self.next_id = 0
        self.carry = [0.0] * len(self.b.plan.spawn_scripts)
        self.frame_stats: dict[str, Any] = {}
        self.ms: dict[str, float] = {}  # this frame's stage times so far
        self.born = self.dropped = 0  # this frame's spawns
        self.killed = 0  # removed by emitter_state's "kill" this frame
        # Simulation._id_order's (UniqueID order, and each store place's rank in it), kept
        # until the store changes
        self.id_order: tuple[np.ndarray, np.ndarray] | None = None


def read_by_others(plan: Plan, name: str) -> bool:
    """Does another emitter of `plan` read emitter `name`'s attributes (Name.Particles.X)?
    Its kernels were made with the fields it found: those stay bound in place only while
    `name`'s attribute set does."""
    return any(name in foreign_reads(c.module) for ep in plan.emitters if ep.name != name
               for c in ep.calls())


class Simulation:
    """A compiled system graph, ready to step. Build with from_file or from_dict."""

    def __init__(self, plan: Plan, arch: str | None = None, seed: int | None = None,
                 cpu_threads: int | None = None, headroom: bool = False):
        self.plan = plan
        # store each emitter alone in its group with headroom (bind.headroom_capacity): a
        # capacity edit within it is taken in place (reload)
        self.headroom = headroom
        self.graph = plan.graph
        self.arch = backend.init(arch or backend.default_arch(), cpu_threads)
        self._generation = backend.generation()
        self._seed_override = None if seed is None else int(seed)
        self.seed = self.graph.seed if seed is None else int(seed)
        self.dt = float(self.graph.fixed_dt)
        self.frame = 0
        self.time = 0.0
        self.messages: list[str] = []
        self._warned: set[tuple[str, str]] = set()
        self._losses = dict(LOSSES)  # stat -> what was lost; modules' declared losses join
        self.units: dict[str, str] = {}  # stat key -> its declared unit (counts: none)
        self.builds = 0  # emitters bound (each binding compiles its kernels once)
        self._undo: dict[str, Any] | None = None  # what revert() goes back to
        self._sinks: list[Any] = []  # open recordings (Simulation.recording)
        self.compiled_in_frame = False  # the last frame included compiling kernels
        self._compiles_pending = False
        backend.register(self)
        t0 = time.perf_counter()
        self._bind_all(plan)
        self.build_seconds = time.perf_counter() - t0
        self.compile_seconds: float | None = None  # first step: Taichi compiles the kernels

    # ---- construction ---------------------------------------------------------------
    @classmethod
    def from_file(cls, path: str | Path, arch: str | None = None, seed: int | None = None,
                  cpu_threads: int | None = None, headroom: bool = False) -> "Simulation":
        """Load, check and compile the graph file at `path` (raises GraphError with every
        problem). `arch`: "cpu", "gpu" or a Taichi backend (default TAKIFX_ARCH, else cpu); `seed` overrides the graph's;
        `cpu_threads` fixes the thread count (results are bitwise the same for any);
        `headroom` stores places to the end of each capacity's serial class or twice it
        (bind.headroom_capacity), so that `reload` takes a capacity edit within it
        without compiling (what preview builds)."""
        return cls(compile_file(path), arch=arch, seed=seed, cpu_threads=cpu_threads,
                   headroom=headroom)

    @classmethod
    def from_dict(cls, data: dict, arch: str | None = None, seed: int | None = None,
                  cpu_threads: int | None = None, headroom: bool = False) -> "Simulation":
        """As from_file, from parsed JSON (files it names are relative to the working
        folder)."""
        return cls(compile_data(data, Locator(None, {})), arch=arch, seed=seed,
                   cpu_threads=cpu_threads, headroom=headroom)

    def _bind_all(self, plan: Plan) -> None:
        self.system = SystemFields(plan.graph, self.seed)
        runs: dict[int, _EmitterRun] = {}
        self._groups: list[tuple[list[_EmitterRun], dict[int, Any]]] = []
        groups = [(group, CompiledGroup(plan, group, self.system, self.headroom))  # fields first
                  for group in plan.groups or tuple((e,) for e in range(len(plan.emitters)))]
        for group, g in groups:  # then the kernels, which may read other emitters' fields
            g.compile()
            for e, b in zip(group, g.emitters):
                runs[e] = _EmitterRun(b, self.time)
                self.builds += 1
            self._groups.append(([runs[e] for e in group], g.kernels))
        self._emitters: dict[str, _EmitterRun] = {
            ep.name: runs[e] for e, ep in enumerate(plan.emitters)}

    def reload(self, plan: Plan) -> dict[str, Any]:
        """Apply an edited graph to the running simulation.

        Value edits (input numbers, user parameters, fixed_dt, seed) are written into
        the parameter fields in place: no recompile, particles kept. A structural edit
        of an emitter (modules, attributes, capacity, iterations, grids, expressions)
        restarts that emitter; a change of the user parameters' names or kinds, or of
        the emitter list, restarts them all. Where an edit changes only some stage
        kernels (modules inserted, removed or reordered in a stage, an expression, a
        stage's iterations, attributes added or removed: graph/plan.changed_kernels),
        those kernels alone are compiled into the running program and everything else
        is kept, compiled (`_recompile`; a new attribute's field is made beside the
        others; at most RECOMPILE_LIMIT kernels between restarts; not where another
        emitter reads the attributes of one whose set changes). Otherwise,
        where this Simulation is the only one in the process, Taichi is re-initialised
        and every emitter rebuilt (unchanged ones keep their particles, and their
        kernels come from the offline cache): Taichi frees fields and compiled kernels
        only with its program, so rebinding in place would grow memory with every edit.
        Until the next step succeeds, `revert()` goes back to the graph before. Returns
        what was done: {"kind": "values" | "structural", "restarted": [...],
        "recompiled": {emitter: [stage labels]} (the in-place kernels), "ms": ...}.
        """
        t0 = time.perf_counter()
        old = self.plan
        same_user = [(k, type(v), _width(v)) for k, v in old.graph.user.items()] == \
                    [(k, type(v), _width(v)) for k, v in plan.graph.user.items()]
        same_emitters = [e.name for e in old.emitters] == [e.name for e in plan.emitters]
        same_system = same_user and same_emitters and old.graph.name == plan.graph.name
        keep = [ep.name for ep in plan.emitters
                if same_system and same_kernels(ep, self._emitters[ep.name].b.plan)]
        undo = {"plan": old, "dt": self.dt, "seed": self.seed, "snapshot": None}
        self.dt = float(plan.graph.fixed_dt)
        self.seed = plan.graph.seed if self._seed_override is None else self._seed_override
        if len(keep) == len(plan.emitters):  # the same code: only numbers may differ
            self._write_values(plan)
            self._undo = undo
            return {"kind": "values", "restarted": [], "ms": (time.perf_counter() - t0) * 1e3}
        stages = self._recompilable(plan, keep) if same_system and plan.groups == old.groups \
            else None
        every = self._emitters if stages is None else stages
        undo["snapshot"] = snap = {name: self._snapshot(self._emitters[name]) for name in every}
        self._undo = undo
        try:
            if stages is None:
                self._rebuild(plan, {name: snap[name] for name in keep})
            else:
                self._recompile(plan, stages, undo)
        except BaseException:
            self.revert()
            raise
        return {"kind": "structural", "restarted": [n for n in self._emitters if n not in keep],
                "recompiled": {} if stages is None else {
                    n: [self._emitters[n].b.plan.kernels[s].label for s in ss]
                    for n, ss in stages.items()},
                "ms": (time.perf_counter() - t0) * 1e3}

    def _recompilable(self, plan: Plan, keep: list[str]) -> dict[str, list[int]] | None:
        """{emitter: the kernels to compile again} where every changed emitter can take
        `plan` in place (graph/plan.changed_kernels: only stage kernels differ; alone in
        its lockstep group) and the kernels made so since the last restart stay under
        RECOMPILE_LIMIT; else None (a rebuild in a fresh program)."""
        out, new = {}, 0
        for ep in plan.emitters:
            b = self._emitters[ep.name].b
            if ep.name in keep:
                continue
            stages = changed_kernels(ep, b.plan)
            if stages is None or b.grouped or not b.holds(ep.spec.capacity) or (
                    attribute_set(ep.attributes) != attribute_set(b.f.kinds)
                    and read_by_others(plan, ep.name)):
                return None
            out[ep.name] = stages
            new += b.compiles(ep, stages)
        made = sum(e.b.recompiled for e in self._emitters.values())
        return out if made + new <= RECOMPILE_LIMIT else None

    def _recompile(self, plan: Plan, stages: dict[str, list[int]], undo: dict) -> None:
        """New kernels for `stages` of the running emitters, which restart; the rest of
        the program (fields, every other kernel, compiled) is kept."""
        undo["recompiled"] = olds = {}
        by_name = {ep.name: ep for ep in plan.emitters}
        for name, ss in stages.items():
            e = self._emitters[name]
            olds[name] = e.b.recompile(by_name[name], ss)
            e.restart(self.time)
            self.builds += 1
        self._write_values(plan)
        self._compiles_pending = True

    def revert(self) -> bool:
        """Undo the last reload if no step has succeeded since: back to the graph before,
        with the particles it had then. Returns whether there was one to undo."""
        undo, self._undo = self._undo, None
        if undo is None:
            return False
        self.dt, self.seed = undo["dt"], undo["seed"]
        if undo["snapshot"] is None:
            self._write_values(undo["plan"])
        elif "recompiled" in undo:  # back to the kernels before, each emitter's particles
            for name, before in undo["recompiled"].items():
                e = self._emitters[name]
                e.b.undo(before)
                self._restore(e, undo["snapshot"][name])
            self._write_values(undo["plan"])
        else:
            self._rebuild(undo["plan"], undo["snapshot"])
        return True

    def _write_values(self, plan: Plan) -> None:
        """Write `plan`'s numbers into the parameter fields (its kernels are ours)."""
        user = self.system.user
        values = [x for v in plan.graph.user.values() for x in user_floats(v)]
        if values:
            user.replace(values)
        for ep in plan.emitters:
            e = self._emitters[ep.name]
            values = param_block(ep).values
            if values:
                e.b.f.params.replace(values)
            e.b.plan = ep
        self.plan, self.graph = plan, plan.graph

    def _rebuild(self, plan: Plan, states: dict[str, dict]) -> None:
        """Bind `plan` anew, in a fresh Taichi program where nobody else holds fields;
        the emitters in `states` get their saved particles back."""
        if backend.sole_user(self):
            backend.restart()
            self._generation = backend.generation()
            backend.register(self)
        self.plan, self.graph = plan, plan.graph
        self._bind_all(plan)
        self._compiles_pending = True
        for name, state in states.items():
            self._restore(self._emitters[name], state)

    def _snapshot(self, e: _EmitterRun) -> dict[str, Any]:
        return {"fields": e.b.f.transfer.read(e.n), "n": e.n,  # the places in use: a rebuild
                # may store them in fewer (an emitter whose capacity shrank in place)
                "next_id": e.next_id, "carry": list(e.carry), "t0": e.t0,
                "frame_stats": dict(e.frame_stats),
                "stats": {key: f[None] for key, (_, _, f) in e.b.f.stat_fields.items()}}

    def _restore(self, e: _EmitterRun, state: dict[str, Any]) -> None:
        e.b.f.transfer.write(state["n"], state["fields"])
        e.n, e.next_id, e.t0 = state["n"], state["next_id"], state["t0"]
        e.b.f.alive[None] = e.n
        e.carry, e.frame_stats = list(state["carry"]), dict(state["frame_stats"])
        e.id_order = None
        for key, v in state["stats"].items():  # counters that run over frames (flux)
            if key in e.b.f.stat_fields:
                e.b.f.stat_fields[key][2][None] = v

    @property
    def emitter_names(self) -> list[str]:
        """The emitters, in graph order."""
        return list(self._emitters)

    @property
    def emitters(self) -> "Emitters":
        """Emitter name -> a read-only view of it as bound now (runtime/emitters.py):
        `capacity`, `stored` (places), `alive`, `next_unique_id`, `attributes`, `plan`,
        `kernels` (label, iterations, compiled), `recompiled`, `interfaces` (their
        runtime storage), `unique_id_order` and `store()` (particles in store order)."""
        return Emitters(self)

    def set_user(self, name: str, value: Any) -> None:
        """Set user parameter `name` (without "User."); it takes effect from the next
        frame, with no recompile. The value must have the parameter's kind (a number, a
        bool, [x, y, z] or [r, g, b, a]) and be finite."""
        name = name.removeprefix("User.")
        user = self.graph.user
        if name not in user:
            from takifx.graph.errors import did_you_mean

            raise KeyError(f"no user parameter {name!r}{did_you_mean(name, user)}; "
                           f"parameters: {', '.join(user) or 'none'}")
        old = user[name]
        if isinstance(old, bool):
            if not isinstance(value, bool):
                raise TypeError(f"User.{name} is a bool; got {value!r}")
            new: Any = value
        elif isinstance(old, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TypeError(f"User.{name} is a number; got {value!r}")
            new = float(value)
        else:
            new = tuple(float(x) for x in value)
            if len(new) != len(old):
                raise TypeError(f"User.{name} has {len(old)} components; got {len(new)}")
        vals = user_floats(new)
        if not all(abs(x) <= FLOAT32_MAX for x in vals):  # false for NaN and infinities too
            raise ValueError(f"User.{name} must be finite (and fit float32); got {value!r}")
        user[name] = new
        block = self.system.user
        base, width = block.slots["User." + name]
        block.replace(block.values[:base] + vals + block.values[base + width:])

    def reset(self) -> None:
        """Back to frame 0 with no particles, as a fresh Simulation of the same graph
        (bitwise: the same frames follow), without recompiling."""
        self.frame, self.time, self._undo = 0, 0.0, None
        self._warned.clear()
        for e in self._emitters.values():
            e.restart(0.0)

    def recording(self, rrd: str | Path | None = None, usd: str | Path | None = None,
                  **viewer: Any) -> "_Recording":
        """Record every following frame while the block runs:

            with sim.recording(rrd="out.rrd", usd="out.usdc"):
                sim.step(120)

        `viewer` takes the Recorder's `spawn=True` or `connect="rerun+http://..."`.
        The files are complete when the block ends (also on an exception)."""
        return _Recording(self, rrd, usd, viewer)

    # ---- stepping -------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """Simulate `n` frames of fixed_dt (each recorded by an open `recording`)."""
        if backend.generation() != self._generation:
            raise RuntimeError("Taichi was re-initialised (another arch or thread count) "
                               "after this Simulation was built; build it again")
        for _ in range(n):
            first = self.compile_seconds is None
            t0 = time.perf_counter()
            self._frame()
            # this frame ran Taichi's JIT (the first, or the first after a rebuild): its
            # stage times are compile times, not frame times
            self.compiled_in_frame = first or self._compiles_pending
            self._compiles_pending = False
            self._undo = None  # the reloaded graph has run a frame: it is the good one
            if first:
                self.compile_seconds = time.perf_counter() - t0
            for sink in self._sinks:
                sink.log_frame()

    def _frame(self) -> None:
        self.system.set_engine(self.time, self.dt, self.frame, self.seed & 0x7FFFFFFF)
        for runs, shared in self._groups:
            for e in runs:
                self._spawn(e, _HostCtx(self.graph, self.time - e.t0, self.dt))
            self._steps(runs, shared)
            for e in runs:
                self._finish(e)
        self.time += self.dt
        self.frame += 1

    def _spawn(self, e: _EmitterRun, host: _HostCtx) -> None:
        """Spawn this frame's newborns (the emitter's frame stats start here)."""
        b, cap = e.b, e.b.plan.spec.capacity
        e.ms = ms = {}
        want = 0
        pieces, kill = [(host.time, host.dt)], False
        scripts = b.plan.spawn_scripts
        if scripts and scripts[0].module.gates_spawning:  # emitter_state (first, checked):
            pieces, kill = scripts[0].module.spawn_windows(host)  # the others spawn in its windows
        mover = next((c.module for c in scripts if c.module.moves_emitter), None)
        path = None  # the emitter's position at the frame's start and end
        frame = None  # emitter_motion's numbers (its docstring)
        if mover is not None:  # in the loop's time after an emitter_state
            first, last = (pieces[0], pieces[-1]) if pieces else ((host.time, host.dt),) * 2
            begin, end = first[0], last[0] + last[1]
            t0, t1 = (mover.transform_at(_HostCtx(self.graph, begin, host.dt, host.age)),
                      mover.transform_at(_HostCtx(self.graph, end, host.dt, host.age + host.dt)))
            path = (tuple(t0[:3]), tuple(t1[:3]))
            frame = EmitterMotion.frame_numbers(t0, t1, self.dt, self.time)
        for k, call in enumerate(scripts):
            m = call.module
            if m.gates_spawning:
                continue
            total = e.carry[k] + sum(
                m.spawn_count(_HostCtx(self.graph, t, dt, host.age, path, dt / host.dt))
                for t, dt in pieces)
            whole = math.floor(total + 1e-6)  # 120/s for 0.25 s is 30, not 29.999…
            e.carry[k] = total - whole
            want += int(whole)
        e.killed = 0
        if kill:  # it completes in this frame with inactive_response "kill": its particles
            e.killed, e.n, want = e.n, 0, 0  # go, and none is born only to go at once
            b.f.scalar(b.f.alive).set(0)
        born = min(want, cap - e.n)
        dropped = want - born
        for buf in b.f.events.values():  # the events it sends this frame start from none
            b.f.scalar(buf.count).set(0)
        if b.plan.spec.event_handlers:  # K newborns per event of this frame, after the scripts'
            b.assign_events(e.n, e.n + born, -1, 0, 1)
            lo = e.n + born
            for h, (handler, buf) in enumerate(zip(b.plan.spec.event_handlers, b.f.handled())):
                n_events = min(int(b.f.scalar(buf.count).get()), buf.capacity)
                fewest, most = handler.counts()
                if fewest == most:  # K each: newborn j of the handler is event j // K's
                    asked = n_events * most
                    k = min(asked, cap - lo)
                    if k:
                        b.assign_events(lo, lo + k, h, 0, most)
                else:  # a count drawn per event (its place in the buffer, the frame)
                    per = event_counts(self.seed, b.plan.name, h, self.frame, n_events,
                                       fewest, most)
                    asked = int(per.sum())
                    k = min(asked, cap - lo)
                    if k:
                        at = np.repeat(np.arange(n_events, dtype=np.int32), per)[:k]
                        b.assign_listed(lo, h, at)
                dropped += asked - k
                lo += k
            born = lo - e.n
        for _, decl, f in b.f.stat_fields.values():
            if decl.reset == "frame":  # counters that accumulate over the frame's stages
                b.f.scalar(f).set(0)
        spawn = b.kernels[0]
        if frame is not None:  # the frame's path, for emitter_motion's calls
            frame[6:8] = float(e.n), float(born)
            for c in b.plan.calls():
                if isinstance(c.module, EmitterMotion):
                    base, _ = b.f.params.slots[c.module.frame_slot()]
                    for k, x in enumerate(frame):
                        b.f.params.field[base + k] = x
        t0 = time.perf_counter()
        if born > 0:
            spawn[1](e.n, e.n + born, e.next_id, 0)
            e.n += born
            e.next_id += born
        _sync()
        ms[spawn[0].label] = (time.perf_counter() - t0) * 1e3
        e.born, e.dropped = born, dropped

    def _steps(self, runs: list[_EmitterRun], shared: dict[int, Any]) -> None:
        """particle_update and the simulation stages of a lockstep group (or one emitter),
        n substeps at fixed_dt / n; a stage in `shared` (kernel index -> group kernel)
        runs once for all."""
        for e in runs:  # the kernels' count (lockstep stages, other emitters' readers)
            e.b.f.scalar(e.b.f.alive).set(e.n)
        n_sub = runs[0].b.plan.spec.substeps
        h = self.dt / n_sub
        for sub in range(n_sub):
            if n_sub > 1:
                self.system.set_engine(self.time + sub * h, h, self.frame * n_sub + sub,
                                       self.seed & 0x7FFFFFFF)
            for s, (kp, _) in enumerate(runs[0].b.kernels[1:-1], start=1):
                together = shared.get(s)
                for e in [runs[0]] if together else runs:
                    t0 = time.perf_counter()
                    for it in range(kp.iterations):
                        if together:
                            together(0, 0, 0, it)
                        else:
                            e.b.kernels[s][1](0, e.n, 0, it)
                    _sync()
                    took = (time.perf_counter() - t0) * 1e3
                    for r in runs if together else [e]:  # a shared stage's time is the group's
                        label = r.b.kernels[s][0].label
                        r.ms[label] = r.ms.get(label, 0.0) + took
        if n_sub > 1:  # the next emitter sees this frame's engine values again
            self.system.set_engine(self.time, self.dt, self.frame, self.seed & 0x7FFFFFFF)

    def _finish(self, e: _EmitterRun) -> None:
        """The end of the frame: removals, compaction, the frame's stats."""
        b, cap, ms = e.b, e.b.plan.spec.capacity, e.ms
        end = b.kernels[-1]
        t0 = time.perf_counter()
        died = 0
        if e.n:
            end[1](0, e.n, 0, 0)  # the end-of-frame built-ins mark what goes
            died = int(b.f.scalar(b.f.died).get())  # counted by the end-of-frame kernel
        moves = b.compact if died else None
        if b.reorder is not None and e.n and (died or self.frame % REORDER_EVERY == 0):
            moves = b.reorder  # stored in cell order: removals and the reorder in one
        if moves is not None:
            moves(e.n)
            e.n = int(b.f.scalar(b.f.alive_after).get())
            b.f.scalar(b.f.alive).set(e.n)
        if moves is not None or e.born:  # the store's order changed: its UniqueID order too
            e.id_order = None
        ms[end[0].label] = (time.perf_counter() - t0) * 1e3
        s: dict[str, Any] = {"alive": e.n, "spawned": e.born, "died": died + e.killed,
                             "spawn_dropped": e.dropped}
        if any(c.module.gates_spawning for c in b.plan.spawn_scripts):
            s["killed_on_completion"] = e.killed
        # Data interfaces' and modules' stats: per source ("<grid>/<stat>",
        # "<stage>/<module>/<stat>") and combined per name.
        for gname, g in b.f.interfaces.items():
            decls = type(b.f.specs[gname]).stats
            for name, v in g.counters().items():
                self._stat(s, f"{gname}/{name}", name, decls[name], v)
        for key, (name, decl, f) in b.f.stat_fields.items():
            v = b.f.scalar(f).get()
            self._stat(s, key, name, decl, int(v) if decl.dtype == INT else float(v))
        s["ms"] = ms
        e.frame_stats = s
        self._warn_losses(b.plan.name, s, cap)

    def _stat(self, s: dict, key: str, name: str, decl, v) -> None:
        """Report stat `name` of one source under `key`, and combined under `name`."""
        s[key] = v
        s[name] = v if name not in s else s[name] + v if decl.reduce == "sum" else max(s[name], v)
        if decl.loss:
            self._losses.setdefault(name, decl.loss)
        if decl.unit:
            self.units[key] = self.units[name] = decl.unit

    @property
    def losses(self) -> list[str]:
        """The stats that count something lost (spawn_dropped, nan_count, grid_overflow …)."""
        return list(self._losses)

    def unit_of(self, key: str) -> str:
        """A stat's unit ("" for a count), for grouping plots: "ms" for stage times."""
        return "ms" if key == "ms" else self.units.get(key, "")

    def _warn_losses(self, name: str, s: dict, capacity: int) -> None:
        for key, text in self._losses.items():
            if s.get(key) and (name, key) not in self._warned:
                self._warned.add((name, key))
                msg = (f"{name}: {s[key]} {key} at frame {self.frame + 1}: "  # as recorded
                       f"{text.format(capacity=capacity)} (warned once; see stats)")
                log.warning(msg)
                self.messages.append(msg)

    # ---- reading --------------------------------------------------------------------
    def _get(self, name: str) -> _EmitterRun:
        try:
            return self._emitters[name]
        except KeyError:
            raise KeyError(f"no emitter {name!r}; emitters: {', '.join(self._emitters)}") from None

    def particles(self, name: str, attributes: Any = None, packed: Any = ()) -> dict[str, np.ndarray]:
        """Alive particles of emitter `name`, ordered by UniqueID; keys drop 'Particles.'.

        `attributes` (names, with or without 'Particles.') limits what is read back. A
        store in UniqueID order (spawns append increasing ids, compaction is stable) is
        read as it is; one in cell order (EmitterPlan.cell_order) is put in UniqueID
        order here. The RGBA attributes named in `packed` come as the viewer draws them:
        0xRRGGBBAA uint32, 8-bit sRGB (alpha linear), packed in the read-back kernel.
        """
        e = self._get(name)
        f = e.b.f
        wanted = None if attributes is None else {_particles(a) for a in attributes}
        out = {}
        for attr, a in f.transfer.read(e.n, wanted, self._id_order(e, rank=True),
                                       {_particles(a) for a in packed}).items():
            if f.kinds[attr] == BOOL:
                a = a != 0
            out[attr.removeprefix("Particles.")] = a
        return out

    def _id_order(self, e: _EmitterRun, rank: bool = False) -> np.ndarray | None:
        """The store places of emitter e's particles in UniqueID order (`rank`: each
        store place's index in that order, the inverse), or None where the store is in
        that order; kept until the store moves (a spawn, a compaction, a reorder;
        set_particles, a restore, a reset)."""
        if e.b.reorder is None or e.n < 2:  # stored in UniqueID order (bind.cell_order)
            return None
        if e.id_order is None:
            ids = e.b.f.transfer.read(e.n, ["Particles.UniqueID"])["Particles.UniqueID"]
            order = unique_id_order(ids)
            ranks = np.empty_like(order)
            ranks[order] = np.arange(len(order), dtype=order.dtype)
            e.id_order = order, ranks
        return e.id_order[rank]

    def set_particles(self, name: str, values: dict[str, np.ndarray]) -> None:
        """Replace emitter `name`'s particles: n = the arrays' length; attributes not given
        take their defaults, UniqueID defaults to 0..n-1. Keys may drop 'Particles.'."""
        e = self._get(name)
        f = e.b.f
        full = {_particles(k): np.asarray(v) for k, v in values.items()}
        unknown = sorted(set(full) - set(f.fields))
        if unknown:
            raise KeyError(f"emitter {name!r} has no attribute(s) {', '.join(unknown)}")
        n = len(next(iter(full.values()))) if full else 0
        if n > e.b.plan.spec.capacity:
            raise ValueError(f"{n} particles exceed capacity {e.b.plan.spec.capacity}")
        full.setdefault("Particles.UniqueID", np.arange(n))
        if n > 1 and np.any(np.diff(full["Particles.UniqueID"].astype(np.int64)) <= 0):
            raise ValueError("UniqueID must increase along the arrays (the store's order)")
        arrays = {}
        for attr, kind in f.kinds.items():
            arr = np.asarray(full[attr]) if attr in full else np.broadcast_to(
                np.asarray(default_of(attr, kind), dtype=np.float64), (n, WIDTH[kind]) if
                WIDTH[kind] > 1 else (n,))
            if arr.shape[0] != n:
                raise ValueError(f"{attr}: {arr.shape[0]} values for {n} particles")
            arrays[attr] = arr
        f.transfer.write(n, arrays)  # (and clears their dead flags)
        e.n = n
        e.id_order = None
        f.alive[None] = n
        e.next_id = int(full["Particles.UniqueID"].max()) + 1 if n else 0

    def grid_cells(self, name: str, grid: str) -> dict[str, np.ndarray]:
        """The cell lists of data interface `grid` as last populated: `cell` (per particle,
        -1 if none), `start`/`count` (per cell) and `sorted` (particle indices). On a grid
        shared by emitters, `sorted` holds global indices: emitter `name`'s particle i is
        `base + i` (returned too; the bases follow emitter order, each its capacity).
        Cells are numbered x fastest ((z * ny + y) * nx + x) whatever the grid's storage
        (one stored by columns: `sorted` is in its order, each cell's run at `start`)."""
        e = self._get(name)
        g, n = e.b.f.interfaces[grid], e.n
        start = g.start.to_numpy()
        cell, listed = g.cell.to_numpy()[g.base:g.base + n], g.sorted.to_numpy()[: start[-1]]
        cell, start, count = g.in_rows(cell, start[:-1], g.count.to_numpy())
        order, rank = self._id_order(e), self._id_order(e, rank=True)
        if order is not None:  # store places -> places in UniqueID order, as particles()
            cell = cell[order]
            mine = (listed >= g.base) & (listed < g.base + n)
            listed = listed.copy()
            listed[mine] = g.base + rank[listed[mine] - g.base]
        return {"cell": cell, "start": start, "count": count, "sorted": listed, "base": g.base}

    def stats(self, name: str) -> dict[str, Any]:
        """Counters of the last frame for emitter `name` (see README, "Stats")."""
        return dict(self._get(name).frame_stats)

    def alive(self, name: str) -> int:
        """Particles alive in emitter `name`."""
        return self._get(name).n


class _Recording:
    """The context manager of Simulation.recording."""

    def __init__(self, sim: Simulation, rrd, usd, viewer: dict):
        self.sim, self.sinks = sim, []
        if rrd is not None or viewer:
            from .recorder import Recorder

            self.sinks.append(Recorder(sim, rrd=rrd, **viewer))
        if usd is not None:
            from .usd import UsdBake

            self.sinks.append(UsdBake(sim, usd))

    def __enter__(self) -> "_Recording":
        self.sim._sinks.extend(self.sinks)
        return self

    def __exit__(self, *exc: Any) -> None:
        for sink in self.sinks:
            self.sim._sinks.remove(sink)
            sink.close()


def event_counts(seed: int, emitter: str, handler: int, frame: int, n: int, fewest: int,
                 most: int) -> np.ndarray:
    """How many particles each of n events of a handler with a random_range spawn
    makes: uniform in fewest..most, keyed by the seed, the handler (by its emitter and
    place), the event's place in its buffer and the frame."""
    stream = fnv1a32(f"{emitter}.event_handlers[{handler}]")
    u = np_uniform(seed & 0x7FFFFFFF, np.arange(n), stream, 0, frame)
    return np.minimum(fewest + (u * (most - fewest + 1)).astype(np.int64), most)


def _particles(name: str) -> str:
    """An attribute name as the store knows it ('Position' -> 'Particles.Position')."""
    return name if name.startswith("Particles.") else "Particles." + name


def unique_id_order(ids: np.ndarray) -> np.ndarray:
    """argsort of distinct ids: by scattering when they span little more than their
    count (a burst's, 5-10x faster than a sort), else by sorting."""
    lo = int(ids.min())
    span = int(ids.max()) - lo + 1
    if span > 4 * len(ids):
        return np.argsort(ids, kind="stable").astype(np.int32)
    at = np.full(span, -1, np.int32)  # int32: what Transfer.read's gather takes
    at[ids - lo] = np.arange(len(ids), dtype=np.int32)
    return at[at >= 0]


def _width(v: Any) -> int:
    return len(v) if isinstance(v, tuple) else 1


def _sync() -> None:
    import taichi as ti

    ti.sync()
