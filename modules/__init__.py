"""The module library. Every non-underscore file here defines one module (or helper
input) and registers it on import; adding a module means adding a file."""

import importlib
import pkgutil

from ._base import (
    ATTRIBUTES,
    BOOL,
    ENGINE,
    FLOAT,
    INT,
    REGISTRY,
    VEC3,
    VEC4,
    WIDTH,
    Attribute,
    Block,
    Module,
    ModuleInputs,
    Piece,
)
from ._inputs import HELPERS

for _info in pkgutil.iter_modules(__path__):
    if not _info.name.startswith("_"):
        importlib.import_module(f"{__name__}.{_info.name}")

__all__ = ["ATTRIBUTES", "BOOL", "ENGINE", "FLOAT", "HELPERS", "INT", "REGISTRY", "VEC3", "VEC4",
           "WIDTH", "Attribute", "Block", "Module", "ModuleInputs", "Piece"]
