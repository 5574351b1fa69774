"""Wedges: many variants of one graph (parameter sweeps), each variant one Ray task.

A wedge is the product (or, with `zip_axes`, the zip) of its axes, times its seeds. Axes
name places of the flat graph (parents and module scripts expanded, graph/reuse.py), and
each variant's graph.json is that flat graph: it runs without the library.
An axis sets one place of the graph to each of its values: a user parameter
(`User.AttractionStrength`), any input or setting by its JSON path
(`emitters.Spheres.particle_update[3].static_friction`, `emitters[0].capacity`,
`data_interfaces.Grid.num_cells` inside an emitter, `fixed_dt`), or `frames`. In a path a
list element is named by its index, by its `name` (emitters, simulation stages) or by its
`module` where one call of that module is in the list (`particle_update.drag.drag`).

Every variant's graph is checked on the driver first: a value that makes a graph invalid
fails that variant (its problems go in the table) and the others run. A variant runs as
one Ray task (a local Ray instance by default, or an existing cluster): it compiles its
graph, steps `frames` frames with a fixed CPU thread count (results are bitwise the
same for any count, so a task equals `takifx run` of its graph.json), and sends back its
recording, final particles, stats and the points of its contact-sheet thumbnail; the
driver writes them into OUT/v<index>-<key>/ and, as each arrives, the table
OUT/wedge.parquet (+ wedge.csv). `key` hashes what decides a variant's result (its
graph, frames, arch and outputs): a re-run skips variants whose key finished there.
A worker process keeps one Simulation: a variant with the same kernels as the last is
a value edit (no compile), another reloads from Taichi's offline cache.
"""

from __future__ import annotations

import csv
import hashlib
import io
import itertools
import json
import math
import os
import re
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from takifx.graph import GraphError, paths
from takifx.graph.compile import compile_data
from takifx.graph.errors import did_you_mean
from takifx.graph.load import decode, read_bytes, read_json
from takifx.graph.reuse import expand

THUMB_POINTS = 4000
"""points per emitter and frame kept for the contact sheet (an even subsample)"""
TABLE = "wedge"
FINISHED = ("ok", "unstable")
"""statuses of a variant that ran to its end (a re-run skips it); "unstable": particles
went NaN/inf and were removed. The others: "failed" (invalid graph, an exception, its
worker died twice) and "cancelled" (Ctrl-C)."""


MAX_VARIANTS = 10_000  # each is a run, compiled and stored: past this, split the wedge
SEED_MIN, SEED_MAX = -2**63, 2**63 - 1


class WedgeError(ValueError):
    """The wedge itself is wrong (an axis names no place of the graph, a bad value list):
    nothing was run. `problems` holds one line per problem."""

    def __init__(self, problems: Sequence[str]):
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


# ---- axes -----------------------------------------------------------------------------
@dataclass
class Axis:
    path: str
    values: list


def parse_axis(text: str) -> Axis:
    """"PATH=VALUES": VALUES is a comma list of JSON values (`100,200`, `true,false`,
    `[0,0,-980],[0,0,-490]`, bare words as strings), a range `a:b:n` (n values from a to
    b, ends included; integers where a, b and the step are), or a mix."""
    path, eq, values = text.partition("=")
    if not eq or not path.strip():
        raise WedgeError([f"--set {text!r}: expected PATH=VALUES, e.g. User.Strength=100,200"])
    return Axis(path.strip(), parse_values(values, f"--set {path.strip()}"))


def parse_values(text: str, where: str = "values") -> list:
    items, depth, start = [], 0, 0
    for i, c in enumerate(text + ","):
        if c in "[{":
            depth += 1
        elif c in "]}":
            depth -= 1
        elif c == "," and depth == 0:
            items.append(text[start:i].strip())
            start = i + 1
        if depth < 0:
            break
    if depth != 0:
        raise WedgeError([f"{where}: the brackets in {text!r} do not match "
                          f"({'a [ or { is not closed' if depth > 0 else 'a ] or } opens nothing'})"])
    out: list = []
    for item in items:
        if not item:
            raise WedgeError([f"{where}: an empty value in {text!r}"])
        rng = re.fullmatch(r"([-+0-9.eE]+):([-+0-9.eE]+):(\d+)", item)
        if rng:
            out += _range(*rng.groups(), where=where)
            continue
        try:
            out.append(json.loads(item))
        except ValueError:
            out.append(item)  # a bare word: an enum value such as a shape name
    return out


