"""{"expr": "Particles.Mass * 2.0 if Particles.Age > 1 else 0.5"}: the expression language
(modules/_expr.py: parsed by a grammar, type-checked, compiled to Taichi; never eval'd).
Its constants are compiled in: editing the text recompiles the emitter."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

from .. import _expr
from .._base import ATTRIBUTES, FLOAT, INT
from .._ti import ti
from . import InputKind, fail


@dataclass(frozen=True)
class Expr(InputKind):
    src: str
    tree: Any = field(compare=False, repr=False)  # equal text, equal tree; lark's
    # Tree.__eq__/__hash__ recurse, which a deep expression would overflow

    key = "expr"
    value_schema = {"type": "string"}
    summary = "an expression of attributes, Engine.*, User.* (see the README)"

    @classmethod
    def parse(cls, raw: dict, kind: str) -> "Expr":
        val = raw[cls.key]
        if not isinstance(val, str):
            fail("expr takes a string")
        try:
            return cls(val, _expr.parse(val))
        except _expr.ExprError as e:
            fail(f"expr: {e}")

    def _typed(self, kind_of, known=(), missing: set | None = None) -> _expr.Compiled:
        def resolve(name):
            k = kind_of(name)
            if k is None and missing is not None and name in ATTRIBUTES:
                missing.add(name)  # a table attribute nothing writes: the caller says so
                return ATTRIBUTES[name].kind, None
            if k is None:
                raise _expr.unknown_name(name, known)
            return k, None
        return _expr.compile_tree(self.tree, resolve, build=False)

    def reads(self, kind: str, kind_of, known=()) -> tuple[set[str], list[str]]:
        missing: set[str] = set()
        try:
            c = self._typed(kind_of, known, missing)
        except _expr.ExprError as e:
            return missing, [f"expr: {e}"]
        if missing:
            return c.names | missing, []
        if c.kind != kind and {c.kind, kind} != {INT, FLOAT}:
            return c.names, [f"expr gives a {c.kind}, this input needs a {kind}"]
        return c.names, []

    def kind_given(self, kind_of) -> str | None:
        try:
            return self._typed(kind_of).kind
        except _expr.ExprError:
            return None

    def compile(self, kind: str, ctx: Any, path: str) -> Callable:
        def resolve(name):
            k = ctx.kind_of(name)
            if k is None:
                raise _expr.unknown_name(name, ())
            return k, ctx.reader(name)
        c = _expr.compile_tree(self.tree, resolve)
        if c.kind != kind and {c.kind, kind} == {INT, FLOAT}:
            f, to = c.func, ti.f32 if kind == FLOAT else ti.i32

            @ti.func
            def cast(i):  # an int input from a float expression truncates toward zero
                return ti.cast(f(i), to)
            return cast
        return c.func

    def shape(self) -> Any:
        return (self.key, self.src)  # constants in an expression are compiled in
