"""The `expr` dynamic input: a small, typed expression language compiled to ti.func.

    {"expr": "Particles.Mass * 2.0 + sin(Engine.Time)"}
    {"expr": "vec3(0, 0, -980) * Particles.Mass if Particles.Age > 1 else vec3(0, 0, 0)"}

The text is parsed by a lark grammar into a tree, type-checked, and each node turned
into a `ti.func` closure. Python's `eval` is never involved: names resolve only to
attributes (Particles.*, Engine.*, User.*), a `.x/.y/.z/.w` component of any vector
(`Particles.Velocity.z`, `(a - b).x`, `vec3(1, 2, 3).y`), and the
functions of FUNCS. Kinds: float, bool, vec3, vec4 (int attributes read as float).
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from typing import Callable

from lark import Lark, Token, Tree
from lark.exceptions import UnexpectedInput

from ._base import BOOL, FLOAT, INT, VEC3, VEC4
from ._ti import func, ti

GRAMMAR = r"""
?start: cond
?cond: or_expr
     | or_expr "if" or_expr "else" cond      -> ifelse
?or_expr: and_expr | or_expr "or" and_expr   -> or_
?and_expr: not_expr | and_expr "and" not_expr -> and_
?not_expr: comparison | "not" not_expr       -> not_
?comparison: sum | sum COMP sum              -> compare
?sum: product | sum ADDOP product            -> binop
?product: unary | product MULOP unary        -> binop
?unary: postfix | "-" unary                  -> neg
?postfix: atom | postfix "." COMPONENT       -> member
?atom: NUMBER                                -> number
     | "true"                                -> true
     | "false"                               -> false
     | NAME "(" [cond ("," cond)*] ")"       -> call
     | NAME                                  -> name
     | "(" cond ")"