def _range(a: str, b: str, n: str, where: str) -> list:
    try:
        lo, hi, count = float(a), float(b), int(n)
    except ValueError:
        raise WedgeError([f"{where}: {a}:{b}:{n} is not a range a:b:n of numbers"]) from None
    if count < 1 or not (math.isfinite(lo) and math.isfinite(hi)):
        raise WedgeError([f"{where}: {a}:{b}:{n} needs finite ends and n ≥ 1"])
    if count > MAX_VARIANTS:
        raise WedgeError([f"{where}: {a}:{b}:{n} is {count:,} values; a wedge runs at most "
                          f"{MAX_VARIANTS:,} variants"])
    if count == 1:
        vals = [lo]
    else:
        vals = [lo + (hi - lo) * k / (count - 1) for k in range(count)]
    ints = all(re.fullmatch(r"[-+]?\d+", s) for s in (a, b)) and all(v == int(v) for v in vals)
    return [int(v) for v in vals] if ints else [float(v) for v in vals]


def parse_seeds(text: str) -> list[int]:
    """"1-8" (ends included), "1,5,9", or both ("1-4,10"); counted before they are
    listed (at most MAX_VARIANTS), each within int64 (the table's seed column)."""
    ranges: list[range] = []
    for item in text.split(","):
        m = re.fullmatch(r"\s*(-?\d{1,30})\s*(?:-\s*(-?\d{1,30})\s*)?", item)
        if not m:
            raise WedgeError([f"--seeds {text!r}: expected integers and ranges such as 1-8,20"])
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) is not None else lo
        if hi < lo:
            raise WedgeError([f"--seeds {text!r}: the range {item.strip()} runs backwards"])
        ranges.append(range(lo, hi + 1))
    count = sum(len(r) for r in ranges)
    if count > MAX_VARIANTS:
        raise WedgeError([f"--seeds {text!r}: {count:,} seeds; a wedge runs at most "
                          f"{MAX_VARIANTS:,} variants (split it)"])
    out = [s for r in ranges for s in r]
    _check_seeds(out, "--seeds")
    return out


def _check_seeds(seeds: Iterable, where: str) -> None:
    bad = [s for s in seeds if not (isinstance(s, int) and not isinstance(s, bool)
                                    and SEED_MIN <= s <= SEED_MAX)]
    if bad:
        raise WedgeError([f"{where}: the seed {bad[0]!r} is not an integer within int64 "
                          f"({SEED_MIN} to {SEED_MAX}), which the table stores"])


def parse_frames(text: str) -> list[int]:
    """The contact sheet's frames: "60,120,240" or a range "0:240:5"."""
    frames = parse_values(text, "--sheet-frames")
    if not all(isinstance(f, int) and not isinstance(f, bool) and f >= 0 for f in frames):
        raise WedgeError([f"--sheet-frames {text!r}: frames are integers ≥ 0"])
    return frames


def parse_path(text: str) -> list:
    try:
        return paths.parse_path(text)
    except paths.PathError as e:
        raise WedgeError([f"--set {text}: {e}"]) from None


def _place(data: dict, path: str) -> tuple[Any, Any]:
    """(container, key) of the place `path` names in `data`; WedgeError with did-you-mean
    where it names nothing. The last key of an object may be new (an input left at its
    default); the graph's check judges it."""
    parts = parse_path(path)
    if parts[0] == "User":
        parts = ["user", *parts[1:]]
        if len(parts) != 2 or parts[1] not in data.get("user", {}):
            known = [f"User.{k}" for k in data.get("user", {})]
            raise WedgeError([f"--set {path}: no user parameter of that name"
                              f"{did_you_mean(path, known)}; the graph has "
                              f"{', '.join(known) or 'none'}"])
    try:
        holder, key, _ = paths.place(data, parts)
    except paths.PathError as e:
        raise WedgeError([f"--set {path}: {e}"]) from None
    return holder, key


# ---- variants -------------------------------------------------------------------------
@dataclass
class Variant:
    index: int
    params: dict  # axis path -> value, and "seed"
    seed: int
    frames: int
    data: dict  # the graph JSON with the values set
    key: str = ""
    problems: list = field(default_factory=list)  # why its graph is invalid
    sheet_frames: list = field(default_factory=list)  # frames its thumbnails show

    @property
    def folder(self) -> str:
        return f"v{self.index:04d}-{self.key}"

    def label(self, short: dict[str, str]) -> str:
        return " ".join(f"{short.get(k, k)}={_short_value(v)}" for k, v in self.params.items())


