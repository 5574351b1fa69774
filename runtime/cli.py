"""The `takifx` command (DESIGN "CLI"). A graph problem prints its places and exits 2."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer

from takifx.graph import GraphError, compile_file, describe

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="takifx: particle systems as JSON graphs, compiled to Taichi, shown in Rerun.")

EXIT_GRAPH = 2


def _fail(e: GraphError) -> None:
    for p in e.problems:
        typer.echo(str(p), err=True)
    n = len(e.problems)
    typer.echo(f"{n} problem{'s' if n != 1 else ''}; nothing was run.", err=True)
    raise typer.Exit(EXIT_GRAPH)


BIND = typer.Option("127.0.0.1", "--bind", help="address the web viewer serves on")
OUTSIDE = typer.Option(False, "--allow-outside-paths",
                       help="let the graph reference files outside its folder")
MAX_MEMORY = typer.Option(None, "--max-memory", min=1, metavar="MB",
                          help="memory budget the graph is checked against (default: "
                               "TAKIFX_MAX_MEMORY, else the memory available)")


def _plan(graph: Path, allow_outside: bool = False, max_memory: Optional[int] = None):
    import os

    from takifx.modules.api import PLUGIN_PROBLEMS

    if max_memory is not None:  # reloads in preview read it too
        os.environ["TAKIFX_MAX_MEMORY"] = str(max_memory)
    for problem in PLUGIN_PROBLEMS:  # a broken plugin is said, once, and changes nothing else
        typer.echo(f"warning: {problem}", err=True)
    try:
        return compile_file(graph, allow_outside_paths=allow_outside)
    except GraphError as e:
        _fail(e)


def file_name(name: str) -> str:
    """A system name (free text) as a file name in the working folder: letters, digits,
    '-', '_' and inner dots kept, anything else '_' (no path separators, no '..')."""
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in name).strip(".")
    return safe[:100] or "takifx"


def _simulation(plan, arch: str, seed):
    """The Simulation of a plan; a module that breaks the module contract (a plugin's bug)
    is said in one line, naming its file, not as a traceback."""
    from takifx.runtime.bind import ModuleError
    from takifx.runtime.simulation import Simulation

    try:
        return Simulation(plan, arch=arch, seed=seed)
    except ModuleError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(1) from None


@app.command()
def validate(graph: Path = typer.Argument(..., help="system graph JSON"),
             allow_outside: bool = OUTSIDE, max_memory: Optional[int] = MAX_MEMORY) -> None:
    """Check a graph: exit 0, or print every problem with its place and exit 2."""
    plan = _plan(graph, allow_outside, max_memory)
    typer.echo(f"{graph}: ok ({len(plan.emitters)} emitter(s))")


@app.command()
def explain(graph: Path = typer.Argument(..., help="system graph JSON"),
            allow_outside: bool = OUTSIDE, max_memory: Optional[int] = MAX_MEMORY) -> None:
    """Print the compiled plan: stages, kernels, attributes, reads and writes."""
    typer.echo(describe(_plan(graph, allow_outside, max_memory)))


@app.command()
def schema() -> None:
    """Print the JSON Schema of the graph format (point "$schema" at it)."""
    from takifx.graph.schema import json_schema

    typer.echo(json.dumps(json_schema(), indent=2))


@app.command()
def modules() -> None:
    """List the module library with each module's stages, inputs and defaults."""
    from takifx.graph.schema import module_table

    typer.echo(module_table())


@app.command()
def inputs() -> None:
    """List the input kinds and helpers an input may take, with their own arguments."""
    from takifx.graph.schema import input_table

    typer.echo(input_table())


@app.command()
def run(
    graph: Path = typer.Argument(..., help="system graph JSON"),
    frames: int = typer.Option(240, "--frames", min=0, help="frames to simulate"),
    arch: str = typer.Option("cpu", "--arch", help="cpu, gpu, or a Taichi backend name"),
    seed: Optional[int] = typer.Option(None, "--seed", help="override the graph's seed"),
    rrd: Optional[Path] = typer.Option(None, "--rrd", help="write a Rerun recording here"),
    spawn: bool = typer.Option(False, "--spawn", help="stream to a new native viewer"),
    connect: Optional[str] = typer.Option(None, "--connect", help="stream to a running viewer"),
    usd: Optional[Path] = typer.Option(None, "--usd", help="also bake the particles to USD"),
    web: bool = typer.Option(False, "--web", help="serve a web viewer (prints its URL)"),
    bind: str = BIND,
    allow_outside: bool = OUTSIDE,
    max_memory: Optional[int] = MAX_MEMORY,
) -> None:
    """Simulate GRAPH for N frames and record it for Rerun (and/or bake it to USD).
    With --web the viewer keeps serving after the run until Ctrl-C."""
    from takifx.runtime.recorder import Recorder, has_display, open_command

    plan = _plan(graph, allow_outside, max_memory)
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
    _loop(sim, sinks, frames)
    for sink in sinks:
        sink.close()
    for name in sim.emitter_names:
        s = sim.stats(name)
        shown = [f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in s.items()
                 if k not in ("ms", "spawned", "died") and "/" not in k]
        typer.echo(f"{name}: " + " ".join(shown))
    if usd is not None:
        typer.echo(f"wrote {usd} ({frames} frames, metersPerUnit 0.01, z up)")
    if rrd is not None:
        typer.echo(f"wrote {rrd} ({frames} frames, arch {sim.arch}); open it with:\n"
                   f"  {open_command(rrd)}")
    if viewer is not None:
        _serve_until_interrupted(viewer)


@app.command()
def preview(
    graph: Path = typer.Argument(..., help="system graph JSON; re-loaded on every save"),
    frames: Optional[int] = typer.Option(None, "--frames", min=1, help="stop after N frames"),
    arch: str = typer.Option("cpu", "--arch", help="cpu, gpu, or a Taichi backend name"),
    seed: Optional[int] = typer.Option(None, "--seed", help="override the graph's seed"),
    rrd: Optional[Path] = typer.Option(None, "--rrd", help="record to this file"),
    spawn: bool = typer.Option(False, "--spawn", help="stream to a new native viewer"),
    connect: Optional[str] = typer.Option(None, "--connect", help="stream to a running viewer"),
    realtime: bool = typer.Option(True, "--realtime/--no-realtime", help="pace at fixed_dt"),
    web: bool = typer.Option(False, "--web", help="serve a web viewer (prints its URL)"),
    bind: str = BIND,
    allow_outside: bool = OUTSIDE,
    max_memory: Optional[int] = MAX_MEMORY,
) -> None:
    """Run GRAPH live: value edits apply in place, structural edits recompile, bad saves
    are reported while the last good graph keeps running."""
    from takifx.runtime.preview import Live
    from takifx.runtime.recorder import Recorder, has_display

    plan = _plan(graph, allow_outside, max_memory)
    if spawn and not has_display():
        typer.echo("--spawn needs a display and none was found; use --rrd OUT.rrd", err=True)
        raise typer.Exit(1)
    if rrd is None and connect is None and not spawn and not web:
        spawn, web = has_display(), not has_display()  # native viewer, else the web one
    sim = _simulation(plan, arch, seed)
    viewer = _web_viewer(bind) if web else None
    rec = Recorder(sim, rrd=rrd, spawn=spawn, connect=connect, web=viewer)
    live = Live(graph, sim, rec, say=lambda t: typer.echo(t), allow_outside=allow_outside)
    try:
        live.run(frames=frames, realtime=realtime)
    finally:
        rec.close()
        if viewer is not None:
            viewer.close()


def _web_viewer(bind: str):
    from takifx.runtime.web import WebViewer

    viewer = WebViewer(bind)
    typer.echo(f"web viewer: {viewer.url}\n  listening on {viewer.listening}")
    return viewer


def _serve_until_interrupted(viewer) -> None:
    import time

    typer.echo("serving the web viewer; Ctrl-C stops")
    try:
        while viewer.proc.poll() is None:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.close()


def _loop(sim, sinks, frames: int) -> None:
    def frame():
        sim.step()
        for sink in sinks:
            sink.log_frame()

    if sys.stderr.isatty():
        from rich.progress import Progress

        with Progress(transient=True) as bar:
            task = bar.add_task("simulating", total=frames)
            for _ in range(frames):
                frame()
                bar.advance(task)
        return
    for _ in range(frames):
        frame()


def main() -> None:
    app()


if __name__ == "__main__":
    main()
