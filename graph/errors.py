"""Problems with a place: every message a user sees about a graph goes through here."""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from typing import Iterable


@dataclass(frozen=True)
class Problem:
    path: str            # emitters[0].particle_update[1].strength
    message: str
    line: int | None = None    # 1-based
    column: int | None = None  # 1-based
    file: str | None = None
    via: tuple = ()  # the uses that brought this text into the graph (parents, scripts)

    def __str__(self) -> str:
        where = self.file or "<graph>"
        if self.line is not None:
            where += f":{self.line}:{self.column}"
        chain = f" (via {'; '.join(self.via)})" if self.via else ""
        text = f"{where}: {self.path or '(top level)'}: {self.message}{chain}"
        return text.translate(_ONE_LINE)  # a name holding U+2028 must not start a line


# what str.splitlines (and terminals, editors) take for a line break, escaped: one
# problem is one line whatever the names it quotes hold
_ONE_LINE = str.maketrans({c: f"\\u{ord(c):04x}" for c in
                           "\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029"})


class GraphError(Exception):
    """A graph that cannot run. `problems` lists every problem found, each with its place."""

    def __init__(self, problems: Iterable[Problem]):
        self.problems = list(problems)
        super().__init__("\n".join(str(p) for p in self.problems))


def did_you_mean(name: str, known: Iterable[str]) -> str:
    """"; did you mean 'X'?" for the closest other name (never the name itself)."""
    close = difflib.get_close_matches(str(name), [k for k in known if k != name], n=1,
                                      cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def format_path(loc: Iterable) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out