def variants(data: dict, axes: Sequence[Axis], seeds: Sequence[int] | None, frames: int,
             zip_axes: bool = False) -> list[Variant]:
    """Every variant of `data`, in order: the product (or zip) of the axes, each with
    every seed (seeds vary fastest)."""
    problems = []
    if zip_axes and len({len(a.values) for a in axes}) > 1:
        problems.append("--zip: the axes have different lengths ("
                        + ", ".join(f"{a.path}: {len(a.values)}" for a in axes) + ")")
    for a in axes:
        if not a.values:
            problems.append(f"--set {a.path}: no values")
        if a.path != "frames":
            try:
                _place(data, a.path)
            except WedgeError as e:
                problems += e.problems
        elif not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in a.values):
            problems.append(f"--set frames: frame counts are integers ≥ 0; got {a.values}")
    paths = [a.path for a in axes]
    for p in {p for p in paths if paths.count(p) > 1}:
        problems.append(f"--set {p}: given more than once")
    seed_axis = "seed" in paths  # the seed as an axis (to zip it with others)
    if seed_axis and seeds:
        problems.append("--set seed and --seeds: give the seeds one way")
    if problems:
        raise WedgeError(problems)
    seeds = [None] if seed_axis else list(seeds) if seeds else [int(data.get("seed", 0))]
    for a in axes:
        if a.path == "seed":
            _check_seeds(a.values, "--set seed")
    if not seed_axis:
        _check_seeds(seeds, "--seeds" if seeds else "the graph's seed")
    count = (min(len(a.values) for a in axes) if zip_axes and axes
             else math.prod(len(a.values) for a in axes)) * len(seeds)
    if count > MAX_VARIANTS:  # counted before any is built
        raise WedgeError([f"{count:,} variants ("
                          + " × ".join([f"{a.path}: {len(a.values):,}" for a in axes]
                                       + ([f"seeds: {len(seeds):,}"] if len(seeds) > 1 else []))
                          + f"); a wedge runs at most {MAX_VARIANTS:,} (split it)"])
    combos = zip(*(a.values for a in axes)) if zip_axes else itertools.product(
        *(a.values for a in axes))
    out = []
    for combo in combos:
        for seed in seeds:
            d = json.loads(json.dumps(data))
            params, n = {}, frames
            for a, value in zip(axes, combo):
                params[a.path] = value
                if a.path == "frames":
                    n = value
                else:
                    holder, key = _place(d, a.path)
                    holder[key] = value
            if seed is not None:
                d["seed"] = params["seed"] = seed
            out.append(Variant(len(out), params, d["seed"], n, d))
    return out


def _short_names(paths: Iterable[str]) -> dict[str, str]:
    """An axis's label: the last part of its path, unless two axes share it."""
    paths = list(paths)
    last = {p: str(parse_path(p)[-1]) if p not in ("seed", "frames") else p for p in paths}
    return {p: s if list(last.values()).count(s) == 1 else p for p, s in last.items()}


def _short_value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ",".join(_short_value(x) for x in v) + "]"
    return json.dumps(v) if not isinstance(v, str) else v


def _key(v: Variant, arch: str, usd: bool, sheet_frames: Sequence[int]) -> str:
    """What decides a variant's files (not the thread count: results do not depend on
    it)."""
    text = json.dumps({"graph": v.data, "frames": v.frames, "arch": arch, "usd": usd,
                       "sheet": list(sheet_frames)}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:10]


# ---- the task (runs in a Ray worker) ------------------------------------------------
_WORKER: dict = {}  # this worker process's Simulation, kept across tasks
COMPILED_S = 1.0
"""seconds of Taichi compilation (wall, and CPU of the compiling frames) above which
kernels were compiled rather than loaded from the offline cache (measured for pbd_basic:
~1.5-2 s cold on an idle machine, 6 s on a busy one; a load from the cache ~0.04 s idle,
but 0.55 s wall and 1.7 s CPU seen in CI with a Ray cluster beside it, since Taichi JITs
every task of a cached kernel again on load: docs/NOTES.md)"""


