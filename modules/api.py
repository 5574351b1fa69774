"""takifx.modules.api: the one public API a module (or input kind) is written against.

A module is one file with one `Module` subclass:

    from takifx.modules.api import (PARTICLE_UPDATE, VEC3, Float, Lit, Module,
                                    ModuleInputs, Piece, Range, Vec3, ti)

    class Wind(Module):
        name = "wind_force"                      # the public tag saved graphs use
        stages = frozenset({PARTICLE_UPDATE})
        summary = "a uniform wind"
        writes = {"Particles.PhysicsForce": VEC3}
        optional_reads = {"Particles.PhysicsForce": VEC3}

        class Inputs(ModuleInputs):
            velocity: Vec3 = Lit((100.0, 0.0, 0.0))
            # wind velocity, cm/s (a docstring here becomes the tooltip)

        def build(self, ctx: ModuleContext) -> Piece:
            ...

Everything a module needs is here; the underscore files behind it may change. The
guide with a worked example is docs/modules.md.
"""

from __future__ import annotations

from typing import Any, Callable, Protocol

from ._base import (
    ATTRIBUTES,
    BOOL,
    EMITTER_UPDATE,
    END_OF_FRAME,
    ENGINE,
    FLOAT,
    FLOAT32_MAX,
    FLOAT32_TINY,
    HOST_TIMES,
    INT,
    KINDS,
    PARTICLE_SPAWN,
    PARTICLE_STAGES,
    PARTICLE_UPDATE,
    REGISTRY,
    SIMULATION_STAGE,
    VEC3,
    VEC4,
    WIDTH,
    Attribute,
    Block,
    FileModule,
    Module,
    ModuleInputs,
    Piece,
    Stat,
    default_of,
    split_foreign,
)
from ._expr import MAX_CHARS as MAX_EXPR_CHARS
from ._registry import PLUGIN_PROBLEMS, did_you_mean
from ._rng import draw_id, np_uniform, stream_id, uniform
from ._ti import constant, func, nonfinite, nonfinite_vec, ti
from .data_interfaces import DATA_INTERFACES, DataInterface
from .inputs import (
    INPUT_KINDS,
    KIND_WORDS,
    Bool,
    Float,
    Helper,
    InputKind,
    Int,
    ParamBlock,
    Range,
    Vec3,
    Vec4,
    fail,
    field_kind,
    field_range,
    flat,
    literal,
    param_reader,
    parse,
    shape_of,
    vec_from,
)
from .inputs.event import EventRef
from .inputs.lit import Lit
from .inputs.user import UserRef
from .renderers import RENDERERS, Renderer, RenderOut, attribute_or

ReadFunc = Callable[[Any], Any]
"""A ti.func(i) -> the value for particle i."""


