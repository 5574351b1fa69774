"""The JSON format as pydantic models (DESIGN.md, "JSON format").

Module calls stay raw dicts here: each is validated against its module's own input
model by `resolve`, which reports per-call problems with places. Data interfaces and
renderers are the registered models (modules/data_interfaces/, modules/renderers/).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, PlainValidator, WithJsonSchema
from pydantic_core import PydanticCustomError

from takifx.modules.api import DATA_INTERFACES, RENDERERS

Vec3 = tuple[float, float, float]
PosInt = Annotated[int, Field(ge=1)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)


ModuleCall = dict[str, Any]
"""{"module": <name>, <input>: <value>, ...}"""


class SimulationStage(_Strict):
    name: str
    """shown in the plan, stats and profiler"""
    iterations: PosInt = 1
    """how many times the stage runs per frame (PBD: Jacobi iterations)"""
    modules: list[ModuleCall] = []


def _union(table: dict) -> Any:
    """A pydantic union of the registered models of `table`, told apart by `type`."""
    models = tuple(table[k] for k in sorted(table))
    if len(models) == 1:
        return models[0]
    return Annotated[Union[models], Field(discriminator="type")]  # noqa: UP007


DataInterface = _union(DATA_INTERFACES)
Renderer = _union(RENDERERS)


MOST_PER_EVENT = 1024


class SpawnRange(_Strict):
    """A count drawn per event, uniform in lo..hi (both included), from the graph's seed,
    the frame, the handler and the event's place in its buffer."""

    random_range: tuple[int, int]


def _spawn_count(v: Any) -> int | SpawnRange:
    def whole(x, least):
        return isinstance(x, int) and not isinstance(x, bool) and least <= x <= MOST_PER_EVENT
    if whole(v, 1):
        return v
    if isinstance(v, dict) and list(v) == ["random_range"]:
        r = v["random_range"]
        if isinstance(r, list) and len(r) == 2 and whole(r[0], 0) and whole(r[1], 1) \
                and r[0] <= r[1]:
            return SpawnRange(random_range=(r[0], r[1]))
        raise PydanticCustomError("takifx", "random_range takes [lo, hi]: whole numbers, "
                                  f"0 <= lo <= hi, 1 <= hi <= {MOST_PER_EVENT}, not {r!r}")
    raise PydanticCustomError("takifx", f"spawn is a whole number 1..{MOST_PER_EVENT} or "
                              "{\"random_range\": [lo, hi]}, not " + repr(v))


SpawnCount = Annotated[Any, PlainValidator(_spawn_count), WithJsonSchema(
    {"anyOf": [{"type": "integer", "minimum": 1, "maximum": MOST_PER_EVENT},
               {"type": "object", "additionalProperties": False, "required": ["random_range"],
                "properties": {"random_range": {
                    "type": "array", "minItems": 2, "maxItems": 2,
                    "items": {"type": "integer", "minimum": 0, "maximum": MOST_PER_EVENT}}}}]})]


class EventHandler(_Strict):
    """Spawn particles for the events another emitter sends (generate_event)."""

    source: str
    """the emitter that sends them"""
    event: str
    """the event's name there"""
    spawn: SpawnCount = 1
    """particles born per event, or {"random_range": [lo, hi]}: a count drawn per event,
    lo..hi inclusive; their particle_spawn reads the payload as {"event": "Position"}"""

    def counts(self) -> tuple[int, int]:
        """(fewest, most) particles born per event."""
        if isinstance(self.spawn, int):
            return self.spawn, self.spawn
        return self.spawn.random_range


class Emitter(_Strict):
    name: str
    capacity: PosInt
    """most particles alive at once; spawns beyond it are dropped and counted"""
    substeps: PosInt = 1
    """particle_update and the simulation stages run this many times a frame at
    Engine.DeltaTime = fixed_dt / substeps; spawning happens once a frame"""
    emitter_update: list[ModuleCall] = []
    particle_spawn: list[ModuleCall] = []
    particle_update: list[ModuleCall] = []
    simulation_stages: list[SimulationStage] = []
    data_interfaces: dict[str, DataInterface] = {}
    event_handlers: list[EventHandler] = []
    """events of other emitters that spawn particles here, in the frame they are sent"""
    renderers: list[Renderer] = []
    particle_order: Literal["auto", "unique_id"] = "auto"
    """how the particles are stored: "auto", in the cell order of the first neighbour
    grid it populates, from a capacity of 32768 and where nothing depends on the store's
    order (neighbour scans read memory in order: 1.6x faster at 1M); "unique_id", always
    in UniqueID order. Read back (Simulation.particles, recordings) they are in UniqueID
    order either way"""


def _user_value(v: Any) -> Any:
    if isinstance(v, bool):
        return v
    if isinstance(v, (int, float)):
        return float(v)
    if isinstance(v, list) and len(v) in (3, 4) and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        return tuple(float(x) for x in v)
    raise PydanticCustomError("takifx", "a user parameter is a number, a bool, "
                              "[x, y, z] or [r, g, b, a]")


UserValue = Annotated[Any, PlainValidator(_user_value), WithJsonSchema(
    {"anyOf": [{"type": "number"}, {"type": "boolean"},
               {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 4}]})]


class Limits(_Strict):
    """What validate refuses unless raised here, explicitly (a bigger machine, a longer
    bake): each bound is checked with the place and the number."""

    capacity: Annotated[int, Field(ge=1, le=2**29)] = 16_777_216
    """most particles per emitter (at most 2^29: Taichi indexes fields with int32)"""
    grid_cells: Annotated[int, Field(ge=1, le=2**30)] = 16_777_216
    """most cells per neighbour grid"""
    iterations: Annotated[int, Field(ge=1)] = 64
    """most iterations of a simulation stage"""
    substeps: Annotated[int, Field(ge=1)] = 64
    """most substeps of an emitter"""
    modules: Annotated[int, Field(ge=1)] = 128
    """most module calls in one stack (each stack compiles to one kernel)"""
    memory_mb: Annotated[int, Field(ge=1)] | None = None
    """memory budget, MB; default: TAKIFX_MAX_MEMORY (MB) if set, else the memory
    available when the graph is checked"""


class SystemGraph(_Strict):
    """A system graph: its emitters, user parameters, seed, frame length and limits."""

    schema_: str | None = Field(None, alias="$schema")
    """path or URL of the JSON Schema (`takifx schema`), for editors"""
    name: str
    seed: int = 0
    """random seed: same graph and seed give bitwise the same particles"""
    fixed_dt: Annotated[float, Field(ge=1e-6, le=1.0)] = 1.0 / 60.0
    """seconds per frame (1 µs to 1 s)"""
    user: dict[str, UserValue] = {}
    """user parameters, read as {"user": "Name"} or User.Name"""
    emitters: Annotated[list[Emitter], Field(min_length=1)]
    data_interfaces: dict[str, DataInterface] = {}
    """shared by the emitters whose modules name them (a neighbour grid all their
    particles are in); an emitter's own data interface of the same name shadows one"""
    limits: Limits = Limits()
    """bounds validate enforces; raise them here explicitly"""


STAGE_LISTS = ("emitter_update", "particle_spawn", "particle_update")
