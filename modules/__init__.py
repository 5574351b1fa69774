"""The module library. Every non-underscore file here (but `api`) defines one module and
registers it on import; input kinds, renderers and data interfaces live in `inputs/`,
`renderers/` and `data_interfaces/`, one file each. Adding a module means adding a
file, or installing a distribution with an entry point in the group `takifx.modules`.
Module authors import only `takifx.modules.api`.
"""

import importlib
import pkgutil

from . import api
from ._registry import load_plugins

_INFRASTRUCTURE = {"api", "inputs", "renderers", "data_interfaces"}

for _info in pkgutil.iter_modules(__path__):
    if not _info.name.startswith("_") and _info.name not in _INFRASTRUCTURE:
        importlib.import_module(f"{__name__}.{_info.name}")
load_plugins()

__all__ = ["api"]
