"""The `takifx` command (DESIGN "CLI"). A graph problem prints its places and exits 2."""

from __future__ import annotations

import contextlib
import enum
import json
import signal
import sys
from pathlib import Path
from typing import Optional

import typer

from takifx.graph import GraphError, compile_file, describe

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="takifx: particle systems as JSON graphs, compiled to Taichi, shown in Rerun.")

EXIT_GRAPH = 2


def _version(value: bool) -> None:
    if value:
        import takifx

        typer.echo(f"takifx {takifx.__version__}")
        raise typer.Exit()


@app.callback()
def _main(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="print the version and exit")) -> None:
    """takifx: particle systems as JSON graphs, compiled to Taichi, shown in Rerun."""


def _fail(e: GraphError) -> None:
    for p in e.problems:
        typer.echo(str(p), err=True)
    n = len(e.problems)
    typer.echo(f"{n} problem{'s' if n != 1 else ''}; nothing was run.", err=True)
    raise typer.Exit(EXIT_GRAPH)


class Arch(str, enum.Enum):
    cpu, gpu, cuda, vulkan, metal, opengl, x64, arm64 = (
        "cpu", "gpu", "cuda", "vulkan", "metal", "opengl", "x64", "arm64")


ARCH = typer.Option(Arch.cpu, "--arch", case_sensitive=False, envvar="TAKIFX_ARCH",
                    help="cpu, gpu (CUDA, Vulkan or Metal, whichever works) or a Taichi "
                         "backend (`takifx doctor` lists this machine's)")
BIND = typer.Option("127.0.0.1", "--bind", help="address the web viewer serves on")
OUTSIDE = typer.Option(False, "--allow-outside-paths",
                       help="let the graph name files outside its folder and the library "
                            "folders, or by an absolute path")
LIBRARY = typer.Option([], "--library", metavar="DIR",
                       help="a folder of parent emitters and module scripts (repeatable; "
                            "searched after the graph's folder, before TAKIFX_LIBRARY)")
MAX_MEMORY = typer.Option(None, "--max-memory", min=1, metavar="MB",
                          help="memory budget the graph is checked against (default: "
                               "TAKIFX_MAX_MEMORY, else the memory available)")


def _plan(graph: Path, allow_outside: bool = False, max_memory: Optional[int] = None,
          library: Optional[list[Path]] = None, first: bool = True):
    """The checked plan of `graph` (every problem said, exit 2); `first`: the command's
    first graph, which puts --library on the library path and says broken plugins."""
    import os

    from takifx.modules.api import PLUGIN_PROBLEMS

    if max_memory is not None:  # reloads in preview read it too
        os.environ["TAKIFX_MAX_MEMORY"] = str(max_memory)
    if first:  # the library path, and a broken plugin said once (it changes nothing else)
        use_library(library)
        for problem in PLUGIN_PROBLEMS:
            typer.echo(f"warning: {problem}", err=True)
    from takifx.graph.plan import lint

    try:
        plan = compile_file(graph, allow_outside_paths=allow_outside)
    except GraphError as e:
        _fail(e)
    for warning in lint(plan):
        typer.echo(f"warning: {warning}", err=True)
    return plan


def use_library(library: Optional[list[Path]]) -> None:
    """--library folders go first on the library path (TAKIFX_LIBRARY), which every
    later compile in this process reads (preview's reloads, a wedge's variants)."""
    import os

    if library:
        old = os.environ.get("TAKIFX_LIBRARY", "")
        os.environ["TAKIFX_LIBRARY"] = os.pathsep.join(
            [str(Path(d).resolve()) for d in library] + ([old] if old else []))


def file_name(name: str) -> str:
    """A system name (free text) as a file name in the working folder: letters, digits,
    '-', '_' and inner dots kept, anything else '_' (no path separators, no '..')."""
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in name).strip(".")
    return safe[:100] or "takifx"


