"""The compiler driver: load -> resolve -> check -> layout/fuse. `bind` (runtime) makes kernels."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .check import check
from .errors import GraphError
from .load import Locator, read_file, validate
from .plan import Plan, plan
from .resolve import resolve


def compile_data(data: Any, where: Locator | None = None) -> Plan:
    where = where or Locator(None, {})
    problems = []
    try:
        graph = validate(data, where)
    except GraphError as e:
        graph, problems = None, list(e.problems)
    calls, resolve_problems = resolve(data, where)
    problems += resolve_problems
    if problems:
        raise GraphError(problems)
    problems = check(graph, calls, where)
    if problems:
        raise GraphError(problems)
    return plan(graph, calls, where.file)


def compile_file(path: str | Path) -> Plan:
    data, where = read_file(path)
    return compile_data(data, where)