def _simulation(plan, arch: str, threads: int):
    """This process's Simulation with `plan`, at frame 0: the one of the last task
    reloaded and reset where it can be (a value edit compiles nothing), else a new one."""
    from takifx.runtime import backend
    from takifx.runtime.simulation import Simulation

    sim = _WORKER.get("sim")
    if sim is not None and _WORKER["settings"] == (arch, threads) \
            and sim._generation == backend.generation():
        sim.reload(plan)
        sim.reset()
        return sim
    _WORKER.clear()
    sim = Simulation(plan, arch=arch, cpu_threads=threads)
    _WORKER.update(sim=sim, settings=(arch, threads))
    return sim


def _compilation_seconds() -> float:
    """Seconds Taichi's program has spent compiling so far (~7 s cold for pbd_basic,
    ~0.04 s when every kernel came from the offline cache)."""
    import taichi as ti

    return ti.lang.impl.get_runtime().prog.get_total_compilation_time()


def _persist_cache() -> None:
    """Write what this program compiled to Taichi's offline cache: Taichi writes it when
    its program ends, and Ray ends its workers without running atexit, so without this
    every wedge (and every run after it) would compile cold. Ending the program drops
    this worker's Simulation; the next variant rebuilds it from the cache (~2 s, where a
    cold compile takes ~10). Called where Taichi compiled (not loaded) kernels."""
    from takifx.runtime import backend

    _WORKER.clear()
    backend.restart()


def run_variant(job: dict) -> dict:
    """One variant, start to end: {"result": {...}, "files": {name: bytes}}. Exceptions
    are the variant's failure, in its result, not the task's."""
    import platform

    import numpy as np

    import takifx
    from takifx.graph.compile import compile_bytes

    t0 = time.perf_counter()
    res: dict[str, Any] = {"status": "ok", "error": None, "node": platform.node(),
                           "pid": os.getpid(), "takifx": takifx.__version__,
                           "ray_node": _ray_node()}
    files: dict[str, bytes] = {}
    folder = Path(job["folder"]) if job["folder"] else Path.cwd()  # cwd: the shipped folder
    try:
        plan = compile_bytes(job["text"].encode(), folder / job["file"], job["allow_outside"])
        sim = _simulation(plan, job["arch"], job["threads"])
        compiled_s = _compilation_seconds()
        series: dict[str, list[dict]] = {name: [] for name in sim.emitter_names}
        thumbs: dict[str, np.ndarray] = {}
        frame_ms = []
        with tempfile.TemporaryDirectory() as tmp:
            rrd, usd = Path(tmp) / "recording.rrd", Path(tmp) / "recording.usdc"
            with sim.recording(rrd=rrd, usd=usd if job["usd"] else None):
                if 0 in job["sheet_frames"]:
                    thumbs.update(_thumbs(sim, 0))
                cpu = 0.0  # CPU seconds of the frames that compiled (or loaded) kernels
                for f in range(job["frames"]):
                    t, c = time.perf_counter(), time.process_time()
                    sim.step()
                    if sim.compiled_in_frame:
                        cpu += time.process_time() - c
                    else:
                        frame_ms.append((time.perf_counter() - t) * 1e3)
                    for name in sim.emitter_names:
                        series[name].append(sim.stats(name))
                    if f + 1 in job["sheet_frames"]:
                        thumbs.update(_thumbs(sim, f + 1))
            files["recording.rrd"] = rrd.read_bytes()
            if job["usd"]:
                files["recording.usdc"] = usd.read_bytes()
        files["particles.npz"] = _npz({f"{name}/{attr}": a for name in sim.emitter_names
                                       for attr, a in sim.particles(name).items()})
        files["thumbs.npz"] = _npz(thumbs)
        # Taichi compiled kernels (rather than loading them from its offline cache)?
        res["compile_s"] = round(_compilation_seconds() - compiled_s, 3)
        # Loading from the cache takes ~0.04 s, but its wall time grows on a busy machine
        # (0.3 s seen with 4 other busy processes): it also takes CPU time to count.
        res["compile_cpu_s"] = round(cpu, 3)
        compiled = res["compile_s"] >= COMPILED_S and cpu >= COMPILED_S
        if compiled:
            _persist_cache()
        res["compiled"] = compiled
        res["ms_per_frame"] = float(np.mean(frame_ms)) if frame_ms else None
        res["stats"] = {name: _summary(rows, sim.losses) for name, rows in series.items()}
        res["warnings"] = list(sim.messages)
        nan = sum(st.get("nan_count.total", 0) for st in res["stats"].values())
        if nan:  # it ran to the end, but particles blew up (finite_guard removed them)
            res.update(status="unstable", error=next(
                (m for m in sim.messages if "nan_count" in m), f"{nan} particles became NaN"))
    except Exception as e:  # the variant failed; the wedge goes on
        res.update(status="failed", error=_error_text(e))
    res["wall_s"] = time.perf_counter() - t0
    return {"result": res, "files": files}