def _simulation(plan, arch: str, seed, headroom: bool = False):
    """The Simulation of a plan; a module that breaks the module contract (a plugin's bug)
    is said in one line, naming its file, not as a traceback. `headroom`: room for a
    capacity edit in place (preview)."""
    from takifx.runtime.bind import ModuleError
    from takifx.runtime.simulation import Simulation

    try:
        return Simulation(plan, arch=getattr(arch, "value", arch), seed=seed, headroom=headroom)
    except ModuleError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(1) from None
    except (RuntimeError, MemoryError) as e:  # Taichi's allocation at raised limits
        if not isinstance(e, MemoryError) and "alloc" not in str(e).lower():
            raise
        typer.echo(f"error: {allocation_failed(plan, e)}", err=True)
        raise typer.Exit(1) from None


def allocation_failed(plan, e: Exception) -> str:
    """One line for a failed allocation: the size asked for and the graph's need."""
    import re

    from takifx.graph.check import memory_needed

    asked = re.search(r"\((\d+) B\)", str(e))
    need = sum(n for n, _, _ in memory_needed(plan))
    return (f"could not allocate the simulation's fields"
            + (f": {int(asked.group(1)) / 1e9:.1f} GB asked for" if asked else "")
            + f" (the graph needs at least {need / 1e9:.1f} GB); lower a capacity or run "
              f"where more memory is free")


@app.command()
def validate(graphs: list[Path] = typer.Argument(..., help="system graph JSON files"),
             allow_outside: bool = OUTSIDE, max_memory: Optional[int] = MAX_MEMORY,
             library: list[Path] = LIBRARY) -> None:
    """Check graphs (an asset folder in one process: `takifx validate assets/*.json`):
    each is said ok, or its every problem with its place; exit 0 when all are ok, else 2
    after the last."""
    failed = 0
    for k, graph in enumerate(graphs):
        try:
            plan = _plan(graph, allow_outside, max_memory, library, first=not k)
        except typer.Exit as e:
            if e.exit_code != EXIT_GRAPH or len(graphs) == 1:
                raise
            failed += 1
            continue
        typer.echo(f"{graph}: ok ({len(plan.emitters)} emitter(s))")
    if failed:
        typer.echo(f"{failed} of {len(graphs)} graphs failed.", err=True)
        raise typer.Exit(EXIT_GRAPH)


@app.command()
def explain(graph: Path = typer.Argument(..., help="system graph JSON"),
            allow_outside: bool = OUTSIDE, max_memory: Optional[int] = MAX_MEMORY,
            library: list[Path] = LIBRARY) -> None:
    """Print the compiled plan: stages, kernels, attributes, reads and writes."""
    typer.echo(describe(_plan(graph, allow_outside, max_memory, library)))


@app.command()
def schema(out: Optional[Path] = typer.Option(None, "-o", "--output",
                                              help="write it to this file"),
           library: list[Path] = LIBRARY) -> None:
    """Print the JSON Schema of the graph format (point "$schema" at it); with --library,
    the module scripts found there are calls with their inputs."""
    from takifx.graph.reuse import library_scripts
    from takifx.graph.schema import json_schema

    scripts = library_scripts([Path(d).resolve() for d in library]) if library else None
    text = json.dumps(json_schema(scripts), indent=2) + "\n"
    if out is None:
        typer.echo(text, nl=False)
    else:
        out.write_text(text)
        typer.echo(f"wrote {out}")


@app.command()
def modules(library: list[Path] = LIBRARY) -> None:
    """List the module library with each module's stages, inputs and defaults, then the
    module and dynamic-input scripts on the library path (--library, TAKIFX_LIBRARY,
    plugins)."""
    from takifx.graph.reuse import library_path, library_scripts
    from takifx.graph.schema import default_text, module_table

    typer.echo(module_table())
    for s in library_scripts(library_path(library)):
        typer.echo(f"\n{s['name']}  [{s['kind']}]  ({s['file']})")
        if s["doc"]:
            typer.echo(f"    {s['doc']}")
        for name, spec in s["inputs"].items():
            spec = spec if isinstance(spec, dict) else {}
            rng = "" if "min" not in spec and "max" not in spec else \
                f" in [{spec.get('min', '-inf')}, {spec.get('max', 'inf')}]"
            default = default_text(spec["default"]) if "default" in spec else "required"
            typer.echo(f"    {name:<28} {spec.get('type', 'any'):<6} {default}{rng}"
                       f"{'  ' + spec['unit'] if spec.get('unit') else ''}"
                       f"{'  ' + spec['doc'] if spec.get('doc') else ''}")


