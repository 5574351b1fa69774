"""The JSON Schema of the format, and the module and input-kind tables, all from the
registries (built-ins and plugins alike)."""

from __future__ import annotations

from typing import Any

from takifx.modules.api import INPUT_KINDS, KINDS, PLUGIN_PROBLEMS, REGISTRY, Lit, field_kind, field_range

from .model import SystemGraph
from .reuse import INPUT_TYPES

CALL_LISTS = {"Emitter": ("emitter_update", "particle_spawn", "particle_update"),
              "SimulationStage": ("modules",)}


def _namespaced(sub: dict, prefix: str) -> dict:
    """A module's input schema with its nested models' $defs renamed "<module>.<Model>"
    (two modules may each have a model called Outputs)."""
    names = set(sub.get("$defs", {}))

    def walk(v):
        if isinstance(v, dict):
            return {k: (f"#/$defs/{prefix}.{v[k][8:]}" if k == "$ref" and isinstance(v[k], str)
                        and v[k].startswith("#/$defs/") and v[k][8:] in names else walk(v[k]))
                    for k in v}
        if isinstance(v, list):
            return [walk(x) for x in v]
        return v
    out = walk(sub)
    if "$defs" in out:
        out["$defs"] = {f"{prefix}.{k}": d for k, d in out["$defs"].items()}
    return out


def json_schema(scripts: list[dict] | None = None) -> dict[str, Any]:
    """The JSON Schema of a graph; `scripts` (graph/reuse.library_scripts) adds each module
    script as a call with its inputs (a literal of its type, or any dynamic input)."""
    schema = SystemGraph.model_json_schema(by_alias=True)
    defs = schema.setdefault("$defs", {})
    refs = []
    for name, cls in sorted(REGISTRY.items()):
        sub = _namespaced(cls.Inputs.model_json_schema(), name)
        defs.update(sub.pop("$defs", {}))
        for fname, f in cls.Inputs.model_fields.items():  # defaults as a graph writes them
            prop = sub.get("properties", {}).get(f.alias or fname)
            if prop is not None and "default" in prop:
                if isinstance(f.default, Lit):
                    v = f.default.value
                    prop["default"] = list(v) if isinstance(v, tuple) else v
                elif not isinstance(f.default, (int, float, str, bool, type(None))):
                    del prop["default"]  # a dynamic input: no plain JSON value to show
        sub["properties"] = {"module": {"const": name, "description": cls.summary},
                             **sub.get("properties", {})}
        sub["required"] = ["module", *sub.get("required", [])]
        sub["title"] = name
        key = f"module.{name}"
        defs[key] = sub
        refs.append({"$ref": f"#/$defs/{key}"})
    named = []
    for sc in scripts or []:
        if sc["kind"] != "module script" or sc["name"] in REGISTRY or sc["name"] in named:
            continue
        named.append(sc["name"])
        props: dict[str, Any] = {"module": {"const": sc["name"], "description": sc["doc"]}}
        for iname, spec in sc["inputs"].items():
            spec = spec if isinstance(spec, dict) else {}
            literal = dict(INPUT_TYPES.get(spec.get("type", "any"), {}))
            for key, word in (("min", "minimum"), ("max", "maximum")):
                if isinstance(spec.get(key), (int, float)) and literal.get("type") in (
                        "number", "integer"):
                    literal[word] = spec[key]
            props[iname] = {"anyOf": [literal, {"type": "object"}] if literal else [{}],
                            "description": " ".join(str(x) for x in (spec.get("doc", ""),
                                                                      spec.get("unit", "")) if x)}
            if "default" in spec:
                props[iname]["default"] = spec["default"]
        key = f"script.{sc['name']}"
        defs[key] = {"type": "object", "title": f"{sc['name']} (module script)",
                     "properties": props, "additionalProperties": False,
                     "required": ["module"] + [n for n, sp in sc["inputs"].items()
                                               if isinstance(sp, dict) and "default" not in sp]}
        refs.append({"$ref": f"#/$defs/{key}"})
    refs.append({"type": "object", "required": ["module"], "title": "module script",
                 "properties": {"module": {"type": "string",
                                           "not": {"enum": sorted(REGISTRY) + named}}},
                 "description": "a module script NAME.json next to the graph, in its library/ "
                                "folder or on the library path; its inputs as keys"})
    defs["ModuleCall"] = {"oneOf": refs, "description": "a module call: {\"module\": name, inputs...}"}
    for model, keys in CALL_LISTS.items():
        for key in keys:
            defs[model]["properties"][key]["items"] = {"$ref": "#/$defs/ModuleCall"}
    _inheritance(defs["Emitter"])
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    return schema