class ModuleContext(Protocol):
    """What `Module.build(ctx)` sees (the runtime's implementation is runtime/bind.py)."""

    stage: str
    """the stage being built: PARTICLE_SPAWN, PARTICLE_UPDATE or SIMULATION_STAGE"""
    capacity: int
    """places the emitter stores (the length of every per-particle field): its capacity,
    or more in a live preview (headroom, so that a capacity edit is taken in place)"""
    graph_capacity: int
    """the emitter's capacity as its graph gives it: decide compile-time choices by this,
    not by `capacity`, so that a run and a preview of one graph compile alike"""
    iteration: Any
    """0-d i32 field: the running iteration of the stage (0 .. iterations - 1)"""
    iterations: int
    """how many times the stage runs per step (a simulation stage's `iterations`)"""
    stage_writes: frozenset[str]
    """the attributes the calls of this stage write (this one's included): what no call
    of the stage changes may be read once per step instead of every iteration"""
    params: ParamBlock
    """the emitter's parameter block (read it through `vec_from`)"""

    def input(self, name: str) -> ReadFunc:
        """Input `name` of the module compiled to a ti.func(i) of its kind."""

    def attr(self, name: str) -> Any:
        """The per-particle Taichi field of attribute `name` (declared by the module)."""

    def has(self, name: str) -> bool:
        """Does the emitter have attribute `name` (some module writes it)?"""

    def reader(self, name: str, kind: str | None = None) -> ReadFunc:
        """A ti.func(i) reading attribute, Engine.* or User.* `name` (an absent optional
        read gives its default); an int read as `kind` FLOAT is cast."""

    def event_reader(self, name: str, kind: str) -> ReadFunc:
        """particle_spawn: a ti.func(i) giving attribute `name` of the event that spawned
        newborn i (its default for one born otherwise)."""

    def event_buffer(self, event: str) -> Any:
        """The buffer of an event the module sends (declared by `events()`): `count`
        (0-d), `capacity`, `fields` (carried attribute -> field, capacity long)."""

    alive: Any
    """0-d field: the emitter's particles alive (for a one-thread block's loop)"""

    def foreign_reader(self, name: str, kind: str, key: ReadFunc | None = None) -> ReadFunc:
        """A ti.func(i) reading another emitter's attribute "E.Particles.X": its particle
        i, or the one whose UniqueID is key(i); the attribute's default where none."""

    def kind_of(self, name: str) -> str | None:
        """The kind of a readable name, None when the emitter has none."""

    def param(self, values: list[float], path: str) -> int:
        """Put numbers in the parameter block (live-editable); returns their base index."""

    def scratch(self, kind: str) -> Any:
        """A per-particle field of `kind` owned by the module."""

    def scalar(self, dtype: Any) -> Any:
        """A 0-d field owned by the module (not reported)."""

    def table(self, values: Any) -> Any:
        """A field the module owns, filled from a numpy array (float32, its shape; a
        last axis of 2-4 as vectors): data it read in `read_files`."""

    def shared_scratch(self, kind: str, n: int) -> Any:
        """A field of `kind`, n long, shared with the calls at the same place of this
        stage in every emitter of a lockstep group (the module's own otherwise)."""

    def shared_scalar(self, dtype: Any) -> Any:
        """A 0-d field shared as `shared_scratch` is."""

    def stat(self, name: str, dtype: Any = None) -> Any:
        """The 0-d field of declared stat `name` (the runtime reports it each frame)."""

    def interface(self, name: str) -> Any:
        """The runtime storage of data interface `name`, which `interfaces()` names."""

    def grid(self, name: str) -> Any:
        """Alias of `interface`, for the neighbour-grid modules."""

    def grid_position(self, name: str) -> ReadFunc:
        """A ti.func(j): the position of the particle at place j of grid `name` (the
        values its `sorted` holds; on a system grid any populating emitter's particle)."""

    attributes: dict[str, str]
    """the emitter's attributes: name -> kind"""

    def kill(self, i: Any) -> None:
        """ti.func: remove particle i at the end of the frame (survivors keep their order)."""

    def newborn_id(self, i: Any) -> Any:
        """ti.func (particle_spawn): the UniqueID the newborn in slot i gets."""

    def next_draw(self) -> int:
        """The module's next own random draw number (0, 1, ...)."""

    def draws(self, n: int) -> Any:
        """The module's next n own draws as a ti.func(i, k) -> draw k in [0, 1), k known
        only at run time (a loop of tries)."""

    def uniform(self, draw: int | str) -> ReadFunc:
        """A ti.func(i) -> float in [0, 1): deterministic in (seed, the call's stream,
        draw, UniqueID, and the frame outside particle_spawn)."""


class HostContext(Protocol):
    """What `Module.spawn_count(ctx)` (emitter_update, on the host) sees."""

    time: float
    """seconds since the emitter (re)started (after an emitter_state: since the loop's start)"""
    path: Any
    """the emitter's positions (cm) at the frame's start and end from its emitter_transform,
    or None"""
    share: float
    """the part of the frame this call covers (an emitter_state cuts a frame into pieces)"""
    age: float
    """seconds since the emitter (re)started"""
    dt: float
    """seconds this frame"""

    def host(self, value: InputKind) -> Any:
        """The value of an input (a literal or a user parameter) now."""


__all__ = [
    "ATTRIBUTES", "Attribute", "BOOL", "Block", "Bool", "DATA_INTERFACES", "DataInterface",
    "EMITTER_UPDATE", "END_OF_FRAME", "ENGINE", "FLOAT", "FLOAT32_MAX", "FLOAT32_TINY",
    "FileModule", "Float",
    "HOST_TIMES", "Helper", "HostContext",
    "INPUT_KINDS", "INT", "MAX_EXPR_CHARS", "InputKind", "Int", "KINDS", "KIND_WORDS", "Lit",
    "Module",
    "ModuleContext", "ModuleInputs", "PARTICLE_SPAWN", "PARTICLE_STAGES", "PARTICLE_UPDATE",
    "PLUGIN_PROBLEMS", "ParamBlock", "Piece", "REGISTRY", "RENDERERS", "Range", "ReadFunc",
    "RenderOut", "Renderer", "SIMULATION_STAGE", "Stat", "UserRef", "EventRef", "VEC3", "VEC4", "Vec3",
    "Vec4", "WIDTH", "attribute_or", "constant", "default_of", "did_you_mean", "split_foreign", "draw_id",
    "fail", "field_kind", "field_range", "flat", "func", "literal", "nonfinite",
    "nonfinite_vec", "np_uniform", "param_reader", "parse", "shape_of", "stream_id", "ti",
    "uniform", "vec_from",
]