COMP: "<=" | ">=" | "==" | "!=" | "<" | ">"
ADDOP: "+" | "-"
MULOP: "*" | "/"
COMPONENT.2: /[xyzw](?![A-Za-z0-9_])/
NAME: /[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*/
NUMBER: /(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?/
%import common.WS
%ignore WS
"""

_parser = Lark(GRAMMAR, parser="lalr", maybe_placeholders=False)


class ExprError(ValueError):
    """A problem in an expression; `column` is 1-based within the expression text."""

    def __init__(self, message: str, column: int | None = None):
        super().__init__(message)
        self.column = column


def parse(src: str) -> Tree:
    try:
        return _parser.parse(src)
    except UnexpectedInput as e:
        col = getattr(e, "column", None)
        near = src[max(0, (col or 1) - 1):][:12]
        raise ExprError(f"syntax error at column {col} near {near!r}", col) from None


# ---- ti.func building blocks ------------------------------------------------------

@func
def _add(a, b):
    return a + b


@func
def _sub(a, b):
    return a - b


@func
def _mul(a, b):
    return a * b


@func
def _div(a, b):
    return a / b


@func
def _lt(a, b):
    return a < b


@func
def _le(a, b):
    return a <= b


@func
def _gt(a, b):
    return a > b


@func
def _ge(a, b):
    return a >= b


@func
def _eq(a, b):
    return a == b


@func
def _ne(a, b):
    return a != b


@func
def _and(a, b):
    return (a != 0) & (b != 0)


@func
def _or(a, b):
    return (a != 0) | (b != 0)


@func
def _clamp(x, lo, hi):
    return ti.min(ti.max(x, lo), hi)


@func
def _lerp(a, b, t):
    return a + (b - a) * t


@func
def _select(c, a, b):
    return ti.select(c != 0, a, b)


@func
def _length(v):
    return v.norm()


@func
def _normalize(v):
    return v.normalized(1e-12)


@func
def _dot(a, b):
    return a.dot(b)


@func
def _cross(a, b):
    return a.cross(b)


@func
def _vec3(x, y, z):
    return ti.Vector([x, y, z], dt=ti.f32)


@func
def _vec4(x, y, z, w):
    return ti.Vector([x, y, z, w], dt=ti.f32)


@func
def _sin(a):
    return ti.sin(a)


@func
def _cos(a):
    return ti.cos(a)


@func
def _tan(a):
    return ti.tan(a)


@func
def _sqrt(a):
    return ti.sqrt(a)


@func
def _abs(a):
    return ti.abs(a)


@func
def _exp(a):
    return ti.exp(a)


@func
def _log(a):
    return ti.log(a)


@func
def _floor(a):
    return ti.floor(a)


@func
def _min(a, b):
    return ti.min(a, b)


@func
def _max(a, b):
    return ti.max(a, b)


_BIN = {"+": _add, "-": _sub, "*": _mul, "/": _div, "<": _lt, "<=": _le, ">": _gt,
        ">=": _ge, "==": _eq, "!=": _ne}
_FLOATLIKE = (FLOAT, VEC3, VEC4)


def _same_or_scalar(name: str, *kinds: str) -> str:
    vec = {k for k in kinds if k != FLOAT}
    if any(k not in _FLOATLIKE for k in kinds) or len(vec) > 1:
        raise ExprError(f"{name}() takes numbers or vectors of one size, got {', '.join(kinds)}")
    return vec.pop() if vec else FLOAT


# name -> (result kind from arg kinds, ti.func)
FUNCS: dict[str, tuple[Callable[..., str], Callable, int]] = {
    "sin": (lambda a: _same_or_scalar("sin", a), _sin, 1),
    "cos": (lambda a: _same_or_scalar("cos", a), _cos, 1),
    "tan": (lambda a: _same_or_scalar("tan", a), _tan, 1),
    "sqrt": (lambda a: _same_or_scalar("sqrt", a), _sqrt, 1),
    "abs": (lambda a: _same_or_scalar("abs", a), _abs, 1),
    "exp": (lambda a: _same_or_scalar("exp", a), _exp, 1),
    "log": (lambda a: _same_or_scalar("log", a), _log, 1),
    "floor": (lambda a: _same_or_scalar("floor", a), _floor, 1),
    "min": (lambda a, b: _same_or_scalar("min", a, b), _min, 2),
    "max": (lambda a, b: _same_or_scalar("max", a, b), _max, 2),
    "clamp": (lambda a, b, c: _same_or_scalar("clamp", a, b, c), _clamp, 3),
    "lerp": (lambda a, b, c: _same_or_scalar("lerp", a, b, c), _lerp, 3),
    "length": (lambda a: _need("length", [a], [(VEC3,), (VEC4,)], FLOAT), _length, 1),
    "normalize": (lambda a: _need("normalize", [a], [(VEC3,), (VEC4,)], a), _normalize, 1),
    "dot": (lambda a, b: _need("dot", [a, b], [(VEC3, VEC3), (VEC4, VEC4)], FLOAT), _dot, 2),
    "cross": (lambda a, b: _need("cross", [a, b], [(VEC3, VEC3)], VEC3), _cross, 2),
    "vec3": (lambda *a: _need("vec3", list(a), [(FLOAT,) * 3], VEC3), _vec3, 3),
    "vec4": (lambda *a: _need("vec4", list(a), [(FLOAT,) * 4], VEC4), _vec4, 4),
    "select": (lambda c, a, b: _select_kind(c, a, b), _select, 3),
}


def _need(name, kinds, allowed, result):
    if tuple(kinds) not in allowed:
        want = " or ".join("(" + ", ".join(a) + ")" for a in allowed)
        raise ExprError(f"{name}() takes {want}, got ({', '.join(kinds)})")
    return result


def _select_kind(c, a, b):
    if c != BOOL:
        raise ExprError(f"select() needs a bool condition, got {c}")
    if a != b:
        raise ExprError(f"select() branches differ: {a} and {b}")
    return a


_COMPONENTS = {"x": 0, "y": 1, "z": 2, "w": 3}


def _component_index(kind: str, comp: str, what: str, column: int | None) -> int:
    if kind not in (VEC3, VEC4) or _COMPONENTS[comp] >= (3 if kind == VEC3 else 4):
        raise ExprError(f"{what} is {'an' if kind == INT else 'a'} {kind}: it has no .{comp}", column)
    return _COMPONENTS[comp]


@dataclass
class Compiled:
    kind: str
    func: Callable | None  # None when only type-checking
    names: set[str]


Resolver = Callable[[str], tuple[str, Callable | None]]
"""name -> (kind, ti.func(i) or None); raises ExprError for an unknown name."""


def compile_tree(tree: Tree, resolve: Resolver, build: bool = True) -> Compiled:
    names: set[str] = set()

    def lift(g, *fs):
        if not build:
            return None
        if len(fs) == 1:
            (fa,) = fs

            @ti.func
            def f1(i):
                return g(fa(i))
            return f1
        if len(fs) == 2:
            fa, fb = fs

            @ti.func
            def f2(i):
                return g(fa(i), fb(i))
            return f2
        if len(fs) == 3:
            fa, fb, fc = fs

            @ti.func
            def f3(i):
                return g(fa(i), fb(i), fc(i))
            return f3
        fa, fb, fc, fd = fs

        @ti.func
        def f4(i):
            return g(fa(i), fb(i), fc(i), fd(i))
        return f4

    def const(v: float):
        if not build:
            return None

        @ti.func
        def c(i):
            return ti.cast(v, ti.f32)
        return c

    def component(fa, k):
        if not build:
            return None

        @ti.func
        def c(i):
            return fa(i)[k]
        return c

    def to_float(fa):
        if not build:
            return None

        @ti.func
        def c(i):
            return ti.cast(fa(i), ti.f32)
        return c

    def walk(t) -> tuple[str, Callable | None]:
        if isinstance(t, Token):
            raise ExprError(f"unexpected {t!s}")
        d = t.data
        if d == "number":
            return FLOAT, const(float(t.children[0]))
        if d in ("true", "false"):
            if not build:
                return BOOL, None
            v = 1 if d == "true" else 0

            @ti.func
            def b(i):
                return v
            return BOOL, b
        if d == "name":
            return name(str(t.children[0]), t.children[0])
        if d == "member":
            (k, f), comp = walk(t.children[0]), t.children[1]
            return FLOAT, component(f, _component_index(k, str(comp), "the value", comp.column))
        if d == "neg":
            k, f = walk(t.children[0])
            if k not in _FLOATLIKE:
                raise ExprError(f"cannot negate a {k}")
            return k, lift(_sub, const(0.0), f) if k == FLOAT else lift(_neg, f)
        if d == "binop":
            (ka, fa), op, (kb, fb) = walk(t.children[0]), str(t.children[1]), walk(t.children[2])
            if ka not in _FLOATLIKE or kb not in _FLOATLIKE:
                raise ExprError(f"'{op}' needs numbers or vectors, got {ka} and {kb}")
            if ka != kb and FLOAT not in (ka, kb):
                raise ExprError(f"'{op}' between {ka} and {kb}")
            if ka != kb and op in "+-":
                raise ExprError(f"'{op}' between {ka} and {kb}: use a vector on both sides")
            return (ka if ka != FLOAT else kb), lift(_BIN[op], fa, fb)
        if d == "compare":
            (ka, fa), op, (kb, fb) = walk(t.children[0]), str(t.children[1]), walk(t.children[2])
            if ka != FLOAT or kb != FLOAT:
                if not (op in ("==", "!=") and ka == kb == BOOL):
                    raise ExprError(f"'{op}' compares numbers, got {ka} and {kb}")
            return BOOL, lift(_BIN[op], fa, fb)
        if d in ("and_", "or_"):
            (ka, fa), (kb, fb) = walk(t.children[0]), walk(t.children[1])
            if ka != BOOL or kb != BOOL:
                raise ExprError(f"'{d[:-1]}' needs bools, got {ka} and {kb}")
            return BOOL, lift(_and if d == "and_" else _or, fa, fb)
        if d == "not_":
            k, f = walk(t.children[0])
            if k != BOOL:
                raise ExprError(f"'not' needs a bool, got {k}")
            return BOOL, lift(_eq, f, const(0.0))
        if d == "ifelse":
            (ka, fa), (kc, fc), (kb, fb) = (walk(c) for c in t.children)
            if kc != BOOL:
                raise ExprError(f"'if' needs a bool condition, got {kc}")
            if ka != kb:
                raise ExprError(f"'if' branches differ: {ka} and {kb}")
            return ka, lift(_select, fc, fa, fb)
        if d == "call":
            fname = str(t.children[0])
            args = [walk(c) for c in t.children[1:]]
            if fname not in FUNCS:
                raise ExprError(_unknown("function", fname, FUNCS), t.children[0].column)
            kindfn, g, arity = FUNCS[fname]
            if len(args) != arity:
                raise ExprError(f"{fname}() takes {arity} argument(s), got {len(args)}")
            kind = kindfn(*[k for k, _ in args])
            return kind, lift(g, *[f for _, f in args])
        raise ExprError(f"unsupported syntax: {d}")

    def name(n: str, tok: Token) -> tuple[str, Callable | None]:
        if n == "pi":
            return FLOAT, const(3.141592653589793)
        try:
            kind, f = resolve(n)
        except ExprError as e:
            head, _, comp = n.rpartition(".")
            if comp in _COMPONENTS and head:
                try:
                    kind, f = resolve(head)
                except ExprError:
                    raise e from None
                index = _component_index(kind, comp, head, tok.column)
                names.add(head)
                return FLOAT, component(f, index)
            if e.column is None:
                e.column = tok.column
            raise
        names.add(n)
        if kind == INT:
            return FLOAT, to_float(f)
        return kind, f

    kind, func = walk(tree)
    return Compiled(kind, func, names)


@func
def _neg(a):
    return -a


def _unknown(what: str, name: str, known) -> str:
    close = difflib.get_close_matches(name, list(known), n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return f"unknown {what} {name!r}{hint}"


def unknown_name(name: str, known) -> ExprError:
    return ExprError(_unknown("name", name, known))
