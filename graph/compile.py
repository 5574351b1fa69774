"""The compiler driver: load -> resolve -> check -> layout/fuse. `bind` (runtime) makes kernels."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Iterable

from pydantic import ValidationError

from .check import check, check_emitters, memory_problems, user_kinds
from .errors import GraphError
from .load import MAX_FILE_BYTES, Locator, check_size, decode, read_bytes, read_json, scan, validate
from .model import Emitter, SystemGraph
from .plan import Plan, plan
from .resolve import resolve
from .reuse import expand


def compile_data(data: Any, where: Locator | None = None, allow_outside_paths: bool = False,
                 library: Iterable[str | Path] = ()) -> Plan:
    """Parsed JSON -> a Plan ready to bind, or GraphError with every problem, each placed
    (`where` maps key paths to lines; files the graph names resolve against its file).
    Parents and module scripts are found next to the file that names them, then on the
    `library` path (graph/reuse.py); `Plan.dependencies` lists the files they came from."""
    where = where or Locator(None, {})
    problems = scan(data, where)
    if problems:  # non-finite numbers, lone surrogates, deep nesting: nothing else reads it
        raise GraphError(problems)
    data, where, dependencies, problems = expand(data, where, allow_outside_paths, library)
    if problems:
        raise GraphError(problems)
    if dependencies:  # what the parents and scripts brought in is scanned like the graph
        problems = scan(data, where)
        if problems:
            raise GraphError(problems)
    try:
        graph = validate(data, where)
    except GraphError as e:
        graph, problems = None, list(e.problems)
    calls, resolve_problems = resolve(data, where)
    problems += resolve_problems
    # Dataflow too, on what validated: every problem of the file in one run (reads that a
    # call in error would have written are not reported).
    if graph is None:
        problems += _check_valid_parts(data, calls, where, allow_outside_paths)
    else:
        problems += check(graph, calls, where, allow_outside_paths)
    if problems:
        raise GraphError(problems)
    p = plan(graph, calls, where.file, allow_outside_paths)
    problems = memory_problems(p, where)
    if problems:
        raise GraphError(problems)
    if dependencies:
        p = dataclasses.replace(p, dependencies=tuple(dependencies), flat=data,
                                sources=_sources(p, where), roots=where.roots)
    return p


def _sources(p: Plan, where: Locator) -> dict:
    """{call loc: (where its text is: "file:line path", the module script it came from or
    None)} for the calls a parent or a module script brought in (explain, the viewer)."""
    out = {}
    for em in p.emitters:
        for call in em.calls():
            if call.module.builtin:
                continue
            got = where.problem(call.loc, "")
            if got.file == where.file and not got.via:
                continue
            at = f"{Path(got.file).name if got.file else '<graph>'}:{got.line} {got.path}"
            script = next((v.rsplit(" ", 1)[-1] for v in reversed(got.via)
                           if " uses module script " in v), None)
            out[call.loc] = (at, script)
    return out


def _check_valid_parts(data: Any, calls, where: Locator, allow_outside_paths: bool) -> list:
    """Dataflow problems of the emitters that validate on their own."""
    if not isinstance(data, dict) or not isinstance(data.get("emitters"), list):
        return []
    try:
        stub = {"name": "_", "emitters": [{"name": "_", "capacity": 1}], "user": data.get("user", {})}
        stub_graph = SystemGraph.model_validate(stub)
        users = user_kinds(stub_graph)
    except ValidationError:
        return []
    ok = [(e, em) for e, em in ((e, _repaired(raw)) for e, raw in enumerate(data["emitters"]))
          if em is not None]
    system = data.get("data_interfaces")  # names only: a module naming one is not in error
    return check_emitters(ok, calls, users, where, allow_outside_paths, stub_graph.user,
                          dict.fromkeys(system) if isinstance(system, dict) else {})


def _repaired(raw: Any) -> Emitter | None:
    """An emitter that failed validation with its bad keys set aside (required ones given
    placeholders, a list item's bad field its default), so that its module calls are
    still checked; None if that fails."""
    for _ in range(4):
        if not isinstance(raw, dict):
            return None
        try:
            return Emitter.model_validate(raw)
        except ValidationError as e:
            raw = dict(raw)
            for err in e.errors():
                loc = err["loc"]
                key = loc[0] if loc else None
                items = raw.get(key)
                if key in PLACEHOLDERS:
                    raw[key] = PLACEHOLDERS[key]
                elif len(loc) >= 3 and isinstance(loc[1], int) and err["type"] != "missing" \
                        and isinstance(items, list) and loc[1] < len(items) \
                        and isinstance(items[loc[1]], dict):  # a bad field of a list item:
                    items = list(items)                      # the item takes its default
                    items[loc[1]] = {k: v for k, v in items[loc[1]].items() if k != loc[2]}
                    raw[key] = items
                else:
                    raw.pop(key, None)
    return None


PLACEHOLDERS = {"name": "_", "capacity": 1}


def compile_file(path: str | Path, allow_outside_paths: bool = False,
                 library: Iterable[str | Path] = ()) -> Plan:
    """A graph file -> a Plan (see compile_data); the file is read as UTF-8, at most
    load.MAX_FILE_BYTES."""
    return compile_bytes(read_bytes(path), path, allow_outside_paths, library)


def compile_bytes(raw: bytes, path: str | Path, allow_outside_paths: bool = False,
                  library: Iterable[str | Path] = ()) -> Plan:
    """A graph file's contents as read (by the preview's watcher, at the moment of a save);
    `path` places its problems and resolves the files it references. Its size is
    checked as `compile_file` checks it (a reader may pass at most MAX_FILE_BYTES + 1
    bytes of a larger file: the file's own size is then said)."""
    if len(raw) > MAX_FILE_BYTES:
        try:
            size = max(Path(path).stat().st_size, len(raw))
        except OSError:
            size = len(raw)
        check_size(size, path)
    data, where = read_json(decode(raw, str(path)), str(path))
    return compile_data(data, where, allow_outside_paths, library)
