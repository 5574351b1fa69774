"""The registries of modules and input kinds, and the plugins that add to them.

Built-ins register when their file is imported. Third-party ones come from entry points
in the groups of GROUPS (value `package.module:ClassName`),
loaded once, after the built-ins. A plugin that fails to import, or whose name is
taken, is reported in `PLUGIN_PROBLEMS` (with its distribution) and changes nothing.
"""

from __future__ import annotations

import contextlib
import difflib
from contextvars import ContextVar
from importlib.metadata import entry_points
from typing import Iterable, Iterator

GROUPS = ("takifx.inputs", "takifx.renderers", "takifx.data_interfaces", "takifx.colliders",
          "takifx.modules")
BUILTIN = "built-in"

_loading: ContextVar[str] = ContextVar("takifx_loading", default=BUILTIN)
PLUGIN_PROBLEMS: list[str] = []
_loaded = False


class Clash(RuntimeError):
    """Two registrations under one name."""


def did_you_mean(name: str, known: Iterable[str]) -> str:
    close = difflib.get_close_matches(str(name), list(known), n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


@contextlib.contextmanager
def registering(table: dict, name: str, cls: type, what: str) -> Iterator[str]:
    """Register `cls` as `name` in `table`; yields the source it comes from."""
    source = _loading.get()
    here = f"{source} ({cls.__module__}.{cls.__qualname__})"
    old = table.get(name)
    if old is not None and old is not cls:
        raise Clash(f"{what} {name!r} from {here} clashes with {name!r} from "
                    f"{old.source} ({old.__module__}.{old.__qualname__}); the first is kept")
    yield source
    table[name] = cls


def load_plugins() -> None:
    """Import every entry point of GROUPS once; problems go to PLUGIN_PROBLEMS."""
    global _loaded
    if _loaded:
        return
    _loaded = True
    for group in GROUPS:
        for ep in sorted(entry_points(group=group), key=lambda e: (e.dist.name if e.dist else "", e.name)):
            dist = f"{ep.dist.name} {ep.dist.version}" if ep.dist else ep.value
            token = _loading.set(dist)
            try:
                ep.load()
            except Exception as e:  # a broken plugin must not break the built-ins
                PLUGIN_PROBLEMS.append(f"plugin {dist} ({group}: {ep.name} = {ep.value}) not "
                                       f"loaded: {type(e).__name__}: {e}")
            finally:
                _loading.reset(token)
