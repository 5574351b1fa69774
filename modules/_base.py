"""The module contract: value kinds, Niagara's attribute table, the Module base class.

A module is one file holding one `Module` subclass. Defining the class registers it
under its public tag (`name`); nothing else needs editing to add one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar

from pydantic import BaseModel, ConfigDict, ValidationError

# Value kinds shared by attributes, inputs and expressions.
FLOAT, VEC3, VEC4, BOOL, INT = "float", "vec3", "vec4", "bool", "int"
KINDS = (FLOAT, VEC3, VEC4, BOOL, INT)
WIDTH = {FLOAT: 1, VEC3: 3, VEC4: 4, BOOL: 1, INT: 1}
FLOAT32_MAX = 3.4028234663852886e38  # every value is simulated as a float32
FLOAT32_TINY = 1.1754943508222875e-38  # its smallest normal number (Taichi flushes below)

# Niagara stage names as they appear in the JSON.
EMITTER_UPDATE = "emitter_update"
PARTICLE_SPAWN = "particle_spawn"
PARTICLE_UPDATE = "particle_update"
SIMULATION_STAGE = "simulation_stage"
PARTICLE_STAGES = frozenset({PARTICLE_SPAWN, PARTICLE_UPDATE, SIMULATION_STAGE})
END_OF_FRAME = "end_of_frame"  # the built-ins' last stage: removals, then compaction


@dataclass(frozen=True)
class Attribute:
    name: str
    kind: str
    default: Any
    doc: str = ""


def _a(name: str, kind: str, default: Any, doc: str = "") -> tuple[str, Attribute]:
    return name, Attribute(name, kind, default, doc)


# Niagara's particle attributes (cm, s, kg). Custom ones may be added by set_parameters.
ATTRIBUTES: dict[str, Attribute] = dict([
    _a("Particles.Position", VEC3, (0.0, 0.0, 0.0), "world position, cm"),
    _a("Particles.Velocity", VEC3, (0.0, 0.0, 0.0), "cm/s"),
    _a("Particles.Mass", FLOAT, 1.0, "kg"),
    _a("Particles.Scale", VEC3, (1.0, 1.0, 1.0), "mesh scale per axis"),
    _a("Particles.CollisionRadius", FLOAT, 0.0, "cm (0: a point)"),
    _a("Particles.Unyielding", BOOL, False, "immovable in PBD collisions"),
    _a("Particles.Previous.Position", VEC3, (0.0, 0.0, 0.0), "position before this frame's integration"),
    _a("Particles.Age", FLOAT, 0.0, "seconds since spawn"),
    _a("Particles.Lifetime", FLOAT, 5.0, "seconds; the particle dies when Age >= Lifetime"),
    _a("Particles.NormalizedAge", FLOAT, 0.0, "Age / Lifetime"),
    _a("Particles.Color", VEC4, (1.0, 1.0, 1.0, 1.0), "linear RGBA"),
    _a("Particles.UniqueID", INT, 0, "monotonic per emitter, never reused"),
    _a("Particles.RotationalInertia", FLOAT, 0.0, "kg cm^2 (solid sphere)"),
    _a("Particles.PhysicsForce", VEC3, (0.0, 0.0, 0.0), "force accumulator, cleared each frame"),
    _a("Particles.PhysicsDrag", FLOAT, 0.0, "drag accumulator (1/s), cleared each frame"),
    _a("Particles.RibbonID", INT, 0, "ribbon a particle belongs to"),
    _a("Particles.SpriteSize", FLOAT, 10.0, "sprite diameter, cm"),
    _a("Particles.MeshOrientation", VEC4, (0.0, 0.0, 0.0, 1.0), "quaternion [x, y, z, w]"),
    _a("Particles.AngularVelocity", VEC3, (0.0, 0.0, 0.0), "rad/s about world x, y, z"),
])

ENGINE = {"Engine.DeltaTime": FLOAT, "Engine.Time": FLOAT}
# what emitter_update inputs (on the host) may read besides user parameters: a curve's `of`
HOST_TIMES = {"Emitter.Age": FLOAT, "Emitter.LoopedAge": FLOAT}


def split_foreign(name: str) -> tuple[str, str] | None:
    """("Leaders", "Particles.Position") for another emitter's attribute
    "Leaders.Particles.Position"; None for the emitter's own names (Particles.*,
    Engine.*, User.*, and Event.* for an event's payload)."""
    if name.startswith(("Particles.", "Engine.", "User.", "Event.")):
        return None
    at = name.find(".Particles.")
    return (name[:at], name[at + 1:]) if at > 0 else None


