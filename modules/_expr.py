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
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from lark import Lark, Token, Tree
from lark.exceptions import UnexpectedInput

from ._base import BOOL, FLOAT, FLOAT32_MAX, INT, VEC3, VEC4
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


MAX_CHARS = 20_000
MAX_NODES = 1_024  # operations, names and numbers: each is one step of the compiled program
# (Taichi compiles ~100 steps a second on one core; nesting depth itself has no limit)


def parse(src: str) -> Tree:
    if len(src) > MAX_CHARS:
        raise ExprError(f"expression of {len(src):,} characters; the limit is {MAX_CHARS:,}",
                        MAX_CHARS + 1)
    try:
        tree = _parser.parse(src)
    except UnexpectedInput as e:
        col = getattr(e, "column", None)
        near = src[max(0, (col or 1) - 1):][:12]
        raise ExprError(f"syntax error at column {col} near {near!r}", col) from None
    nodes, stack = 0, [tree]
    while stack:  # iterative: a tree may be thousands of levels deep
        t = stack.pop()
        nodes += 1
        if nodes > MAX_NODES:
            col = next((c.column for c in t.children if isinstance(c, Token)), None)
            raise ExprError(f"expression of more than {MAX_NODES:,} operations, names and "
                            f"numbers (the limit; split it with attributes or user "
                            f"parameters)", col)
        stack.extend(c for c in t.children if isinstance(c, Tree))
    check_constants(tree, src)
    return tree


# ---- constants: Taichi compiles with fast math, which assumes no float is inf or NaN ----
# A constant that is not finite, or constant factors (terms) that LLVM may reassociate
# into one that is not (`x * 1e30 * 1e30` is `x * 1e60`), is then undefined behaviour:
# the finite guard's test folds away and a kernel's loop may never end (issue 41).
# Refused at parse, with the column. Values are folded as float32, as the kernel would.

_LOG_MAX = math.log10(FLOAT32_MAX)
_NP_FUNCS: dict[str, Callable] = {
    "sin": np.sin, "cos": np.cos, "tan": np.tan, "sqrt": np.sqrt, "abs": np.abs,
    "exp": np.exp, "log": np.log, "floor": np.floor, "min": np.minimum, "max": np.maximum,
    "clamp": lambda x, lo, hi: np.minimum(np.maximum(x, lo), hi),
    "lerp": lambda a, b, t: a + (b - a) * t,
    "length": lambda v: np.sqrt(np.sum(v * v, dtype=np.float32)),
    "normalize": lambda v: v / np.sqrt(np.sum(v * v, dtype=np.float32) + np.float32(1e-12)),
    "dot": lambda a, b: np.sum(a * b, dtype=np.float32),
    "cross": lambda a, b: np.cross(a, b).astype(np.float32),
    "vec3": lambda *a: np.array(a, np.float32), "vec4": lambda *a: np.array(a, np.float32),
    "select": lambda c, a, b: a if c else b,
}
_NP_BIN = {"+": np.add, "-": np.subtract, "*": np.multiply, "/": np.divide}


def _column(t: Tree) -> int | None:
    """The column of a subtree's leftmost token."""
    stack: list = [t]
    while stack:
        n = stack.pop()
        if isinstance(n, Token):
            return n.column
        stack.extend(reversed(n.children))
    return None


def _text(t: Tree, src: str) -> str:
    """The source text of a subtree (its first token to its last, brackets aside)."""
    first = _column(t)
    stack: list = [t]
    last = None
    while stack:
        n = stack.pop()
        if isinstance(n, Token):
            last = n.end_column
            break
        stack.extend(n.children)
    if first is None or last is None:
        return src
    end = last - 1
    while src.count("(", first - 1, end) > src.count(")", first - 1, end):
        close = src.find(")", end)  # a call's brackets are no tokens of the tree
        if close < 0:
            return src
        end = close + 1
    return src[first - 1:end]


def _magnitude(v) -> float:
    """log10 of a constant's largest component (-inf for 0)."""
    m = float(np.max(np.abs(np.asarray(v, np.float64))))
    return math.log10(m) if m > 0 else -math.inf


