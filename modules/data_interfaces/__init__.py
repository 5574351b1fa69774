"""Data interfaces: named, typed resources an emitter's modules share (Niagara's DIs),
one registered class a file.

A data interface is a pydantic model (its JSON in `data_interfaces`,
`{"type": "neighbor_grid_3d", ...}`) that makes its runtime storage with
`create(name, capacity)`. The storage's `counters()` report the `stats` the class
declares (with the `loss` sentence of what is lost, warned once). A `shareable` one
may also be declared in the system's `data_interfaces`, shared by the emitters naming it. Defining a subclass
with `type: Literal["name"]` registers it; a plugin adds one with an entry point in
the group `takifx.data_interfaces`.
"""

from __future__ import annotations

import importlib
import pkgutil
from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict

from .._base import Stat
from .._registry import registering
from ..renderers import type_tag

DATA_INTERFACES: dict[str, type["DataInterface"]] = {}


class DataInterface(BaseModel):
    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)
    source: ClassVar[str] = "built-in"
    stats: ClassVar[dict[str, Stat]] = {}
    shareable: ClassVar[bool] = False
    """may it be a system-level data interface, shared by emitters? Its storage then
    has `view(base, capacity)`: what one emitter, whose particle i is at base + i, sees"""

    @classmethod
    def __pydantic_init_subclass__(cls, **kw: Any) -> None:
        super().__pydantic_init_subclass__(**kw)
        tag = type_tag(cls)
        if tag is not None:
            with registering(DATA_INTERFACES, tag, cls, "data interface") as source:
                cls.source = source

    def cell_count(self) -> int:
        """Cells it allocates (checked against limits.grid_cells); 0 if none."""
        return 0

    def memory_bytes(self, capacity: int) -> int:
        """Bytes its storage takes for `capacity` particles (validate's memory estimate)."""
        return 0

    def create(self, name: str, capacity: int) -> Any:
        """The runtime storage (Taichi fields) for an emitter of `capacity` particles;
        it has `counters() -> {stat: value}` for the declared stats."""
        raise NotImplementedError


for _info in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_info.name}")
