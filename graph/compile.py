"""The compiler driver: load -> resolve -> check -> layout/fuse. `bind` (runtime) makes kernels."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import ValidationError

from .check import check, check_emitters, user_kinds
from .errors import GraphError
from .load import Locator, read_file, validate
from .model import Emitter, SystemGraph
from .plan import Plan, plan
from .resolve import resolve


def compile_data(data: Any, where: Locator | None = None, allow_outside_paths: bool = False) -> Plan:
    where = where or Locator(None, {})
    problems = []
    try:
        graph = validate(data, where)
    except GraphError as e:
        graph, problems = None, list(e.problems)
    calls, resolve_problems = resolve(data, where)
    problems += resolve_problems
    if graph is None and not resolve_problems:
        problems += _check_valid_parts(data, calls, where)
    if problems:
        raise GraphError(problems)
    problems = check(graph, calls, where, allow_outside_paths)
    if problems:
        raise GraphError(problems)
    return plan(graph, calls, where.file)


def _check_valid_parts(data: Any, calls, where: Locator) -> list:
    """Dataflow problems of the emitters that validate on their own."""
    if not isinstance(data, dict) or not isinstance(data.get("emitters"), list):
        return []
    try:
        stub = {"name": "_", "emitters": [{"name": "_", "capacity": 1}], "user": data.get("user", {})}
        stub_graph = SystemGraph.model_validate(stub)
        users = user_kinds(stub_graph)
    except ValidationError:
        return []
    ok = []
    for e, raw in enumerate(data["emitters"]):
        try:
            ok.append((e, Emitter.model_validate(raw)))
        except ValidationError:
            pass
    return check_emitters(ok, calls, users, where, user_values=stub_graph.user)


def compile_file(path: str | Path, allow_outside_paths: bool = False) -> Plan:
    data, where = read_file(path)
    return compile_data(data, where, allow_outside_paths)
