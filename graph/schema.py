"""The JSON Schema of the format and the module table, both from the registered modules."""

from __future__ import annotations

from typing import Any

from takifx.modules import REGISTRY
from takifx.modules._inputs import Lit, field_kind

from .model import SystemGraph

CALL_LISTS = {"Emitter": ("emitter_update", "particle_spawn", "particle_update"),
              "SimulationStage": ("modules",)}


def json_schema() -> dict[str, Any]:
    schema = SystemGraph.model_json_schema(by_alias=True)
    defs = schema.setdefault("$defs", {})
    refs = []
    for name, cls in sorted(REGISTRY.items()):
        sub = cls.Inputs.model_json_schema()
        defs.update(sub.pop("$defs", {}))
        sub["properties"] = {"module": {"const": name, "description": cls.summary},
                             **sub.get("properties", {})}
        sub["required"] = ["module", *sub.get("required", [])]
        sub["title"] = name
        key = f"module.{name}"
        defs[key] = sub
        refs.append({"$ref": f"#/$defs/{key}"})
    defs["ModuleCall"] = {"oneOf": refs, "description": "a module call: {\"module\": name, inputs...}"}
    for model, keys in CALL_LISTS.items():
        for key in keys:
            defs[model]["properties"][key]["items"] = {"$ref": "#/$defs/ModuleCall"}
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    return schema


def _default(v: Any) -> str:
    if isinstance(v, Lit):
        v = v.value
    if isinstance(v, tuple):
        return "[" + ", ".join(f"{x:g}" for x in v) + "]"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:g}"
    return "none" if v is None else str(v)


def module_table() -> str:
    lines = []
    for name, cls in sorted(REGISTRY.items()):
        lines.append(f"{name}  [{', '.join(sorted(cls.stages))}]")
        if cls.summary:
            lines.append(f"    {cls.summary}")
        for fname, f in cls.Inputs.model_fields.items():
            kind = field_kind(cls.Inputs, fname) or "value"
            default = "required" if f.is_required() else _default(
                f.default_factory() if f.default_factory else f.default)
            doc = f"  {f.description}" if f.description else ""
            lines.append(f"    {fname:<28} {kind:<6} {default}{doc}")
        if cls.writes:
            lines.append(f"    writes: {', '.join(cls.writes)}")
        lines.append("")
    return "\n".join(lines).rstrip()