@app.command()
def inputs() -> None:
    """List the input kinds and helpers an input may take, with their own arguments."""
    from takifx.graph.schema import input_table

    typer.echo(input_table())


@app.command()
def run(
    graph: Path = typer.Argument(..., help="system graph JSON"),
    frames: int = typer.Option(240, "--frames", min=0, help="frames to simulate"),
    arch: Arch = ARCH,
    seed: Optional[int] = typer.Option(None, "--seed", help="override the graph's seed"),
    rrd: Optional[Path] = typer.Option(None, "--rrd", help="write a Rerun recording here"),
    spawn: bool = typer.Option(False, "--spawn", help="stream to a new native viewer"),
    connect: Optional[str] = typer.Option(None, "--connect", help="stream to a running viewer"),
    usd: Optional[Path] = typer.Option(None, "--usd", help="also bake the particles to USD"),
    web: bool = typer.Option(False, "--web", help="serve a web viewer (prints its URL)"),
    bind: str = BIND,
    allow_outside: bool = OUTSIDE,
    max_memory: Optional[int] = MAX_MEMORY,
    library: list[Path] = LIBRARY,
) -> None:
    """Simulate GRAPH for N frames and record it for Rerun (and/or bake it to USD).
    With --web the viewer keeps serving after the run until Ctrl-C."""
    from takifx.runtime.recorder import Recorder, has_display, open_command

    plan = _plan(graph, allow_outside, max_memory, library)
    if spawn and not has_display():
        typer.echo("--spawn needs a display and none was found; use --rrd OUT.rrd", err=True)
        raise typer.Exit(1)
    if rrd is None and not spawn and connect is None and usd is None and not web:
        rrd = Path(f"{file_name(plan.graph.name)}.rrd")
    sim = _simulation(plan, arch, seed)
    viewer = _web_viewer(bind) if web else None
    sinks = []
    if rrd is not None or spawn or connect is not None or viewer is not None:
        sinks.append(Recorder(sim, rrd=rrd, spawn=spawn, connect=connect, web=viewer))
        sinks[0].log_text(f"takifx run {graph} --frames {frames} (arch {sim.arch}, seed {sim.seed})")
    if usd is not None:
        from takifx.runtime.usd import UsdBake

        sinks.append(UsdBake(sim, usd))
    done = [0]
    with interrupts(between_frames=True) as got:
        _loop(sim, sinks, frames, done, got)
    _close(sinks)
    wrote = [str(f) for f in (rrd, usd) if f is not None]
    if got["signal"]:
        typer.echo(f"interrupted ({got['signal']}) after frame {done[0]} of {frames}; "
                   + (f"wrote {', '.join(wrote)} (valid, frames 1-{done[0]})" if wrote
                      else "nothing was written"), err=True)
        if viewer is not None:
            viewer.close()
        raise typer.Exit(128 + signal.Signals[got["signal"]])  # the shell's code: 130, 143
    for name in sim.emitter_names:
        s = sim.stats(name)
        shown = [f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in s.items()
                 if k not in ("ms", "spawned", "died") and "/" not in k]
        typer.echo(f"{name}: " + " ".join(shown))
    if usd is not None:
        typer.echo(f"wrote {usd} ({frames} frames, metersPerUnit 0.01, z up)")
    if rrd is not None:
        typer.echo(f"wrote {rrd} ({frames} frames, arch {sim.arch}); open it with:\n"
                   f"  {open_command(rrd)}" + ("" if has_display() else
                   "   (needs a display; here, serve it to a browser with:\n"
                   f"  {open_command(rrd, web=True)} )"))
    if viewer is not None:
        _serve_until_interrupted(viewer)