def check_constants(tree: Tree, src: str) -> None:
    """Raise ExprError where a constant (sub)expression is not finite in float32, where a
    constant divides by zero, or where a chain of products (sums) holds constant factors
    (terms) that would overflow if folded together."""
    value: dict[int, object] = {}  # id(subtree) -> its float32 value, or None: not constant
    # id -> (log10 of the |factors| > 1 of its * / chain, of the |factors| < 1): a divisor's
    # swap places; for a + - chain, the summed |terms|
    grows: dict[int, tuple[float, float]] = {}
    sums: dict[int, float] = {}
    for t, subs in _post_order(tree):
        vals = [value.get(id(c)) for c in subs]
        v = _fold(t, subs, vals)
        if v is not None and not isinstance(v, bool) and not np.all(np.isfinite(v)):
            raise ExprError(f"{_text(t, src)!r} is {_shown(v)} in float32 (column "
                            f"{_column(t)}); a constant that is not finite cannot be "
                            f"compiled", _column(t))
        value[id(t)] = v
        if t.data == "binop":
            _chain(t, subs, vals, grows, sums, src)
    return None


def _shown(v) -> str:
    a = np.atleast_1d(np.asarray(v, np.float32))
    return str(a[0]) if a.size == 1 else "(" + ", ".join(str(x) for x in a) + ")"


def _fold(t: Tree, subs: list[Tree], vals: list):
    d = t.data
    if d == "number":  # one beyond float32 is the type check's to report
        v = float(t.children[0])
        return np.float32(v) if v <= FLOAT32_MAX else None
    if d in ("true", "false"):
        return d == "true"
    if d == "name":
        return np.float32(math.pi) if str(t.children[0]) == "pi" else None
    if any(x is None for x in vals):
        return None
    with np.errstate(all="ignore"):
        if d == "neg":
            return -vals[0] if not isinstance(vals[0], bool) else None
        if d == "member":
            k = _COMPONENTS[str(t.children[1])]
            a = np.atleast_1d(vals[0])
            return np.float32(a[k]) if a.size > k else None
        if d == "binop":
            a, b = vals
            if isinstance(a, bool) or isinstance(b, bool):
                return None
            return np.asarray(_NP_BIN[str(t.children[1])](a, b), np.float32)
        if d == "call" and str(t.children[0]) in _NP_FUNCS:
            try:
                out = _NP_FUNCS[str(t.children[0])](*vals)
            except (TypeError, ValueError):
                return None  # the type check says what is wrong
            return out if isinstance(out, bool) else np.asarray(out, np.float32)
    return None  # comparisons, logic and selects: not numbers that could overflow


def _chain(t: Tree, subs, vals, grows, sums, src: str) -> None:
    op = str(t.children[1])
    if op in "*/":
        up = down = 0.0
        for side, (c, v) in enumerate(zip(subs, vals)):
            if v is not None and not isinstance(v, bool):
                m = _magnitude(v)
                if side == 1 and op == "/" and m == -math.inf:
                    raise ExprError(f"division by the constant 0 (column {_column(c)})",
                                    _column(c))
                m = -m if side == 1 and op == "/" else m
                u, w = (max(m, 0.0), min(m, 0.0))
            elif c.data == "binop" and id(c) in grows:
                u, w = grows[id(c)]
                if side == 1 and op == "/":
                    u, w = -w, -u
            else:
                continue
            up, down = up + u, down + w
        grows[id(t)] = (up, down)
        if up > _LOG_MAX:
            raise ExprError(f"{_text(t, src)!r}: its constant factors multiply to about "
                            f"1e{up:.0f}, beyond "
                            f"float32 (fast math may fold them together: write one "
                            f"constant, or use a user parameter)", _column(t))
    else:
        total = 0.0
        for c, v in zip(subs, vals):
            if v is not None and not isinstance(v, bool):
                total += 10 ** _magnitude(v) if _magnitude(v) > -math.inf else 0.0
            elif c.data == "binop" and id(c) in sums:
                total += sums[id(c)]
        sums[id(t)] = total
        if total > FLOAT32_MAX:
            raise ExprError(f"{_text(t, src)!r}: its constant terms add up to {total:.3g}, "
                            f"beyond float32 (fast "
                            f"math may fold them together)", _column(t))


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


