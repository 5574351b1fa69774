"""Places in a graph's JSON named by a path, as wedges (`--set`) and emitter overrides
(`"set"`) name them: `particle_update[3].static_friction`, `emitters.Spheres.capacity`,
`simulation_stages["Particle Collisions"].modules[0].relaxation_amount`.

A list element is named by its index, by its `name` (emitters, simulation stages) or by
its `module` where exactly one call of that module is in the list.
"""

from __future__ import annotations

import re
from typing import Any

from .errors import did_you_mean, format_path


class PathError(ValueError):
    """A path that names no place; the message says where it stops and what is there."""


_PART = re.compile(r'\[\s*"([^"]*)"\s*\]|\[([^\]]*)\]|([^.\[\]]+)|(\.)')


def parse_path(text: str) -> list:
    """"emitters.Spheres.particle_update[3].x" -> ["emitters", "Spheres",
    "particle_update", 3, "x"]; `["a name"]` quotes a name with dots or brackets."""
    parts: list = []
    pos, dot_at = 0, None  # dot_at: the column of a dot no name has followed yet
    for m in _PART.finditer(text):
        if m.start() != pos:
            break
        quoted, bracket, name, dot = m.groups()
        if dot and (dot_at is not None or not parts):
            raise PathError(f"a dot at column {pos + 1} follows no name")
        pos = m.end()
        if dot:
            dot_at = pos
            continue
        if name is None and dot_at is not None:
            raise PathError(f"the dot at column {dot_at} is followed by a bracket, not a name")
        dot_at = None
        if quoted is not None:
            parts.append(quoted)
        elif bracket is not None:
            b = bracket.strip()
            parts.append(int(b) if re.fullmatch(r"-?\d+", b) else b)
        else:
            parts.append(name)
    if pos != len(text) or not parts:
        raise PathError(f"cannot read the path at column {pos + 1}")
    if dot_at is not None:
        raise PathError(f"the path ends in a dot (column {dot_at})")
    return parts


def place(data: Any, parts: list, new_key: bool = True) -> tuple[Any, Any, tuple]:
    """(container, key, loc) of the place `parts` names in `data`: `loc` is its JSON
    location (indices for list elements). With `new_key`, the last key of an object may
    be absent (an input left at its default)."""
    node: Any = data
    done: list = []
    for k, part in enumerate(parts):
        last = k == len(parts) - 1
        here = format_path(done) or "the graph"
        if isinstance(node, list):
            index = element(node, part, here)
            if last:
                return node, index, (*done, index)
            node = node[index]
            done.append(index)
        elif isinstance(node, dict):
            key = str(part)
            if key not in node and not (last and new_key):
                raise PathError(f"{here} has no {key!r}{did_you_mean(key, node)}")
            if last:
                return node, key, (*done, key)
            node = node[key]
            done.append(key)
        else:
            raise PathError(f"{here} is a value, not an object or a list")
    raise PathError("an empty path")


def element(items: list, part: Any, here: str) -> int:
    """The index in `items` that `part` names (an index, a name or a module)."""
    if isinstance(part, int):
        if not -len(items) <= part < len(items):
            raise PathError(f"{here} has {len(items)} element(s); [{part}] is not one")
        return part % len(items)
    for key in ("name", "module"):
        hits = [i for i, x in enumerate(items) if isinstance(x, dict) and x.get(key) == part]
        if len(hits) == 1:
            return hits[0]
        if len(hits) > 1:
            raise PathError(f"{here} has {len(hits)} elements with {key} {part!r} (at "
                            f"{', '.join(map(str, hits))}); use the index")
    known = [str(x.get("name", x.get("module"))) for x in items if isinstance(x, dict)]
    hint = did_you_mean(str(part), known) or f" (it has {', '.join(known) or 'none'})"
    raise PathError(f"{here} has no element named {part!r}{hint}")