@app.command()
def preview(
    graph: Path = typer.Argument(..., help="system graph JSON; re-loaded on every save"),
    frames: Optional[int] = typer.Option(None, "--frames", min=1, help="stop after N frames"),
    arch: Arch = ARCH,
    seed: Optional[int] = typer.Option(None, "--seed", help="override the graph's seed"),
    rrd: Optional[Path] = typer.Option(None, "--rrd", help="record to this file"),
    spawn: bool = typer.Option(False, "--spawn", help="stream to a new native viewer"),
    connect: Optional[str] = typer.Option(None, "--connect", help="stream to a running viewer"),
    realtime: bool = typer.Option(True, "--realtime/--no-realtime", help="pace at fixed_dt"),
    web: bool = typer.Option(False, "--web", help="serve a web viewer (prints its URL)"),
    bind: str = BIND,
    allow_outside: bool = OUTSIDE,
    max_memory: Optional[int] = MAX_MEMORY,
    library: list[Path] = LIBRARY,
) -> None:
    """Run GRAPH live: value edits apply in place, structural edits recompile, bad saves
    are reported while the last good graph keeps running; a save of a parent or a module
    script it uses reloads it too."""
    from takifx.runtime.preview import Live
    from takifx.runtime.recorder import Recorder, has_display

    plan = _plan(graph, allow_outside, max_memory, library)
    if spawn and not has_display():
        typer.echo("--spawn needs a display and none was found; use --rrd OUT.rrd", err=True)
        raise typer.Exit(1)
    if rrd is None and connect is None and not spawn and not web:
        spawn, web = has_display(), not has_display()  # native viewer, else the web one
    sim = _simulation(plan, arch, seed, headroom=True)
    viewer = _web_viewer(bind) if web else None
    rec = Recorder(sim, rrd=rrd, spawn=spawn, connect=connect, web=viewer)
    live = Live(graph, sim, rec, say=lambda t: typer.echo(t), allow_outside=allow_outside)
    try:
        with interrupts() as got:
            live.run(frames=frames, realtime=realtime)
    finally:
        _close([rec])
        if viewer is not None:
            viewer.close()
    if got["signal"]:
        typer.echo(f"preview stopped ({got['signal']}) after frame {sim.frame}"
                   + (f"; wrote {rrd}" if rrd is not None else ""), err=True)
        raise typer.Exit(128 + signal.Signals[got["signal"]])  # the shell's code: 130, 143


