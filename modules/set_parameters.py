"""Set Parameters: write any particle attributes from inputs, in the listed order.

A name not in Niagara's attribute table declares a custom attribute. Its kind comes
from its input: a literal's shape (number -> float, [x, y, z] -> vec3, [r, g, b, a] ->
vec4, true/false -> bool), a random_range's bounds, random_chance -> bool, a curve's
values, a helper's result, or — for an attribute, user parameter or expression — the
kind of what it reads (settled by the check pass, in dataflow order). A name one typo
away from a known attribute is an error, with a did-you-mean, rather than a new one.
"""

import difflib
from typing import Any

from pydantic_core import PydanticCustomError

from .api import (
    ATTRIBUTES,
    BOOL,
    FLOAT,
    INT,
    PARTICLE_STAGES,
    VEC3,
    VEC4,
    Module,
    ModuleInputs,
    Piece,
    parse,
    ti,
)

_NEW_KINDS = (FLOAT, VEC3, VEC4, BOOL, INT)


def _parse_new(value: Any) -> tuple[str | None, Any]:
    """(kind or None when the graph decides it, parsed input) of a new attribute's input."""
    first = None
    for kind in _NEW_KINDS:
        try:
            dyn = parse(value, kind)
        except PydanticCustomError as e:
            first = first or e
            continue
        return dyn.kind_given(lambda name: None), dyn
    raise first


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
        parsed: dict[str, tuple[str | None, Any]] = {}
        for name, value in inputs.values.items():
            loc = ("values", name)
            if not name.startswith("Particles."):
                errors.append((loc, "set_parameters writes particle attributes "
                               "(names start with 'Particles.')", "takifx"))
                continue
            try:
                if name in ATTRIBUTES:
                    parsed[name] = (ATTRIBUTES[name].kind, parse(value, ATTRIBUTES[name].kind))
                    continue
                close = difflib.get_close_matches(name, list(ATTRIBUTES), n=1, cutoff=0.85)
                if close:
                    errors.append((loc, f"unknown attribute {name!r}; did you mean {close[0]!r}?",
                                   "takifx"))
                    continue
                parsed[name] = _parse_new(value)
            except PydanticCustomError as e:
                errors.append((loc, e.message(), "takifx"))
        if errors:
            return None, errors
        inputs.values = parsed
        return inputs, []

    @classmethod
    def writes_of_raw(cls, raw: dict) -> set[str]:
        values = raw.get("values")
        return set(values) if isinstance(values, dict) else set()

    def read_set(self) -> dict[str, str]:
        return {}

    def input_refs(self):
        return [(("values", n), k, d) for n, (k, d) in self.inputs.values.items() if k is not None]

    def write_set(self) -> dict[str, str]:
        return {n: k for n, (k, _) in self.inputs.values.items()}

    def infer_writes(self, kind_of) -> list[tuple[tuple, str]]:
        problems = []
        for name, (kind, dyn) in list(self.inputs.values.items()):
            if kind is None:
                kind = dyn.kind_given(kind_of)
                if kind is None:  # an unknown name: report it as the input's problem
                    reads, errs = dyn.reads(FLOAT, kind_of)
                    problems.append((("values", name), errs[0] if errs else
                                     f"cannot tell the type of the new attribute {name}"))
                    continue
                self.inputs.values[name] = (kind, dyn)
        return problems

    def build(self, ctx) -> Piece:
        setters = []
        for name, (kind, dyn) in self.inputs.values.items():
            f = dyn.compile(kind, ctx, f"{self.path}.values.{name}")
            setters.append((ctx.attr(name), f))

        @ti.func
        def body(i):
            for k in ti.static(range(len(setters))):
                setters[k][0][i] = setters[k][1](i)
        return Piece(body)