def default_of(name: str, kind: str) -> Any:
    """A new particle's value of attribute `name`: the table's default, else zero."""
    a = ATTRIBUTES.get(name)
    if a is not None:
        return a.default
    return {FLOAT: 0.0, INT: 0, BOOL: False, VEC3: (0.0,) * 3, VEC4: (0.0,) * 4}[kind]


class ModuleInputs(BaseModel):
    """Base of every module's input model. Unknown keys are errors."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)


@dataclass
class Block:
    """A top-level loop of a stage kernel, outside the fused per-particle loop.

    `extent` is "particles" (the stage's particle range) or a fixed count; a block of
    extent 1 runs its inner loops on one thread (prefix sums). `spread`: each iteration is
    a CPU task of its own, for a block of a few long iterations (a Gauss-Seidel sweep's
    slabs): Taichi 1.7 hands a CPU thread at least 512 iterations at a time, so a loop
    of fewer runs on one thread (docs/NOTES.md).
    """

    func: Callable
    extent: Any = "particles"
    spread: bool = False


@dataclass
class Piece:
    """What a module contributes to its stage's kernel."""

    body: Callable | None = None          # ti.func(i), inlined in the fused particle loop
    pre: list[Block] = field(default_factory=list)
    post: list[Block] = field(default_factory=list)
    # A permutation of the particle range to visit the fused loop in (a grid's cell order,
    # so that consecutive particles are neighbours in memory); None: index order.
    order: Any = None


@dataclass(frozen=True)
class Stat:
    """A per-frame counter a module declares in `stats` and writes through `ctx.stat`.

    `reduce` says how the calls of an emitter combine ("sum" or "max"); `loss` (a
    sentence) marks a counter of something lost: warned once in the log when non-zero.
    `reset`: "module" (the module zeroes it, e.g. once per iteration) or "frame".
    `unit` groups the viewer's stats panels: "" is a count (ints); floats name theirs.
    """

    dtype: str = INT  # "int" or "float"
    reduce: str = "sum"
    doc: str = ""
    loss: str | None = None
    reset: str = "module"  # "frame": the runtime zeroes it before each frame (it accumulates)
    unit: str = ""  # "cm", "cm/s", ...; "" for a count


REGISTRY: dict[str, type["Module"]] = {}


class Module:
    """Base class. Subclasses set the class attributes and implement `build`.

    `build(ctx)` returns the module's Piece. Every number of the inputs must reach the
    kernel through `ctx.input`/`ctx.param` (never baked into the code), and fields are
    made with `ctx.scratch`/`ctx.scalar`/`ctx.stat`: then a live edit of a value applies
    in place, and the runtime can re-run `build` to learn the parameter layout without
    allocating. `ctx.attr`/`ctx.reader` give only the attributes the module declares
    (reads, optional_reads, writes) or its inputs reference.
    """

    name: ClassVar[str]
    stages: ClassVar[frozenset[str]]
    Inputs: ClassVar[type[ModuleInputs]]
    reads: ClassVar[dict[str, str]] = {}
    # Read when present; a default stands in when nothing writes them.
    optional_reads: ClassVar[dict[str, str]] = {}
    writes: ClassVar[dict[str, str]] = {}
    stats: ClassVar[dict[str, Stat]] = {}
    summary: ClassVar[str] = ""
    source: ClassVar[str] = "built-in"
    # Inserted by takifx itself (never written in a graph), shown in explain and the viewer.
    builtin: ClassVar[bool] = False
    # May use every attribute of the emitter (built-ins acting on all of them).
    sees_every_attribute: ClassVar[bool] = False
    # A built-in's places: (stage, "first" or "last") — END_OF_FRAME included.
    builtin_at: ClassVar[tuple[tuple[str, str], ...]] = ()
    # Only reads its grids' cells and the positions in them (ctx.grid_position), so it
    # may read a system grid that other emitters populate and this one does not (after
    # their frame: their particles, not its own, are in it).
    reads_others_grid: ClassVar[bool] = False
    # emitter_update: decides when the scripts after it spawn (`spawn_windows`); it must
    # be the stage's first call
    gates_spawning: ClassVar[bool] = False
    # emitter_update: moves the emitter (`position_at(ctx)`); the built-in emitter_motion
    # then places its newborns along the path
    moves_emitter: ClassVar[bool] = False
    # emitter_update: spawns by the emitter's motion (`ctx.path`): needs a moves_emitter call
    needs_emitter_motion: ClassVar[bool] = False

    def __init_subclass__(cls, **kw: Any) -> None:
        super().__init_subclass__(**kw)
        if "name" in cls.__dict__:
            from ._registry import registering

            with registering(REGISTRY, cls.name, cls, "module") as source:
                cls.source = source

    @classmethod
    def parse(cls, raw: dict) -> tuple[ModuleInputs | None, list[tuple[tuple, str, str]]]:
        """Validate a call's inputs: (inputs, []) or (None, [(loc, message, error type)]).

        Every input with a `Range` has its literal numbers checked here — also when other
        inputs failed, so that one pass reports every problem."""
        from .inputs import PydanticCustomError, field_kind, field_range, parse

        errors = []
        try:
            inputs = cls.Inputs.model_validate(raw)
        except ValidationError as e:
            inputs, errors = None, [(tuple(err["loc"]), err["msg"], err["type"]) for err in e.errors()]
        failed = {loc[0] for loc, _, _ in errors if loc}
        model = cls.Inputs
        for name in model.model_fields:
            rng = field_range(model, name)
            if rng is None or name in failed:
                continue
            if inputs is not None:
                value = getattr(inputs, name)
            elif isinstance(raw, dict) and raw.get(name) is not None:
                try:
                    value = parse(raw[name], field_kind(model, name))
                except PydanticCustomError:
                    continue
            else:
                continue
            problem = rng.first_problem(value.numbers()) if value is not None else None
            if problem:
                errors.append(((name,), problem, "takifx"))
        return (None, errors) if errors else (inputs, [])

    @classmethod
    def ranged_inputs(cls, inputs: ModuleInputs) -> list[tuple[tuple, str, Any, Any]]:
        """(location, kind, Range, parsed input) of each set input that has a Range."""
        from .inputs import field_kind, field_range

        model = type(inputs)
        out = []
        for name in model.model_fields:
            rng, value = field_range(model, name), getattr(inputs, name)
            if rng is not None and value is not None:
                out.append(((name,), field_kind(model, name), rng, value))
        return out

    @classmethod
    def writes_of_raw(cls, raw: dict) -> set[str]:
        """What a call would write, from its JSON alone (for a call whose inputs failed:
        the rest of the graph is still checked without false alarms)."""
        return set(cls.writes)

    def __init__(self, inputs: ModuleInputs, path: str):
        self.inputs = inputs
        self.path = path

    # Dataflow seen by the check pass: static declarations plus what inputs reference.
    def read_set(self) -> dict[str, str]:
        return dict(self.reads)

    def write_set(self) -> dict[str, str]:
        return dict(self.writes)

    def infer_writes(self, kind_of: Callable[[str], str | None]) -> list[tuple[tuple, str]]:
        """Settle the kinds of written attributes that depend on the graph (a new attribute
        typed by its input), given what exists before this call. Problems: (loc, message)."""
        return []

    def input_refs(self) -> list[tuple[tuple, str, Any]]:
        """(location under the call, kind, parsed input) of every set input."""
        from .inputs import field_kind

        model = type(self.inputs)
        out = []
        for name in model.model_fields:
            kind, value = field_kind(model, name), getattr(self.inputs, name)
            if kind is not None and value is not None:
                out.append(((name,), kind, value))
        return out

    def params(self) -> list[tuple[str, list[float]]]:
        """Every number the module keeps in the emitter's parameter field, as (slot path,
        values): its inputs' (InputKind.params) plus any it adds with `ctx.param` itself
        (override to add those). The parameter layout pass is made of these."""
        out = []
        for loc, _kind, dyn in self.input_refs():
            out += dyn.params(self.path + "".join(f".{x}" for x in loc))
        return out

    def structure(self) -> tuple:
        """What else of the call its compiled code depends on, beyond its inputs' shapes
        (an edit that changes it recompiles the emitter)."""
        return ()

    def bounds(self) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
        """(lo, hi) corners of where it puts particles, cm, if its inputs say (a location
        module with literal inputs); the viewer's camera frames them."""
        return None

    def literal(self, name: str) -> Any:
        """Input `name`'s value if it is a literal, else None."""
        from .inputs.lit import Lit  # inputs build on this module: imported when used

        v = getattr(self.inputs, name, None)
        return v.value if isinstance(v, Lit) else None

    def interfaces(self) -> dict[str, str]:
        """input name -> data interface name, for inputs that name one (a grid)."""
        return {}

    def grid_layouts(self) -> dict[str, str]:
        """How it walks each neighbour grid that interfaces() names: "columns" where it
        walks one stored z fastest faster, "any" where it addresses cells only through
        the grid's `linear` / `unlinear`; a grid left out is read x fastest, the
        documented numbering. An emitter's own grid is stored by columns where a call
        asks for it and every other call naming it says "any" or "columns"."""
        return {}

    def interface_problem(self, input: str, spec: Any) -> str | None:
        """A problem with the data interface (its model, as declared) that input `input`
        names, for this call (a search radius too wide for its cells); None if fine."""
        return None

    def system_interface_problem(self, input: str) -> str | None:
        """A problem with input `input` naming a system-level data interface (one the
        system declares, which emitters may share) for this call; None if fine."""
        return None

    def files(self) -> list[tuple[tuple, str]]:
        """(input place, path) of each file the call reads: relative to the graph's file
        (a parent's or a script's names are rebased to it), confined to its folder and the
        library folders as a mesh renderer's; `read_files` reads them at load."""
        return []

    def read_files(self, paths: dict[str, Any]) -> str | None:
        """Read the files `files()` names ({path as written: resolved Path}) when the
        graph loads, keeping what `build` needs (and what `structure` should show, so a
        changed file recompiles); a problem with their contents, or None."""
        return None

    def populates(self) -> set[str]:
        """The data interfaces (grids) this call fills; readers must run in a later stage."""
        return set()

    def events(self) -> dict[str, tuple[int, tuple[str, ...]]]:
        """The events this call sends: name -> (capacity a frame, attributes carried); the
        runtime makes each buffer (`ctx.event_buffer`) before any kernel."""
        return {}

    def lockstep(self) -> tuple:
        """On an interface shared by emitters, the calls at one place of a lockstep stage
        run as one kernel and share `ctx.shared_scratch` storage: what must be equal
        among them for their blocks and storage to match (compile-time choices); a
        mismatch is a validation problem."""
        return ()

    # A built-in is inserted only where the emitter writes all of these.
    builtin_needs: ClassVar[frozenset[str]] = frozenset()

    @classmethod
    def builtin_inputs(cls, stage: str, covered: list["Module"], written: set[str]) -> dict | None:
        """A built-in's inputs at `stage`, or None where it is not needed. `covered` are the
        modules it follows (its stage's; for END_OF_FRAME, the simulation stages'),
        `written` every attribute the emitter's modules write."""
        return {} if cls.builtin_needs <= written else None

    def build(self, ctx: Any) -> Piece:
        raise NotImplementedError

    # Emitter scripts (emitter_update) run on the host once a frame.
    def spawn_windows(self, ctx: Any) -> tuple[list[tuple[float, float]], bool]:
        """A gates_spawning module: the pieces (time the later scripts see, seconds) of
        the frame [ctx.time, ctx.time + ctx.dt) in which they spawn, and whether the
        emitter's particles are removed this frame."""
        return [(ctx.time, ctx.dt)], False

    def spawn_count(self, ctx: Any) -> float:
        raise NotImplementedError


class FileModule(Module):
    """A module that reads one file, named by its `file` input, when the graph loads:
    `load(path)` reads it (raising ValueError with what is wrong) and keeps what `build`
    needs, and `digest` (set by load) joins its structure, so a changed file recompiles."""

    digest: str | None = None

    def files(self) -> list[tuple[tuple, str]]:
        return [(("file",), self.inputs.file)]

    def read_files(self, paths: dict[str, Any]) -> str | None:
        try:
            self.load(paths[self.inputs.file])
        except ValueError as e:
            return f"{self.inputs.file!r}: {e}"
        return None

    def load(self, path: Any) -> None:
        raise NotImplementedError

    def loaded(self) -> None:
        """Stop a build whose file was not read (a graph that skipped the check)."""
        if self.digest is None:
            raise RuntimeError(f"{self.name}: its file was not read (the graph was not checked)")