@app.command()
def wedge(
    graph: Path = typer.Argument(..., help="system graph JSON"),
    set_: list[str] = typer.Option([], "--set", metavar="PATH=VALUES",
                                   help="an axis: User.Name, an input's JSON path "
                                        "(emitters.Spheres.particle_update[3].static_friction) "
                                        "or frames, = a list (1,2,4), a range a:b:n or both"),
    seeds: Optional[str] = typer.Option(None, "--seeds", help="seeds: 1-8, 1,5,9 (default: "
                                        "the graph's)"),
    frames: int = typer.Option(240, "--frames", min=0, help="frames per variant"),
    out: Optional[Path] = typer.Option(None, "--out", help="folder for the variants and the "
                                       "table (default: <graph file name>_wedge)"),
    zip_: bool = typer.Option(False, "--zip", help="zip the axes (equal lengths) instead of "
                              "taking their product; seeds still multiply"),
    threads: int = typer.Option(1, "--threads", min=1, help="CPU threads (Ray CPUs) per variant"),
    ray: Optional[str] = typer.Option(None, "--ray", metavar="ADDRESS",
                                      help="run on this Ray cluster (default: RAY_ADDRESS, "
                                           "else a local Ray on every core)"),
    ship: Optional[bool] = typer.Option(None, "--ship/--no-ship",
                                        help="upload the graph's folder to the cluster "
                                             "(default: with --ray or RAY_ADDRESS)"),
    usd: bool = typer.Option(False, "--usd", help="also bake each variant to USD"),
    sheet_frames: Optional[str] = typer.Option(None, "--sheet-frames", metavar="F,F",
                                               help="frames the contact sheet shows "
                                                    "(default: the last)"),
    sheet: bool = typer.Option(True, "--sheet/--no-sheet", help="draw contact_sheet.png"),
    arch: Arch = ARCH,
    allow_outside: bool = OUTSIDE,
    library: list[Path] = LIBRARY,
) -> None:
    """Run variants of GRAPH (a product of --set axes and --seeds) as Ray tasks: each
    writes its .rrd, graph.json, particles and stats into OUT, and OUT/wedge.parquet
    (+ .csv) gets a row per variant. Re-running skips the variants already done."""
    from takifx.runtime.wedge import WedgeError, parse_frames
    from takifx.runtime.wedge import wedge as run_wedge

    out = out or Path(f"{file_name(graph.stem)}_wedge")
    use_library(library)
    counts = {"ok": 0, "unstable": 0, "failed": 0, "resumed": 0}
    bar = None
    if sys.stderr.isatty():
        from rich.progress import Progress

        bar = Progress()

    def progress(row: dict, done: int, total: int) -> None:
        counts[row["status"] if row["status"] in counts else "failed"] += 1
        counts["resumed"] += bool(row.get("resumed"))
        how = " (done before)" if row.get("resumed") else (
            f" in {row['wall_s']:.1f} s" if row.get("wall_s") else "")
        line = f"[{done}/{total}] variant {row['variant']} {row['status']}{how}: {row['label']}"
        if row.get("error"):
            line += f"\n    {row['error']}"
        if bar is None:
            typer.echo(line, err=True)
            return
        if not bar.tasks:
            bar.add_task("variants", total=total)
        bar.update(bar.tasks[0].id, completed=done)
        if row["status"] != "ok":  # a terminal shows the bar, and what went wrong
            bar.console.print(line, markup=False, highlight=False)

    from takifx.modules.api import PLUGIN_PROBLEMS

    for problem in PLUGIN_PROBLEMS:
        typer.echo(f"warning: {problem}", err=True)
    try:
        sheet_at = None if sheet_frames is None else parse_frames(sheet_frames)
        with contextlib.ExitStack() as stack:
            if bar is not None:
                stack.enter_context(bar)
            got = stack.enter_context(interrupts())
            table = run_wedge(graph, set_, seeds, frames, out, ray, zip_axes=zip_, threads=threads,
                              arch=arch.value, usd=usd, sheet_frames=sheet_at, sheet=sheet,
                              ship=ship, allow_outside_paths=allow_outside, progress=progress)
    except GraphError as e:
        _fail(e)
    except WedgeError as e:
        for p in e.problems:
            typer.echo(p, err=True)
        typer.echo("nothing was run.", err=True)
        raise typer.Exit(EXIT_GRAPH) from None
    if got["signal"]:
        typer.echo(f"interrupted ({got['signal']}): {counts['ok']} variant(s) finished and kept "
                   f"in {out}; the same command resumes", err=True)
        raise typer.Exit(128 + signal.Signals[got["signal"]])
    wrote = [out / "wedge.parquet", out / "wedge.csv"] + (
        [out / "contact_sheet.png"] if sheet else [])
    typer.echo(f"{table.num_rows} variant(s): {counts['ok']} ok"
               + (f" ({counts['resumed']} done before)" if counts["resumed"] else "")
               + (f", {counts['unstable']} unstable (NaN)" if counts["unstable"] else "")
               + f", {counts['failed']} failed; wrote {', '.join(map(str, wrote))}")
    if counts["failed"]:
        raise typer.Exit(1)


def _web_viewer(bind: str):
    from takifx.runtime.web import WebViewer

    viewer = WebViewer(bind)
    typer.echo(f"web viewer: {viewer.url}\n  listening on {viewer.listening}")
    return viewer


def _serve_until_interrupted(viewer) -> None:
    import time

    typer.echo("serving the web viewer; Ctrl-C stops")
    try:
        with interrupts() as got:
            while viewer.proc.poll() is None:
                time.sleep(0.5)
    finally:
        viewer.close()
    if got["signal"]:
        typer.echo(f"stopped serving the web viewer ({got['signal']})", err=True)


