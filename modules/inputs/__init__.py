"""Input kinds: the forms a module input takes in JSON, one registered class a file.

An input of kind float/vec3/vec4/bool/int takes a literal (`literal.py`) or one
object naming its kind by its key: `{"random_range": [lo, hi]}`, `{"expr": "..."}`,
`{"calculate_particle_radius": {...}}`, ... Each kind is an `InputKind` subclass (a
frozen dataclass) that owns its parsing and messages, the names it reads, the numbers
it keeps in the emitter's parameter field, its Taichi code and its JSON Schema.
Defining the class registers it under its key; adding a kind is adding a file here (or
an entry point in the group `takifx.inputs`). Module authors annotate inputs with
`Float`, `Vec3`, `Vec4`, `Bool`, `Int`, optionally with a `Range`.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import pkgutil
from dataclasses import dataclass
from typing import Annotated, Any, Callable, ClassVar, Iterable

from pydantic import BaseModel, PlainValidator, ValidationError
from pydantic_core import PydanticCustomError

from .._base import BOOL, FLOAT, INT, KINDS, VEC3, VEC4, WIDTH
from .._registry import did_you_mean, registering
from .._ti import element, ti, traced, vector

KIND_WORDS = {FLOAT: "a number", VEC3: "a 3-vector [x, y, z]", VEC4: "a 4-vector [r, g, b, a]",
              BOOL: "true or false", INT: "a whole number"}

KindOf = Callable[[str], "str | None"]
"""name -> kind of a readable name (attribute, Engine.*, User.*), None when unknown"""


def fail(message: str):
    """Reject the input being parsed with `message` (shown with the input's place)."""
    raise PydanticCustomError("takifx", message)


INPUT_KINDS: dict[str, type["InputKind"]] = {}


class InputKind:
    """Base of every input kind. Subclasses are frozen dataclasses holding the parsed value.

    Class attributes: `key` (the JSON key that selects the kind; None for the literal),
    `also` (other keys allowed beside it), `gives` (the value kinds it can produce),
    `on_host` (known on the host, so emitter scripts may use it), `summary`.
    """

    key: ClassVar[str | None]
    also: ClassVar[tuple[str, ...]] = ()
    gives: ClassVar[frozenset[str]] = frozenset(KINDS)
    on_host: ClassVar[bool] = False
    summary: ClassVar[str] = ""
    hint: ClassVar[str] = ""  # added to "X gives ..., this input is ..."
    source: ClassVar[str] = "built-in"

    def __init_subclass__(cls, **kw: Any) -> None:
        super().__init_subclass__(**kw)
        if "key" in cls.__dict__ and cls.key is not None:
            with registering(INPUT_KINDS, cls.key, cls, "input kind") as source:
                cls.source = source

    # ---- parsing --------------------------------------------------------------------
    @classmethod
    def parse(cls, raw: dict, kind: str) -> "InputKind":
        """The parsed input from its JSON object (call `fail(msg)` on a problem)."""
        raise NotImplementedError

    value_schema: ClassVar[dict] = {}  # the JSON Schema of the value under `key`

    @classmethod
    def schema(cls, kind: str) -> dict:
        """JSON Schema of this kind's object for an input of `kind`."""
        return {"type": "object", "properties": {cls.key: cls.value_schema}, "required": [cls.key],
                "additionalProperties": False}

    @classmethod
    def arguments(cls) -> list[tuple[str, str, str]]:
        """(name, default, doc) of the kind's own arguments, for `takifx inputs`."""
        return []

    # ---- checks ---------------------------------------------------------------------
    def reads(self, kind: str, kind_of: KindOf, known=()) -> tuple[set[str], list[str]]:
        """(names read, problems) for an input of `kind`; `kind_of` knows what exists and
        `known` are the names to offer as a did-you-mean."""
        return set(), []

    def kind_given(self, kind_of: KindOf) -> str | None:
        """The kind this input produces on its own (types a new attribute), or None."""
        return None

    def numbers(self) -> list[float]:
        """The literal numbers of the input, checked against the input's Range."""
        return []

    def params(self, path: str) -> list[tuple[str, list[float]]]:
        """The numbers it keeps in the parameter field, as (slot path, values); `compile`
        asks for each with `ctx.param(values, path)`. An edit that changes only these is
        applied live, without a recompile."""
        return []

    # ---- code -----------------------------------------------------------------------
    def compile(self, kind: str, ctx: Any, path: str) -> Callable:
        """A ti.func(i) -> the value (of `kind`) for particle i."""
        raise NotImplementedError

    def host_value(self, user: dict[str, Any], ctx: Any = None) -> Any:
        """The value on the host (only kinds with `on_host`); `ctx` is the emitter script's
        HostContext (its ages), where there is one."""
        raise TypeError(f"{self.key} is not known on the host")

    def shape(self) -> Any:
        """What the compiled code depends on: everything but the numbers kept in the
        parameter field. Equal shapes: a live edit needs no recompile."""
        return (self.key, *(shape_of(getattr(self, f.name)) for f in dataclasses.fields(self)))


# ---- ranges -----------------------------------------------------------------------

@dataclass(frozen=True)
class Range:
    """Bounds of an input's values (each component of a vector), checked at load and
    written to the JSON Schema: `Annotated[Float, Range(gt=0)]`."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None

    def problem(self, x: float) -> str | None:
        if self.ge is not None and not x >= self.ge:
            return f"must be >= {self.ge:g}, got {x:g}"
        if self.gt is not None and not x > self.gt:
            return f"must be > {self.gt:g}, got {x:g}"
        if self.le is not None and not x <= self.le:
            return f"must be <= {self.le:g}, got {x:g}"
        if self.lt is not None and not x < self.lt:
            return f"must be < {self.lt:g}, got {x:g}"
        return None

    def first_problem(self, values: Iterable[float]) -> str | None:
        for x in values:
            p = self.problem(x)
            if p:
                return p
        return None

    def __get_pydantic_json_schema__(self, core_schema, handler) -> dict:
        schema = handler(core_schema)
        lit = schema.get("anyOf", [schema])[0]  # the literal comes first
        (lit["items"] if lit.get("type") == "array" else lit).update(self.json())
        return schema

    def json(self) -> dict:
        out = {"minimum": self.ge, "exclusiveMinimum": self.gt, "maximum": self.le,
               "exclusiveMaximum": self.lt}
        return {k: v for k, v in out.items() if v is not None}

    def __str__(self) -> str:
        lo = f"[{self.ge:g}" if self.ge is not None else f"({self.gt:g}" if self.gt is not None \
            else "(-inf"
        hi = f"{self.le:g}]" if self.le is not None else f"{self.lt:g})" if self.lt is not None \
            else "inf)"
        return f"{lo}, {hi}"


# ---- literal values ---------------------------------------------------------------

def literal(raw: Any, kind: str) -> Any | None:
    """The literal value of `raw` as `kind`, or None when it is not one."""
    num = (int, float)
    if kind == BOOL:
        return raw if isinstance(raw, bool) else None
    if isinstance(raw, bool):
        return None
    if kind == FLOAT:
        return float(raw) if isinstance(raw, num) else None
    if kind == INT:
        if isinstance(raw, int) or (isinstance(raw, float) and raw.is_integer()):
            return int(raw)
        return None
    n = WIDTH[kind]
    if isinstance(raw, (list, tuple)) and all(isinstance(x, num) and not isinstance(x, bool)
                                              for x in raw):
        if len(raw) == n:
            return tuple(float(x) for x in raw)
        if kind == VEC4 and len(raw) == 3:  # colours: alpha defaults to 1
            return (*map(float, raw), 1.0)
    return None


def flat(value: Any) -> list[float]:
    """A literal value as a list of floats."""
    if isinstance(value, tuple):
        return [float(x) for x in value]
    return [float(value)]


def finite(values: list[float]) -> list[float]:
    if not all(math.isfinite(x) for x in values):
        fail("must be finite")
    return values


def show(raw: Any) -> str:
    s = repr(raw) if not isinstance(raw, str) else f'"{raw}"'
    return s if len(s) < 40 else s[:37] + "..."


def literal_schema(kind: str, rng: Range | None = None) -> dict:
    bounds = rng.json() if rng else {}
    num = {"type": "number", **bounds}
    return {FLOAT: num, INT: {"type": "integer", **bounds}, BOOL: {"type": "boolean"},
            VEC3: {"type": "array", "items": num, "minItems": 3, "maxItems": 3},
            VEC4: {"type": "array", "items": num, "minItems": 3, "maxItems": 4}}[kind]


# ---- dispatch ---------------------------------------------------------------------

def kinds_for(kind: str) -> list[type[InputKind]]:
    return [c for c in INPUT_KINDS.values() if kind in c.gives]


def parse(raw: Any, kind: str) -> InputKind:
    """The parsed input of `kind` from its JSON value (a PydanticCustomError on a problem)."""
    from .lit import Lit

    if not isinstance(raw, dict):
        return Lit.parse_value(raw, kind)
    present = [k for k in raw if k in INPUT_KINDS]
    if not raw:
        fail(f"an empty object is no input (one of: {', '.join(c.key for c in kinds_for(kind))})")
    if not present:
        keys = [k for k in raw if not any(k in c.also for c in INPUT_KINDS.values())] or list(raw)
        hint = did_you_mean(keys[0], INPUT_KINDS) or \
            f" (known: {', '.join(c.key for c in kinds_for(kind))})"
        fail(f"unknown dynamic input {keys[0]!r}{hint}")
    if len(present) > 1:
        fail(f"a dynamic input has one key, got {sorted(raw)}")
    cls = INPUT_KINDS[present[0]]
    extra = sorted(set(raw) - {cls.key, *cls.also})
    if extra:
        allowed = ", ".join(repr(k) for k in (cls.key, *cls.also))
        fail(f"{cls.key} takes the key(s) {allowed}, not {', '.join(map(repr, extra))}")
    if kind not in cls.gives:
        words = " or ".join(KIND_WORDS[k] for k in KINDS if k in cls.gives)
        fail(f"{cls.key} gives {words}; this input is {KIND_WORDS[kind]}{cls.hint}")
    return cls.parse(raw, kind)


@dataclass(frozen=True)
class InputType:
    """Annotated marker: the value kind of a module input field."""

    kind: str


class _InputSchema:
    """The JSON Schema of an input of one kind: its literal, or any kind registered by
    the time the schema is made (plugins' kinds included)."""

    def __init__(self, kind: str):
        self.kind = kind

    def __get_pydantic_json_schema__(self, core_schema, handler) -> dict:
        return {"anyOf": [literal_schema(self.kind),
                          *(c.schema(self.kind) for c in kinds_for(self.kind))]}


def _input_type(kind: str):
    def validate(v: Any) -> InputKind:
        return v if isinstance(v, InputKind) else parse(v, kind)

    return Annotated[InputKind, PlainValidator(validate), _InputSchema(kind), InputType(kind)]


Float = _input_type(FLOAT)
Vec3 = _input_type(VEC3)
Vec4 = _input_type(VEC4)
Bool = _input_type(BOOL)
Int = _input_type(INT)
TYPE_OF_KIND = {FLOAT: Float, VEC3: Vec3, VEC4: Vec4, BOOL: Bool, INT: Int}


def _metadata(model: type[BaseModel], name: str, cls: type) -> Any | None:
    info = model.model_fields[name]
    todo = [*info.metadata, info.annotation]
    while todo:
        m = todo.pop()
        if isinstance(m, cls):
            return m
        todo += getattr(m, "__metadata__", ())
        todo += getattr(m, "__args__", ())
    return None


def field_kind(model: type[BaseModel], name: str) -> str | None:
    """The value kind of input field `name` of a ModuleInputs model, None if not an input."""
    m = _metadata(model, name, InputType)
    return m.kind if m else None


def field_range(model: type[BaseModel], name: str) -> Range | None:
    return _metadata(model, name, Range)


# ---- helpers: module-specific dynamic inputs with arguments -----------------------

class Helper(InputKind):
    """A dynamic input with named arguments, e.g. {"calculate_particle_radius": {...}}.

    Subclasses set `key`, `gives` (one kind) and `Args` (a pydantic model); the parsed
    helper keeps the arguments in `args` (what `normalize` returns)."""

    Args: ClassVar[type[BaseModel]]
    needs: ClassVar[dict[str, str]] = {}  # attributes it reads: name -> kind

    def reads(self, kind: str, kind_of: KindOf, known=()) -> tuple[set[str], list[str]]:
        return set(self.needs), [f"{self.key} reads {n}, which is not available"
                                 for n in self.needs if kind_of(n) is None]

    def kind_given(self, kind_of: KindOf) -> str | None:
        return next(iter(self.gives)) if len(self.gives) == 1 else None

    @classmethod
    def parse(cls, raw: dict, kind: str) -> "Helper":
        try:
            args = cls.Args.model_validate(raw[cls.key])
        except ValidationError as e:
            err = e.errors()[0]
            where = ".".join(str(x) for x in err["loc"])
            fail(f"{cls.key}.{where}: {err['msg']}" if where else f"{cls.key}: {err['msg']}")
        return cls(cls.normalize(args))

    @classmethod
    def normalize(cls, args: BaseModel) -> dict:
        """Validated arguments -> the plain dict `compile` reads."""
        return args.model_dump()

    @classmethod
    def schema(cls, kind: str) -> dict:
        return {"type": "object", "properties": {cls.key: cls.Args.model_json_schema()},
                "required": [cls.key], "additionalProperties": False}

    @classmethod
    def arguments(cls) -> list[tuple[str, str, str]]:
        out = []
        for name, f in cls.Args.model_fields.items():
            default = "required" if f.is_required() else repr(f.default)
            out.append((name, default, f.description or ""))
        return out

    def shape(self) -> Any:
        return (self.key, shape_of(self.args))


# ---- parameter block: the numbers of an emitter's inputs --------------------------

class ParamBlock:
    """The numbers of an emitter's inputs. `field` (f32) is allocated once all are known;
    ti.funcs read `block.field[k]`, so a value edited in the field needs no recompile."""

    def __init__(self) -> None:
        self.values: list[float] = []
        self.slots: dict[str, tuple[int, int]] = {}  # input path -> (base, length)
        self.field = None

    def add(self, values: list[float], path: str) -> int:
        base = len(self.values)
        self.values += [float(v) for v in values]
        self.slots[path] = (base, len(values))
        return base

    def pad_to(self, n: int) -> None:
        """Zeros up to n floats: the next slot starts at n."""
        self.values += [0.0] * (n - len(self.values))

    def replace(self, values: list[float]) -> None:
        """New numbers for the same slots, written into `field` (which holds the old)."""
        before, self.values = self.values, list(values)
        self.upload(before)

    def upload(self, before: list[float] | None = None) -> None:
        """Write `values` into `field`, which holds `before` (None: a new field, zeros).
        While few differ (in float32 bits) they are written one by one, ~0.1 ms each:
        Taichi's from_numpy loads a kernel for each new field (15-40 ms), which a graph's
        build and its first value edits would otherwise pay."""
        import numpy as np

        new = np.asarray(self.values, np.float32)
        old = np.zeros_like(new) if before is None else np.asarray(before, np.float32)
        changed = np.flatnonzero(new.view(np.int32) != old.view(np.int32)) \
            if old.shape == new.shape else np.arange(len(new))
        if len(changed) <= FEW_WRITES:
            for k in changed.tolist():
                self.field[k] = float(new[k])
        else:
            self.field.from_numpy(new)


FEW_WRITES = 32  # ParamBlock.upload: above this many changed values, one from_numpy


def vec_from(block: ParamBlock, base: int, n: int):
    """A kernel-side function giving the n floats at block.field[base:base+n] (a scalar
    when n == 1): `traced`, not a ti.func, since a kernel reads hundreds of parameters."""
    if n == 1:
        return traced(lambda: element(block.field, base))
    return traced(lambda: vector([element(block.field, base + k) for k in range(n)], ti.f32))


def param_reader(block: ParamBlock, base: int, kind: str) -> Callable:
    """A kernel-side function (i) giving the value of `kind` stored at block.field[base:]
    (a bool is stored as 0/1); `traced`, as vec_from's."""
    get = vec_from(block, base, WIDTH[kind])
    if kind == BOOL:
        return traced(lambda i: get() != 0.0)
    return traced(lambda i: get())


def shape_of(v: Any) -> Any:
    """The shape (see InputKind.shape) of any parsed module input value."""
    if isinstance(v, InputKind):
        return v.shape()
    if isinstance(v, bool) or v is None or isinstance(v, str):
        return v
    if isinstance(v, (int, float)):
        return "num"
    if isinstance(v, (list, tuple)):
        return tuple(shape_of(x) for x in v)
    if isinstance(v, dict):
        return tuple((k, shape_of(x)) for k, x in v.items())
    if hasattr(type(v), "model_fields"):
        return (type(v).__name__, tuple((k, shape_of(getattr(v, k))) for k in type(v).model_fields))
    raise TypeError(f"no shape for {v!r}")


for _info in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_info.name}")