def _ray_node() -> str | None:
    try:
        import ray

        return ray.get_runtime_context().get_node_id() if ray.is_initialized() else None
    except ImportError:
        return None


def _error_text(e: BaseException) -> str:
    if isinstance(e, GraphError):
        return "; ".join(str(p) for p in e.problems)
    return f"{type(e).__name__}: {e}"


def _npz(arrays: dict) -> bytes:
    import numpy as np

    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def _thumbs(sim, frame: int) -> dict:
    """Positions, colours and radii of every emitter at `frame`, evenly subsampled."""
    import numpy as np

    out = {}
    for name in sim.emitter_names:
        p = sim.particles(name, ["Position", "Color", "CollisionRadius"])
        if "Position" not in p:
            continue
        n = len(p["Position"])
        take = np.arange(0, n, max(1, math.ceil(n / THUMB_POINTS)))
        out[f"{frame}/{name}/pos"] = p["Position"][take]
        out[f"{frame}/{name}/color"] = p["Color"][take] if "Color" in p else np.ones((len(take), 4))
        out[f"{frame}/{name}/radius"] = (p["CollisionRadius"][take] if "CollisionRadius" in p
                                         else np.full(len(take), np.nan))
    return out


def _summary(rows: list[dict], losses: Iterable[str]) -> dict:
    """Per stat (combined, not per source): the last frame's value, the mean and the max
    over frames; spawned, died and losses also their total."""
    out: dict[str, Any] = {}
    if not rows:
        return out
    totals = {"spawned", "died", *losses}
    for k, v in rows[-1].items():
        if "/" in k or not isinstance(v, (int, float)):
            continue
        vals = [r[k] for r in rows if isinstance(r.get(k), (int, float))]
        out[k] = v
        out[f"{k}.mean"] = sum(vals) / len(vals)
        out[f"{k}.max"] = max(vals)
        if k in totals:
            out[f"{k}.total"] = sum(vals)
    return out