@contextlib.contextmanager
def interrupts(between_frames: bool = False):
    """Ctrl-C (SIGINT) and SIGTERM end a run the same way, closing its sinks; yields a
    dict whose "signal" names the one that came. `between_frames`: the first signal is
    noted and honoured at the next frame boundary (check_interrupt), so every sink
    holds the same frames; a second one interrupts at once. Either way a signal that
    is not answered within watchdog.GRACE seconds (a long kernel holds the interpreter)
    ends the process (runtime/watchdog.py)."""
    from takifx.runtime import watchdog

    got = {"signal": None}

    def on_signal(signum, frame):
        first = got["signal"] is None
        got["signal"] = signal.Signals(signum).name
        if not (between_frames and first):
            watchdog.leaving()  # answered: the clean-up may take its time
            raise KeyboardInterrupt

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with watchdog.watching():  # ends the process if a long kernel keeps the handler out
            yield got
    except KeyboardInterrupt:
        got["signal"] = got["signal"] or "SIGINT"
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def check_interrupt(got: dict) -> None:
    if got["signal"]:
        raise KeyboardInterrupt


def _loop(sim, sinks, frames: int, done: list[int], got: dict) -> None:
    """Step and record `frames` frames (done[0]: how many every sink has); progress on a
    terminal as a bar, otherwise a line after the first frame (with the compile time)
    and every 10% or 10 s."""
    import time

    from takifx.runtime import watchdog

    def frame():
        watchdog.frame(done[0] + 1)
        sim.step()
        for sink in sinks:
            sink.log_frame()
        done[0] += 1
        watchdog.frame(None)
        check_interrupt(got)

    if sys.stderr.isatty():
        from rich.progress import Progress

        with Progress() as bar:
            task = bar.add_task("simulating", total=frames)
            for _ in range(frames):
                frame()
                bar.advance(task)
        return
    t0 = last = time.perf_counter()
    every = max(1, frames // 10)
    for k in range(1, frames + 1):
        frame()
        now = time.perf_counter()
        if k == 1:
            typer.echo(f"frame 1/{frames}: compiled and ran in {sim.compile_seconds:.1f} s",
                       err=True)
            t0 = last = now
        elif k % every == 0 or now - last > 10.0:
            ms = (now - t0) * 1e3 / (k - 1)
            typer.echo(f"frame {k}/{frames} ({100 * k // frames}%), {ms:.1f} ms/frame", err=True)
            last = now


def _close(sinks) -> None:
    for sink in sinks:
        try:
            sink.close()
        except Exception as e:  # one sink failing must not lose the others' files
            typer.echo(f"warning: closing {type(sink).__name__} failed: {e}", err=True)


@app.command()
def doctor() -> None:
    """The backends this machine has: which --arch values run, on what device, and what
    --arch gpu picks (each tried in a process of its own)."""
    import os

    from takifx.runtime import backend

    from concurrent.futures import ThreadPoolExecutor

    taichi = ".".join(map(str, backend.ti.__version__))
    typer.echo(f"takifx {__import__('takifx').__version__}, Taichi {taichi}, "
               f"{os.cpu_count()} CPU cores")
    arches = ("cpu",) + backend.GPU_BACKENDS + ("gpu",)
    with ThreadPoolExecutor(len(arches)) as pool:  # each probe is a process of its own
        found = list(pool.map(lambda a: backend.probe(a, timeout=60.0), arches))
    for arch, got in zip(arches, found):
        if got["problem"]:
            typer.echo(f"  --arch {arch:7s} no: {got['problem']}")
            continue
        where = f" on {got['device']}" if got["device"] else ""
        note = " (a software driver: slower than --arch cpu)" if got["software"] else ""
        typer.echo(f"  --arch {arch:7s} runs {got['runs']}{where}{note}")


def main() -> None:
    app()


if __name__ == "__main__":
    main()