class _Program:
    """A straight-line program: step k is `fns[k](i)` (a leaf: an attribute read or a
    constant) or `fns[k](value of step a, value of step b, ...)`. One ti.func runs it
    with the steps unrolled, so an expression of any depth compiles without nesting
    (nested ti.func closures hit Python's recursion limit at ~50 levels)."""

    def __init__(self, build: bool):
        self.build = build
        self.fns: list[Callable] = []
        self.args: list[tuple[int, ...] | None] = []

    def _add(self, f: Callable, args: tuple[int, ...] | None) -> int | None:
        if not self.build:
            return None
        self.fns.append(f)
        self.args.append(args)
        return len(self.fns) - 1

    def leaf(self, f: Callable | None) -> int | None:
        return self._add(f, None)

    def const(self, v: float | int, as_float: bool = True) -> int | None:
        if not self.build:
            return None

        if as_float:
            @ti.func
            def c(i):
                return ti.cast(v, ti.f32)
            return self.leaf(c)

        @ti.func
        def b(i):
            return v
        return self.leaf(b)

    def apply(self, g: Callable, *refs: int | None) -> int | None:
        return self._add(g, tuple(refs))

    def component(self, ref: int | None, k: int) -> int | None:
        if not self.build:
            return None

        @ti.func
        def c(a):
            return a[k]
        return self.apply(c, ref)

    def func(self, out: int) -> Callable:
        fns, args = self.fns, [a or () for a in self.args]
        arity = [-1 if a is None else len(a) for a in self.args]

        @ti.func
        def run(i):
            regs = []
            for k in ti.static(range(len(fns))):
                if ti.static(arity[k] == -1):
                    v = fns[k](i)
                    ti.static(regs.append(v))
                elif ti.static(arity[k] == 1):
                    v = fns[k](regs[args[k][0]])
                    ti.static(regs.append(v))
                elif ti.static(arity[k] == 2):
                    v = fns[k](regs[args[k][0]], regs[args[k][1]])
                    ti.static(regs.append(v))
                elif ti.static(arity[k] == 3):
                    v = fns[k](regs[args[k][0]], regs[args[k][1]], regs[args[k][2]])
                    ti.static(regs.append(v))
                else:
                    v = fns[k](regs[args[k][0]], regs[args[k][1]], regs[args[k][2]],
                               regs[args[k][3]])
                    ti.static(regs.append(v))
            return regs[ti.static(out)]
        return run


def _subtrees(t: Tree) -> list[Tree]:
    return [c for c in t.children if isinstance(c, Tree)]


def _post_order(tree: Tree):
    """(subtree, its subtrees), each after its subtrees; iterative: no Python recursion,
    whatever the expression's depth."""
    stack: list[tuple[Tree, bool]] = [(tree, False)]
    while stack:
        t, children_done = stack.pop()
        subs = _subtrees(t)
        if subs and not children_done:
            stack.append((t, True))
            stack.extend((c, False) for c in reversed(subs))
            continue
        yield t, subs


def compile_tree(tree: Tree, resolve: Resolver, build: bool = True) -> Compiled:
    """Type-check `tree` and (with `build`) compile it to one ti.func(i). Iterative: no
    Python recursion, whatever the expression's depth."""
    names: set[str] = set()
    prog = _Program(build)
    done: dict[int, tuple[str, int | None]] = {}  # id(subtree) -> (kind, step)
    if not isinstance(tree, Tree):
        raise ExprError(f"unexpected {tree!s}")
    for t, subs in _post_order(tree):
        done[id(t)] = _node(t, [done.pop(id(c)) for c in subs], prog, resolve, names)
    kind, out = done[id(tree)]
    return Compiled(kind, prog.func(out) if build else None, names)


