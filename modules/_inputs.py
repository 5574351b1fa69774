"""Module inputs: literals and dynamic inputs, their JSON parsing and their ti.func form.

An input of kind float/vec3/vec4/bool takes a literal or one dynamic input:
`random_range`, `random_chance`, `attribute`, `user`, `curve` (+ `of`), `expr`, or a
registered helper (`calculate_particle_radius`). Parsing happens in pydantic (see
`Float`, `Vec3`, ...) and gives one clear message per problem; compiling turns the
parsed value into a `ti.func(i)` whose numbers live in the emitter's parameter field,
so editing a value later needs no recompile.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from typing import Annotated, Any, Callable, ClassVar

import taichi as ti
from pydantic import PlainValidator, ValidationError, WithJsonSchema
from pydantic_core import PydanticCustomError

from . import _expr
from ._base import BOOL, FLOAT, INT, VEC3, VEC4, WIDTH

# ---- parsed forms -----------------------------------------------------------------


@dataclass(frozen=True)
class Lit:
    value: Any  # float, bool, or tuple of floats


@dataclass(frozen=True)
class RandomRange:
    lo: Any
    hi: Any


@dataclass(frozen=True)
class RandomChance:
    p: float


@dataclass(frozen=True)
class AttrRef:
    name: str


@dataclass(frozen=True)
class UserRef:
    name: str


@dataclass(frozen=True)
class Curve:
    keys: tuple  # ((t, v), ...) sorted by t
    of: str


@dataclass(frozen=True)
class Expr:
    src: str
    tree: Any


@dataclass(frozen=True)
class HelperCall:
    helper: "Helper"
    args: dict


Dyn = Lit | RandomRange | RandomChance | AttrRef | UserRef | Curve | Expr | HelperCall

DYNAMIC_KEYS = ("random_range", "random_chance", "attribute", "user", "curve", "expr")
KIND_WORDS = {FLOAT: "a number", VEC3: "a 3-vector [x, y, z]", VEC4: "a 4-vector [r, g, b, a]",
              BOOL: "true or false", INT: "a whole number"}


def _fail(msg: str):
    raise PydanticCustomError("takifx", msg)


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


def parse(raw: Any, kind: str) -> Dyn:
    lit = literal(raw, kind)
    if lit is not None:
        if isinstance(lit, float) and not math.isfinite(lit):
            _fail("must be finite")
        return Lit(lit)
    if not isinstance(raw, dict):
        _fail(f"expected {KIND_WORDS[kind]} or a dynamic input "
              f"({', '.join('{' + k + ': ...}' for k in _keys_for(kind))}), got {_show(raw)}")
    keys = set(raw)
    if keys == {"curve", "of"} or keys == {"curve"}:
        return _parse_curve(raw, kind)
    if len(keys) != 1:
        _fail(f"a dynamic input has one key, got {sorted(keys)}")
    (key,) = keys
    val = raw[key]
    if key == "random_range":
        if kind in (BOOL, INT):
            _fail(f"random_range gives numbers; this input is {KIND_WORDS[kind]} "
                  "(use random_chance for a bool)")
        if not (isinstance(val, list) and len(val) == 2):
            _fail("random_range takes [lo, hi]")
        lo, hi = literal(val[0], kind), literal(val[1], kind)
        if lo is None or hi is None:
            _fail(f"random_range bounds must each be {KIND_WORDS[kind]}")
        return RandomRange(lo, hi)
    if key == "random_chance":
        if kind != BOOL:
            _fail(f"random_chance gives a bool; this input is {KIND_WORDS[kind]}")
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not 0 <= val <= 1:
            _fail("random_chance takes a probability between 0 and 1")
        return RandomChance(float(val))
    if key in ("attribute", "user"):
        if not isinstance(val, str) or not val:
            _fail(f"{key} takes a name")
        if key == "attribute":
            return AttrRef(val)
        return UserRef(val.removeprefix("User."))
    if key == "expr":
        if not isinstance(val, str):
            _fail("expr takes a string")
        try:
            return Expr(val, _expr.parse(val))
        except _expr.ExprError as e:
            _fail(f"expr: {e}")
    if key in HELPERS:
        helper = HELPERS[key]
        if kind != helper.kind:
            _fail(f"{key} gives {KIND_WORDS[helper.kind]}; this input is {KIND_WORDS[kind]}")
        return HelperCall(helper, helper.parse(val))
    known = [*DYNAMIC_KEYS, *HELPERS]
    close = difflib.get_close_matches(key, known, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else f" (known: {', '.join(known)})"
    _fail(f"unknown dynamic input {key!r}{hint}")


def _keys_for(kind: str) -> list[str]:
    skip = {BOOL: {"random_range", "curve"}, INT: {"random_range", "random_chance", "curve"}}.get(
        kind, {"random_chance"})
    return [k for k in DYNAMIC_KEYS if k not in skip]


def _parse_curve(raw: dict, kind: str) -> Curve:
    keys = raw["curve"]
    if kind in (BOOL, INT):
        _fail(f"curve gives numbers; this input is {KIND_WORDS[kind]}")
    if not isinstance(keys, list) or not keys:
        _fail("curve takes a list of [t, value] keys")
    out = []
    for n, k in enumerate(keys):
        if not (isinstance(k, list) and len(k) == 2 and literal(k[0], FLOAT) is not None
                and literal(k[1], kind) is not None):
            _fail(f"curve key {n} must be [t, {KIND_WORDS[kind]}]")
        out.append((float(k[0]), literal(k[1], kind)))
    if any(b[0] <= a[0] for a, b in zip(out, out[1:])):
        _fail("curve keys must have increasing t")
    of = raw.get("of", "Particles.NormalizedAge")
    if not isinstance(of, str):
        _fail("curve 'of' takes an attribute name")
    return Curve(tuple(out), of)


def _show(raw: Any) -> str:
    s = repr(raw) if not isinstance(raw, str) else f'"{raw}"'
    return s if len(s) < 40 else s[:37] + "..."


def _schema(kind: str) -> dict:
    lit = {FLOAT: {"type": "number"}, INT: {"type": "integer"}, BOOL: {"type": "boolean"},
           VEC3: {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
           VEC4: {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 4}}[kind]
    dyn = [
        {"type": "object", "properties": {"attribute": {"type": "string"}}, "required": ["attribute"]},
        {"type": "object", "properties": {"user": {"type": "string"}}, "required": ["user"]},
        {"type": "object", "properties": {"expr": {"type": "string"}}, "required": ["expr"]},
    ]
    if kind == BOOL:
        dyn.append({"type": "object", "properties": {"random_chance": {"type": "number"}},
                    "required": ["random_chance"]})
    elif kind != INT:
        dyn += [{"type": "object", "properties": {"random_range": {"type": "array", "items": lit,
                 "minItems": 2, "maxItems": 2}}, "required": ["random_range"]},
                {"type": "object", "properties": {"curve": {"type": "array"},
                 "of": {"type": "string"}}, "required": ["curve"]}]
    # Helper inputs ({"calculate_particle_radius": {...}}) are objects with one key.
    dyn.append({"type": "object", "minProperties": 1, "maxProperties": 1})
    return {"anyOf": [lit, *dyn]}


@dataclass(frozen=True)
class InputKind:
    """Annotated marker: the kind of a module input field."""

    kind: str


_PARSED = (Lit, RandomRange, RandomChance, AttrRef, UserRef, Curve, Expr, HelperCall)


def _input_type(kind: str):
    return Annotated[Dyn, PlainValidator(lambda v: v if isinstance(v, _PARSED) else parse(v, kind)),
                     WithJsonSchema(_schema(kind)), InputKind(kind)]


def field_kind(model: type, name: str) -> str | None:
    """The kind of input field `name` of a ModuleInputs model, None if not an input."""
    info = model.model_fields[name]
    todo = [*info.metadata, info.annotation]
    while todo:
        m = todo.pop()
        if isinstance(m, InputKind):
            return m.kind
        todo += getattr(m, "__metadata__", ())
        todo += getattr(m, "__args__", ())
    return None


Float = _input_type(FLOAT)
Vec3 = _input_type(VEC3)
Vec4 = _input_type(VEC4)
Bool = _input_type(BOOL)
Int = _input_type(INT)
TYPE_OF_KIND = {FLOAT: Float, VEC3: Vec3, VEC4: Vec4, BOOL: Bool, INT: Int}


# ---- helpers ----------------------------------------------------------------------

HELPERS: dict[str, "Helper"] = {}


class Helper:
    """A module-specific dynamic input, e.g. {"calculate_particle_radius": {...}}."""

    name: ClassVar[str]
    kind: ClassVar[str]
    Args: ClassVar[type]  # a pydantic model of the helper's arguments

    def __init_subclass__(cls, **kw):
        super().__init_subclass__(**kw)
        HELPERS[cls.name] = cls()

    def parse(self, raw: Any) -> dict:
        try:
            args = self.Args.model_validate(raw)
        except ValidationError as e:
            err = e.errors()[0]
            where = ".".join(str(x) for x in err["loc"])
            _fail(f"{self.name}.{where}: {err['msg']}")
        return self.normalize(args)

    def normalize(self, args: Any) -> dict:
        """Validated arguments -> the plain dict `compile` reads."""
        return args.model_dump()

    def reads(self, args: dict) -> dict[str, str]:
        return {}

    def compile(self, args: dict, ctx: Any, path: str) -> Callable:
        raise NotImplementedError


# ---- dataflow and type checks -----------------------------------------------------

def references(dyn: Dyn, kind: str, kind_of: Callable[[str], str | None],
               known: tuple[str, ...] = ()) -> tuple[set[str], list[str]]:
    """(attribute/engine/user names read, problems) for an input of `kind`.

    `kind_of(name)` gives the kind of a readable name, or None when unknown; `known`
    are the names offered as did-you-mean.
    """
    if isinstance(dyn, AttrRef):
        k = kind_of(dyn.name)
        if k is None:
            return {dyn.name}, [f"unknown attribute {dyn.name!r}"]
        if k != kind and not (k == INT and kind == FLOAT):
            return {dyn.name}, [f"{dyn.name} is a {k}, this input needs a {kind}"]
        return {dyn.name}, []
    if isinstance(dyn, UserRef):
        full = "User." + dyn.name
        k = kind_of(full)
        if k is None:
            return set(), [f"unknown user parameter {dyn.name!r}"]
        if k != kind:
            return {full}, [f"user parameter {dyn.name} is a {k}, this input needs a {kind}"]
        return {full}, []
    if isinstance(dyn, Curve):
        k = kind_of(dyn.of)
        if k is None:
            return {dyn.of}, [f"curve of unknown attribute {dyn.of!r}"]
        if k != FLOAT:
            return {dyn.of}, [f"curve of {dyn.of}, a {k}: it needs a float"]
        return {dyn.of}, []
    if isinstance(dyn, Expr):
        def resolve(name):
            k = kind_of(name)
            if k is None:
                raise _expr.unknown_name(name, known)
            return k, None
        try:
            c = _expr.compile_tree(dyn.tree, resolve, build=False)
        except _expr.ExprError as e:
            return set(), [f"expr: {e}"]
        if c.kind != kind and {c.kind, kind} != {INT, FLOAT}:
            return c.names, [f"expr gives a {c.kind}, this input needs a {kind}"]
        return c.names, []
    if isinstance(dyn, HelperCall):
        reads = dyn.helper.reads(dyn.args)
        return set(reads), [f"{dyn.helper.name} reads {n}, which is not available"
                            for n in reads if kind_of(n) is None]
    return set(), []


# ---- compilation to ti.func -------------------------------------------------------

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


def vec_from(block: ParamBlock, base: int, n: int):
    """A ti.func giving the n floats at block.field[base:base+n] (a scalar when n == 1)."""
    if n == 1:
        @ti.func
        def s():
            return block.field[base]
        return s

    @ti.func
    def v():
        return ti.Vector([block.field[base + k] for k in ti.static(range(n))], dt=ti.f32)
    return v


def _flat(value: Any) -> list[float]:
    if isinstance(value, tuple):
        return list(value)
    return [float(value)]


def compile_input(dyn: Dyn, kind: str, ctx: Any, path: str) -> Callable:
    """A ti.func(i) -> value of `kind` for particle i."""
    if isinstance(dyn, Lit):
        base = ctx.param(_flat(dyn.value), path)
        get = vec_from(ctx.params, base, WIDTH[kind])
        if kind == BOOL:
            @ti.func
            def lit_b(i):
                return get() != 0.0
            return lit_b

        @ti.func
        def lit(i):
            return get()
        return lit
    if isinstance(dyn, RandomRange):
        n = WIDTH[kind]
        base = ctx.param(_flat(dyn.lo) + _flat(dyn.hi), path)
        lo, hi = vec_from(ctx.params, base, n), vec_from(ctx.params, base + n, n)
        draws = [ctx.uniform(ctx.next_draw()) for _ in range(n)]
        if n == 1:
            u0 = draws[0]

            @ti.func
            def rr1(i):
                return lo() + (hi() - lo()) * u0(i)
            return rr1

        @ti.func
        def rrn(i):
            u = ti.Vector([draws[k](i) for k in ti.static(range(n))], dt=ti.f32)
            return lo() + (hi() - lo()) * u
        return rrn
    if isinstance(dyn, RandomChance):
        base = ctx.param([dyn.p], path)
        p = vec_from(ctx.params, base, 1)
        u = ctx.uniform(ctx.next_draw())

        @ti.func
        def chance(i):
            return u(i) < p()
        return chance
    if isinstance(dyn, AttrRef):
        return ctx.reader(dyn.name, kind)
    if isinstance(dyn, UserRef):
        return ctx.reader("User." + dyn.name, kind)
    if isinstance(dyn, Curve):
        return _compile_curve(dyn, kind, ctx, path)
    if isinstance(dyn, Expr):
        c = _expr.compile_tree(dyn.tree, lambda name: (ctx.kind_of(name), ctx.reader(name)))
        if c.kind != kind and {c.kind, kind} == {INT, FLOAT}:
            f, to = c.func, ti.f32 if kind == FLOAT else ti.i32

            @ti.func
            def cast(i):  # an int input from a float expression truncates toward zero
                return ti.cast(f(i), to)
            return cast
        return c.func
    if isinstance(dyn, HelperCall):
        return dyn.helper.compile(dyn.args, ctx, path)
    raise TypeError(f"cannot compile {dyn!r}")


def _compile_curve(dyn: Curve, kind: str, ctx: Any, path: str) -> Callable:
    n, w = len(dyn.keys), WIDTH[kind]
    times = ctx.param([t for t, _ in dyn.keys], path + ".t")
    vals = ctx.param([x for _, v in dyn.keys for x in _flat(v)], path + ".v")
    block = ctx.params
    of = ctx.reader(dyn.of, FLOAT)
    val = [vec_from(block, vals + k * w, w) for k in range(n)]

    @ti.func
    def curve(i):
        t = of(i)
        r = val[0]()
        for s in ti.static(range(1, n)):
            t0, t1 = block.field[times + s - 1], block.field[times + s]
            if t > t0:
                a = ti.min((t - t0) / ti.max(t1 - t0, 1e-12), 1.0)
                r = val[s - 1]() + (val[s]() - val[s - 1]()) * a
        return r
    return curve


def shape_of(v: Any) -> Any:
    """What of a parsed input the compiled code depends on: everything but its numbers.

    Two graphs whose module inputs have equal shapes differ only in values that live in
    the parameter field, so a live edit between them needs no recompile.
    """
    if isinstance(v, Lit):
        return ("lit", len(_flat(v.value)))
    if isinstance(v, RandomRange):
        return ("random_range", len(_flat(v.lo)))
    if isinstance(v, RandomChance):
        return ("random_chance",)
    if isinstance(v, (AttrRef, UserRef)):
        return (type(v).__name__, v.name)
    if isinstance(v, Curve):
        return ("curve", len(v.keys), len(_flat(v.keys[0][1])), v.of)
    if isinstance(v, Expr):
        return ("expr", v.src)  # constants in an expression are compiled in
    if isinstance(v, HelperCall):
        return ("helper", v.helper.name, shape_of(v.args))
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

