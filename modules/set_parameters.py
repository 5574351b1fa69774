"""Set Parameters: write any particle attributes from inputs, in the listed order.

A name not in Niagara's attribute table declares a custom attribute whose kind comes
from its literal value (number, bool, 3- or 4-vector). A name one typo away from a
known attribute is an error, with a did-you-mean, rather than a new attribute.
"""

import difflib
from typing import Any

import taichi as ti
from pydantic_core import PydanticCustomError

from ._base import ATTRIBUTES, BOOL, FLOAT, PARTICLE_STAGES, VEC3, VEC4, Module, ModuleInputs, Piece
from ._inputs import compile_input, parse


def _kind_of_literal(v: Any) -> str | None:
    if isinstance(v, bool):
        return BOOL
    if isinstance(v, (int, float)):
        return FLOAT
    if isinstance(v, list) and len(v) in (3, 4) and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        return VEC3 if len(v) == 3 else VEC4
    return None


class SetParameters(Module):
    name = "set_parameters"
    stages = PARTICLE_STAGES
    summary = "write attributes from inputs ({attribute: input})"

    class Inputs(ModuleInputs):
        values: dict[str, Any]
        """attribute name -> input (literal or dynamic)"""

    @classmethod
    def parse(cls, raw: dict):
        inputs, errors = super().parse(raw)
        if inputs is None:
            return None, errors
        parsed: dict[str, tuple[str, Any]] = {}
        for name, value in inputs.values.items():
            loc = ("values", name)
            if not name.startswith("Particles."):
                errors.append((loc, "set_parameters writes particle attributes "
                               "(names start with 'Particles.')", "takifx"))
                continue
            kind = ATTRIBUTES[name].kind if name in ATTRIBUTES else None
            if kind is None:
                close = difflib.get_close_matches(name, list(ATTRIBUTES), n=1, cutoff=0.85)
                if close:
                    errors.append((loc, f"unknown attribute {name!r}; did you mean {close[0]!r}?",
                                   "takifx"))
                    continue
                kind = _kind_of_literal(value)
                if kind is None:
                    errors.append((loc, "a new attribute takes its type from a literal value "
                                   "(number, bool, [x, y, z] or [r, g, b, a])", "takifx"))
                    continue
            try:
                parsed[name] = (kind, parse(value, kind))
            except PydanticCustomError as e:
                errors.append((loc, e.message(), "takifx"))
        if errors:
            return None, errors
        inputs.values = parsed
        return inputs, []

    def read_set(self) -> dict[str, str]:
        return {}

    def input_refs(self):
        return [(("values", n), k, d) for n, (k, d) in self.inputs.values.items()]

    def write_set(self) -> dict[str, str]:
        return {n: k for n, (k, _) in self.inputs.values.items()}

    def build(self, ctx) -> Piece:
        setters = []
        for name, (kind, dyn) in self.inputs.values.items():
            f = compile_input(dyn, kind, ctx, f"{self.path}.values.{name}")
            setters.append((ctx.attr(name), f))

        @ti.func
        def body(i):
            for k in ti.static(range(len(setters))):
                setters[k][0][i] = setters[k][1](i)
        return Piece(body)