def _node(t: Tree, args: list[tuple[str, int | None]], prog: _Program, resolve: Resolver,
          names: set[str]) -> tuple[str, int | None]:
    """(kind, step) of one node, given its subtrees' (kind, step) in order."""
    d = t.data
    if d == "number":
        v = float(t.children[0])
        if not v <= FLOAT32_MAX:
            raise ExprError(f"{t.children[0]!s} is beyond float32 (at most 3.4e38)",
                            t.children[0].column)
        return FLOAT, prog.const(v)
    if d in ("true", "false"):
        return BOOL, prog.const(1 if d == "true" else 0, as_float=False)
    if d == "name":
        return _name(str(t.children[0]), t.children[0], prog, resolve, names)
    if d == "member":
        (k, f), comp = args[0], t.children[1]
        return FLOAT, prog.component(f, _component_index(k, str(comp), "the value", comp.column))
    if d == "neg":
        k, f = args[0]
        if k not in _FLOATLIKE:
            raise ExprError(f"cannot negate a {k}")
        return k, prog.apply(_neg, f)
    if d == "binop":
        (ka, fa), (kb, fb), op = args[0], args[1], str(t.children[1])
        if ka not in _FLOATLIKE or kb not in _FLOATLIKE:
            raise ExprError(f"'{op}' needs numbers or vectors, got {ka} and {kb}")
        if ka != kb and FLOAT not in (ka, kb):
            raise ExprError(f"'{op}' between {ka} and {kb}")
        if ka != kb and op in "+-":
            raise ExprError(f"'{op}' between {ka} and {kb}: use a vector on both sides")
        return (ka if ka != FLOAT else kb), prog.apply(_BIN[op], fa, fb)
    if d == "compare":
        (ka, fa), (kb, fb), op = args[0], args[1], str(t.children[1])
        if ka != FLOAT or kb != FLOAT:
            if not (op in ("==", "!=") and ka == kb == BOOL):
                raise ExprError(f"'{op}' compares numbers, got {ka} and {kb}")
        return BOOL, prog.apply(_BIN[op], fa, fb)
    if d in ("and_", "or_"):
        (ka, fa), (kb, fb) = args
        if ka != BOOL or kb != BOOL:
            raise ExprError(f"'{d[:-1]}' needs bools, got {ka} and {kb}")
        return BOOL, prog.apply(_and if d == "and_" else _or, fa, fb)
    if d == "not_":
        k, f = args[0]
        if k != BOOL:
            raise ExprError(f"'not' needs a bool, got {k}")
        return BOOL, prog.apply(_not, f)
    if d == "ifelse":
        (ka, fa), (kc, fc), (kb, fb) = args
        if kc != BOOL:
            raise ExprError(f"'if' needs a bool condition, got {kc}")
        if ka != kb:
            raise ExprError(f"'if' branches differ: {ka} and {kb}")
        return ka, prog.apply(_select, fc, fa, fb)
    if d == "call":
        fname = str(t.children[0])
        if fname not in FUNCS:
            raise ExprError(_unknown("function", fname, FUNCS), t.children[0].column)
        kindfn, g, arity = FUNCS[fname]
        if len(args) != arity:
            raise ExprError(f"{fname}() takes {arity} argument(s), got {len(args)}")
        kind = kindfn(*[k for k, _ in args])
        return kind, prog.apply(g, *[f for _, f in args])
    raise ExprError(f"unsupported syntax: {d}")


def _name(n: str, tok: Token, prog: _Program, resolve: Resolver,
          names: set[str]) -> tuple[str, int | None]:
    if n == "pi":
        return FLOAT, prog.const(3.141592653589793)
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
            return FLOAT, prog.component(prog.leaf(f), index)
        if e.column is None:
            e.column = tok.column
        raise
    names.add(n)
    if kind == INT:
        return FLOAT, prog.apply(_to_float, prog.leaf(f))
    return kind, prog.leaf(f)


@func
def _to_float(a):
    return ti.cast(a, ti.f32)


@func
def _not(a):
    return a == 0


@func
def _neg(a):
    return -a


def _unknown(what: str, name: str, known) -> str:
    close = difflib.get_close_matches(name, list(known), n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return f"unknown {what} {name!r}{hint}"


def unknown_name(name: str, known) -> ExprError:
    return ExprError(_unknown("name", name, known))
