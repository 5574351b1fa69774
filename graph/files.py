"""Files a graph names — parents, module and dynamic-input scripts, meshes, vector
fields — confined to the graph's folder and the library folders.

A name is relative to the file that writes it. It is resolved with symlinks followed
and must land inside one of the roots (the graph's folder, a library folder): `..` out
of them and a link inside pointing elsewhere are refused, and so is an absolute path,
before anything is opened. `allow_outside` (`--allow-outside-paths`) lifts both rules.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

ALLOW = "allow it with --allow-outside-paths"


class Outside(ValueError):
    """A name that leaves the roots; the message says which rule it breaks."""


def confine(rel: str, base: Path, roots: Iterable[str | Path], allow_outside: bool,
            written: str | None = None) -> Path:
    """The real path `rel` names from folder `base`, inside one of `roots`; Outside where
    it is not (saying `written`, the name as its file writes it, where given). OSError,
    RuntimeError or ValueError where it cannot be a path at all (a NUL byte, a loop)."""
    name = written or rel
    if not allow_outside and Path(rel).is_absolute():
        raise Outside(f"{name!r} is an absolute path; name it relative to the file that uses "
                      f"it ({ALLOW})")
    p = (base / rel).resolve()
    if not allow_outside and not any(p.is_relative_to(Path(r).resolve()) for r in roots):
        raise Outside(f"{name!r} is outside the graph's folder and the library folders (it "
                      f"leads to {p}; {ALLOW}, or put its folder on the library path)")
    return p


def is_file(p: Path) -> bool:
    """Whether `p` is a file; False where it cannot be looked at (a name too long)."""
    try:
        return p.is_file()
    except (OSError, ValueError):
        return False