# ---- the driver -----------------------------------------------------------------------
def wedge(graph: str | Path, axes: Sequence[str | Axis] | dict | None = None,
          seeds: Sequence[int] | str | None = None, frames: int = 240,
          out: str | Path = "wedge", address: str | None = None, *, zip_axes: bool = False,
          threads: int = 1, arch: str = "cpu", usd: bool = False,
          sheet_frames: Sequence[int] | None = None, sheet: bool = True,
          ship: bool | None = None, allow_outside_paths: bool = False,
          progress: Callable[[dict, int, int], None] | None = None):
    """Run every variant of `graph` and return the wedge's table (a pyarrow Table, also
    written to OUT/wedge.parquet and OUT/wedge.csv), one row per variant.

    `axes`: "PATH=VALUES" strings, Axis objects, or {path: [values]}; `seeds`: a list or
    "1-8" (default: the graph's); `address`: a Ray cluster ("ray://host:10001",
    "host:6379"; default RAY_ADDRESS, else a local Ray instance on every core, or the
    Ray this process already joined). `threads`: CPU threads per task (the task's Ray
    CPUs). `ship`: upload the graph's folder to the cluster's workers (default: when
    joining a cluster), else they read it at the same path. `sheet_frames`: the frames
    of the contact sheet (default: the last). `progress(row, done, total)` is called
    per finished variant. Raises GraphError (the graph itself is invalid) or WedgeError
    (an axis names nothing); a failing variant is a row with status "failed".
    KeyboardInterrupt cancels the tasks left, writes the table of those done and
    re-raises.
    """
    path = Path(graph)
    data, where = read_json(decode(read_bytes(path), str(path)), str(path))
    # Axes name places of the flat graph (a parent's calls too); variants run it as is.
    data, where, _, problems = expand(data, where, allow_outside_paths)
    if problems:
        raise GraphError(problems)
    compile_data(data, where, allow_outside_paths)  # GraphError: nothing to wedge
    axes = _axes(axes)
    seeds = parse_seeds(seeds) if isinstance(seeds, str) else seeds
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 0:
        raise WedgeError([f"frames: an integer ≥ 0; got {frames!r}"])
    if threads < 1:
        raise WedgeError([f"threads: at least 1; got {threads}"])
    vs = variants(data, axes, seeds, frames, zip_axes)
    out = writable_folder(Path(out))
    for v in vs:
        v.sheet_frames = sorted({f for f in (sheet_frames or [v.frames]) if 0 <= f <= v.frames})
        v.key = _key(v, arch, usd, v.sheet_frames)
        try:
            compile_data(v.data, where, allow_outside_paths)
        except GraphError as e:
            v.problems = [str(p) for p in e.problems]
    if all(v.problems for v in vs):
        raise WedgeError([f"every variant's graph is invalid; the first ({vs[0].label({})}):",
                          *vs[0].problems])
    short = _short_names(vs[0].params)
    rows: dict[int, dict] = {}
    done_before = _finished(out)
    todo = []
    for v in vs:
        if v.problems:
            rows[v.index] = _row(v, short, {"status": "failed", "error": "; ".join(v.problems),
                                            "wall_s": 0.0}, None)
        elif v.key in done_before:
            rows[v.index] = _row(v, short, _adopt(out, done_before[v.key], v), out / v.folder,
                                 resumed=True)
        else:
            todo.append(v)
    _write_json(out / f"{TABLE}.json", {"graph": str(path.resolve()), "frames": frames,
                                        "seeds": seeds, "zip": zip_axes, "threads": threads,
                                        "arch": arch, "axes": {a.path: a.values for a in axes}})
    total, finished = len(vs), 0
    for i in sorted(rows):
        finished += 1
        if progress:
            progress(rows[i], finished, total)
    try:
        if todo:
            for v, result in _run_on_ray(todo, path, arch, threads, usd, address, ship,
                                         allow_outside_paths):
                rows[v.index] = _row(v, short, _store(out, v, result), out / v.folder)
                finished += 1
                _write_table(out, [rows[i] for i in sorted(rows)])
                if progress:
                    progress(rows[v.index], finished, total)
    except KeyboardInterrupt:
        for v in todo:
            rows.setdefault(v.index, _row(v, short, {"status": "cancelled", "error": None}, None))
        _write_table(out, [rows[i] for i in sorted(rows)])
        raise
    table = _write_table(out, [rows[i] for i in sorted(rows)])
    if sheet:
        contact_sheet(out, vs, short, sheet_frames)
    return table


def writable_folder(out: Path) -> Path:
    """`out`, made if it is missing, once a file can be written in it; else WedgeError."""
    if out.exists() and not out.is_dir():
        raise WedgeError([f"--out {out}: it is not a folder"])
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".takifx-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise WedgeError([f"--out {out}: cannot write there ({e.strerror or e})"]) from None
    return out


def _axes(axes) -> list[Axis]:
    if axes is None:
        return []
    if isinstance(axes, dict):
        return [Axis(str(k), list(v) if isinstance(v, (list, tuple, range)) else [v])
                for k, v in axes.items()]
    out = []
    for a in axes:
        out.append(a if isinstance(a, Axis) else parse_axis(a))
    return out


def _finished(out: Path) -> dict[str, Path]:
    """key -> folder of every variant in `out` that finished ok."""
    done = {}
    for d in out.glob("v*-*"):
        try:
            r = json.loads((d / "result.json").read_text())
        except (OSError, ValueError):
            continue
        if r.get("status") in FINISHED and d.name.rpartition("-")[2] == r.get("key"):
            done[r["key"]] = d
    return done


def _adopt(out: Path, found: Path, v: Variant) -> dict:
    """A finished variant's folder, renamed to its index in this wedge."""
    target = out / v.folder
    if found != target:
        if target.exists():
            shutil.rmtree(target)
        found.rename(target)
    return json.loads((target / "result.json").read_text())


def _store(out: Path, v: Variant, result: dict) -> dict:
    """Write a task's files into its folder; result.json, written last, marks it done."""
    res, files = result["result"], result["files"]
    target, part = out / v.folder, out / f".{v.folder}.partial"
    shutil.rmtree(part, ignore_errors=True)
    part.mkdir()
    for name, blob in files.items():
        (part / name).write_bytes(blob)
    _write_json(part / "graph.json", v.data)
    res = dict(res, key=v.key, index=v.index, params=v.params, seed=v.seed, frames=v.frames)
    _write_json(part / "result.json", res)
    shutil.rmtree(target, ignore_errors=True)
    part.rename(target)
    return res