def _inheritance(emitter: dict) -> None:
    """An emitter with a parent (graph/reuse.py) needs neither name nor capacity."""
    emitter["properties"].update({
        "parent": {"type": "string", "description": "FILE#EMITTER, FILE (one emitter) or "
                   "#EMITTER (this file): the emitter this one inherits from"},
        "set": {"type": "object", "description": "{PATH: value}: inputs and keys of the "
                "parent's emitter set by path (particle_update.drag.drag)"},
        "remove": {"type": "array", "items": {"type": "string"},
                   "description": "paths of the parent's calls or keys to remove"},
        "insert": {"type": "array", "description": "[{into: PATH, items: [...], before | "
                   "after | at}]: calls added to the parent's stacks",
                   "items": {"type": "object", "required": ["into", "items"],
                             "properties": {"into": {"type": "string"},
                                            "items": {"type": "array"}, "before": {},
                                            "after": {}, "at": {}},
                             "additionalProperties": False}}})
    required = emitter.pop("required", [])
    emitter["anyOf"] = [{"required": ["parent"]}, {"required": required}]


def default_text(v: Any) -> str:
    """A default as a graph writes it."""
    import json

    from pydantic import BaseModel

    if isinstance(v, Lit):
        v = v.value
    if isinstance(v, (list, BaseModel)) and not isinstance(v, tuple):
        items = v if isinstance(v, list) else [v]
        return json.dumps([x.model_dump(mode="json") if isinstance(x, BaseModel) else x
                           for x in items], separators=(", ", ": "))
    if isinstance(v, tuple):
        return "[" + ", ".join(f"{x:g}" for x in v) + "]"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:g}"
    return "none" if v is None else str(v)


def module_table() -> str:
    """`takifx modules`: every module with its source, stages, inputs and what it writes."""
    lines = []
    for name, cls in sorted(REGISTRY.items()):
        lines.append(f"{name}  [{', '.join(sorted(cls.stages))}]  ({cls.source})")
        if cls.summary:
            lines.append(f"    {cls.summary}")
        for fname, f in cls.Inputs.model_fields.items():
            kind = field_kind(cls.Inputs, fname) or "value"
            default = "required" if f.is_required() else default_text(
                f.default_factory() if f.default_factory else f.default)
            rng = field_range(cls.Inputs, fname)
            bounds = f" in {rng}" if rng else ""
            doc = f"  {f.description}" if f.description else ""
            lines.append(f"    {fname:<28} {kind:<6} {default}{bounds}{doc}")
        if cls.writes:
            lines.append(f"    writes: {', '.join(cls.writes)}")
        if cls.stats:
            lines.append(f"    stats: {', '.join(cls.stats)}")
        lines.append("")
    lines += problems_lines()
    return "\n".join(lines).rstrip()


def input_table() -> str:
    """`takifx inputs`: every input kind and helper, what it gives, its own arguments."""
    lines = ["literal  (a value, not an object)", f"    {Lit.summary}", ""]
    for key, cls in sorted(INPUT_KINDS.items()):
        gives = ", ".join(k for k in KINDS if k in cls.gives)
        lines.append(f"{key}  gives {gives}  ({cls.source})")
        if cls.summary:
            lines.append(f"    {cls.summary}")
        for name, default, doc in cls.arguments():
            lines.append(f"    {name:<28} {default}{'  ' + doc if doc else ''}")
        lines.append("")
    lines += problems_lines()
    return "\n".join(lines).rstrip()


def problems_lines() -> list[str]:
    return [f"! {p}" for p in PLUGIN_PROBLEMS]