def _write_json(p: Path, obj: Any) -> None:
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1) + "\n")
    tmp.replace(p)


def _row(v: Variant, short: dict, res: dict, folder: Path | None, resumed: bool = False) -> dict:
    row: dict[str, Any] = {"variant": v.index, "key": v.key, "status": res.get("status"),
                           "label": v.label(short)}
    for k, val in v.params.items():
        row[k] = val
    row.update(frames=v.frames, wall_s=res.get("wall_s"), ms_per_frame=res.get("ms_per_frame"),
               compiled=res.get("compiled"), compile_s=res.get("compile_s"),
               compile_cpu_s=res.get("compile_cpu_s"), resumed=resumed, node=res.get("node"),
               pid=res.get("pid"),
               error=res.get("error"), warnings="; ".join(res.get("warnings") or []) or None,
               ray_node=res.get("ray_node"),
               folder=folder.name if folder is not None and res.get("status") in FINISHED
               else None)
    for emitter, stats in (res.get("stats") or {}).items():
        for k, val in stats.items():
            row[f"{emitter}.{k}"] = val
    row["_v"] = v
    return row


def _write_table(out: Path, rows: list[dict]):
    """wedge.parquet and wedge.csv from the rows (columns in first-seen order)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols and k != "_v"]
    arrays = {}
    for c in cols:
        vals = [r.get(c) for r in rows]
        try:
            arrays[c] = pa.array(vals)
        except (pa.ArrowInvalid, pa.ArrowTypeError):  # mixed kinds: keep them as JSON text
            arrays[c] = pa.array([None if x is None else json.dumps(x) for x in vals])
    table = pa.table(arrays)
    pq.write_table(table, out / f".{TABLE}.parquet.tmp")
    (out / f".{TABLE}.parquet.tmp").replace(out / f"{TABLE}.parquet")
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(cols)
    for r in rows:
        w.writerow(["" if r.get(c) is None else json.dumps(r[c]) if isinstance(r[c], (list, dict))
                    else r[c] for c in cols])
    (out / f".{TABLE}.csv.tmp").write_text(buf.getvalue())
    (out / f".{TABLE}.csv.tmp").replace(out / f"{TABLE}.csv")
    return table


def _run_on_ray(todo: list[Variant], path: Path, arch: str, threads: int, usd: bool,
                address: str | None, ship: bool | None, allow_outside: bool):
    """Yield (variant, task result) as tasks finish; a task that Ray could not run (its
    worker died, it was cancelled) is a failed result."""
    ray = _ray()
    joined = address is not None or bool(os.environ.get("RAY_ADDRESS"))
    ship = joined if ship is None else ship
    folder = str(path.resolve().parent)
    started = False
    if not ray.is_initialized():
        kw: dict[str, Any] = {"log_to_driver": False, "logging_level": "WARNING"}
        if ship:
            kw["runtime_env"] = {"working_dir": folder}
        if joined:
            ray.init(address=address, **kw)
        else:
            # "local": a new instance, even where `ray start` made one on this machine
            # (plain ray.init() would join that)
            ray.init(address="local", num_cpus=os.cpu_count() or 1, include_dashboard=False,
                     **kw)
        started = True
    try:
        most = max((n["Resources"].get("CPU", 0) for n in ray.nodes() if n.get("Alive")),
                   default=0)
        if threads > most:
            raise WedgeError([f"--threads {threads}: no Ray node has that many CPUs "
                              f"(the largest has {most:g})"])
        gpu = arch not in ("cpu", "x64", "arm64")
        if gpu:  # the workers' backend, named here once (their logs stay with them)
            from takifx.runtime import backend

            got = backend.probe(arch)
            if got["software"]:
                backend.say_software(got["runs"], got["device"])
        # a task asks Ray for a GPU only where the cluster has one Ray counts (CUDA's): a
        # Vulkan or Metal device (lavapipe, AMD, Intel, Apple) is none to Ray, and a task
        # that asked for one would wait forever
        gpus = 1 if gpu and ray.cluster_resources().get("GPU", 0) >= 1 else 0
        task = ray.remote(run_variant).options(num_cpus=threads, num_gpus=gpus, max_retries=1)
        refs = {}
        for v in todo:
            job = {"text": json.dumps(v.data), "file": path.name,
                   "folder": None if ship else folder, "frames": v.frames, "arch": arch,
                   "threads": threads, "usd": usd, "allow_outside": allow_outside,
                   "sheet_frames": v.sheet_frames}
            refs[task.remote(job)] = v
        pending = list(refs)
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                ref = ready[0]
                try:
                    result = ray.get(ref)
                except Exception as e:  # the worker died, or Ray failed the task
                    result = {"result": {"status": "failed", "error": _ray_error(e)},
                              "files": {}}
                yield refs[ref], result
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
    finally:
        if started:
            ray.shutdown()


def _ray():
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # nothing leaves the machine
    try:
        import ray
    except ImportError:
        raise WedgeError(["wedges run on Ray, which is not installed: "
                          "pip install 'takifx[wedge]'"]) from None
    return ray


def _ray_error(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[-1] if text else ''}".strip()


# ---- the contact sheet ----------------------------------------------------------------
def contact_sheet(out: Path, vs: Sequence[Variant], short: dict | None = None,
                  frames: Sequence[int] | None = None, path: Path | None = None) -> Path | None:
    """One PNG with a thumbnail per variant (a row of them where the sheet shows several
    `frames`; default: each variant's last): its particles drawn from the recorded
    positions and colours, all in one frame of reference, labelled with the variant's
    parameters."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    short = short if short is not None else _short_names(vs[0].params if vs else [])
    shots: list[tuple[Variant, dict | None]] = []
    for v in vs:
        f = out / v.folder / "thumbs.npz"
        shots.append((v, dict(np.load(f)) if f.is_file() else None))
    if not shots:
        return None
    columns: list = sorted(set(frames)) if frames else [None]  # None: the variant's last
    pts = [a for _, t in shots if t for k, a in t.items() if k.endswith("/pos") and len(a)]
    if pts:
        allp = np.concatenate(pts)
        lo, hi = np.percentile(allp, 1, axis=0), np.percentile(allp, 99, axis=0)
    else:
        lo, hi = np.full(3, -1.0), np.full(3, 1.0)
    mid, half = (lo + hi) / 2, max(float(np.max(hi - lo)) / 2 * 1.15, 1e-3)
    if len(columns) == 1:
        ncol = math.ceil(math.sqrt(len(shots)))
        nrow = math.ceil(len(shots) / ncol)
    else:
        ncol, nrow = len(columns), len(shots)
    cell = 2.6
    fig = plt.figure(figsize=(ncol * cell, nrow * (cell + 0.35)), dpi=100)
    for i, (v, t) in enumerate(shots):
        for j, frame in enumerate(columns):
            if frame is None:
                frame = max((int(k.split("/")[0]) for k in t), default=0) if t else 0
            k = i * len(columns) + j + 1 if len(columns) > 1 else i + 1
            ax = fig.add_subplot(nrow, ncol, k, projection="3d")
            ax.set_xlim(mid[0] - half, mid[0] + half)
            ax.set_ylim(mid[1] - half, mid[1] + half)
            ax.set_zlim(mid[2] - half, mid[2] + half)
            ax.set_box_aspect((1, 1, 1))
            ax.view_init(elev=20, azim=-60)
            ax.set_axis_off()
            title = v.label(short) + (f"  f{frame}" if len(columns) > 1 else "")
            if t is None:
                ax.text2D(0.5, 0.5, v.problems and "invalid graph" or "failed", color="red",
                          ha="center", va="center", transform=ax.transAxes)
            else:
                for key in [k for k in t if k.startswith(f"{frame}/") and k.endswith("/pos")]:
                    base = key[: -len("pos")]
                    p, c, r = t[key], np.clip(t[base + "color"], 0, 1), t[base + "radius"]
                    if not len(p):
                        continue
                    r = np.where(np.isfinite(r), r, half / 100)
                    size = np.clip((r / half * cell * 72 * 0.45) ** 2, 0.3, 400)
                    ax.scatter(p[:, 0], p[:, 1], p[:, 2], c=c, s=size, depthshade=True,
                               linewidths=0)
            ax.set_title(_wrap(title), fontsize=7)
    fig.tight_layout()
    path = path or out / "contact_sheet.png"
    fig.savefig(path)
    plt.close(fig)
    return path


def _wrap(text: str, width: int = 40) -> str:
    words, lines, line = text.split(" "), [], ""
    for w in words:
        if line and len(line) + 1 + len(w) > width:
            lines.append(line)
            line = w
        else:
            line = f"{line} {w}".strip()
    return "\n".join(lines + [line])
