"""resolve: each module call of the raw graph -> its registered Module, inputs validated.

Works on the raw JSON so that module problems are reported together with problems
elsewhere in the file, even when the rest of the graph did not validate.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from takifx.modules.api import PLUGIN_PROBLEMS, REGISTRY, Module, stream_id

from .errors import Problem, did_you_mean, format_path
from .load import Locator, plain_message

STAGE_KIND = {"emitter_update": "emitter_update", "particle_spawn": "particle_spawn",
              "particle_update": "particle_update"}


@dataclass(frozen=True)
class Call:
    module: Module
    loc: tuple
    stage: str  # emitter_update | particle_spawn | particle_update | simulation_stage
    stream: int = 0  # its random stream: emitter, stage, module and occurrence (modules/_rng)

    @property
    def path(self) -> str:
        return self.module.path


def resolve_call(raw: Any, loc: tuple, stage: str, where: Locator,
                 stream: tuple[str, str, dict] | None = None) -> tuple[Call | None, list[Problem]]:
    """One call; `stream` is (emitter name, stage key, module name -> calls seen so far)."""
    if not isinstance(raw, dict):
        return None, [where.problem(loc, "a module call is an object {\"module\": name, ...}")]
    name = raw.get("module")
    if not isinstance(name, str):
        return None, [where.problem(loc, "missing key 'module' (the module's name)")]
    cls = REGISTRY.get(name)
    if cls is not None and cls.builtin:
        return None, [where.problem(loc + ("module",), f"{name} is a built-in that takifx inserts "
                                    "by itself (see `takifx explain`); remove it")]
    if cls is None:
        hint = did_you_mean(name, REGISTRY) or " (`takifx modules` lists them)"
        if PLUGIN_PROBLEMS:
            hint += f"; {len(PLUGIN_PROBLEMS)} plugin(s) failed to load (`takifx modules`)"
        return None, [where.problem(loc + ("module",), f"unknown module {name!r}{hint}")]
    emitter, stage_key, seen = stream or ("", stage, {})
    occurrence = seen.get(name, 0)
    seen[name] = occurrence + 1
    inputs, errors = cls.parse({k: v for k, v in raw.items() if k != "module"})
    problems = []
    for eloc, msg, kind in errors:
        if kind == "extra_forbidden" and len(eloc) == 1:
            names = list(cls.Inputs.model_fields)
            hint = did_you_mean(eloc[0], names)
            msg = f"{name} has no input {eloc[0]!r}{hint or ' (inputs: ' + ', '.join(names) + ')'}"
            at_key = True
        else:
            msg, at_key = plain_message(cls.Inputs, eloc, msg, kind)
        problems.append(where.problem(loc + eloc, msg, at_key))
    if problems:
        return None, problems
    return Call(cls(inputs, format_path(loc)), loc, stage,
                stream_id(emitter, stage_key, name, occurrence)), []


def resolve(data: Any, where: Locator) -> tuple[list[dict[str, Any]], list[Problem]]:
    """Per emitter: {"emitter_update": [Call], ..., "simulation_stages": [[Call]]}."""
    out, problems = [], []
    emitters = data.get("emitters") if isinstance(data, dict) else None
    for e, em in enumerate(emitters if isinstance(emitters, list) else []):
        calls: dict[str, Any] = {k: [] for k in STAGE_KIND}
        calls["simulation_stages"], calls["end_of_frame"] = [], []
        if not isinstance(em, dict):
            out.append(calls)
            continue
        name = str(em.get("name", e))
        failed: set[str] | None = set()
        n_failed = 0
        for key, stage in STAGE_KIND.items():
            stack, seen = em.get(key), {}
            for c, raw in enumerate(stack if isinstance(stack, list) else []):
                call, p = resolve_call(raw, ("emitters", e, key, c), stage, where, (name, key, seen))
                problems += p
                if call:
                    calls[key].append(call)
                else:
                    n_failed += 1
                    failed = _would_write(failed, raw)
        stages = em.get("simulation_stages")
        for s, st in enumerate(stages if isinstance(stages, list) else []):
            bound, seen = [], {}
            mods = st.get("modules") if isinstance(st, dict) else None
            label = f"simulation_stage:{st.get('name', s) if isinstance(st, dict) else s}"
            for c, raw in enumerate(mods if isinstance(mods, list) else []):
                call, p = resolve_call(raw, ("emitters", e, "simulation_stages", s, "modules", c),
                                       "simulation_stage", where, (name, label, seen))
                problems += p
                if call:
                    bound.append(call)
                else:
                    n_failed += 1
                    failed = _would_write(failed, raw)
            calls["simulation_stages"].append(bound)
        insert_builtins(calls, e)
        # What calls in error might have written (None: anything); the check pass does not
        # report those as unwritten, so one run gives every problem without false alarms.
        if failed is not None and n_failed:
            failed |= {a for c in REGISTRY.values() if c.builtin for a in c.writes}
        calls["unresolved"] = failed
        out.append(calls)
    return out, problems


def _would_write(failed: set[str] | None, raw: Any) -> set[str] | None:
    name = raw.get("module") if isinstance(raw, dict) else None
    cls = REGISTRY.get(name) if isinstance(name, str) else None
    if failed is None or cls is None:
        return None
    return failed | cls.writes_of_raw(raw)


def insert_builtins(calls: dict[str, Any], e: int) -> None:
    """Put the built-in modules where they declare they run (`builtin_at`): e.g. the
    particle defaults first in particle_spawn, a finite guard last in each stack and
    first at the end of the frame. Those that go first are placed before those that go
    last, so a last one covers them too."""
    sim = [c.module for stage in calls["simulation_stages"] for c in stage]
    written = {a for key in ("particle_spawn", "particle_update") for c in calls[key]
               for a in c.module.write_set()} | {a for m in sim for a in m.write_set()}
    movers = [c.module for c in calls["emitter_update"] if c.module.moves_emitter]
    if movers:  # markers for emitter_motion's builtin_inputs (not attributes)
        from takifx.modules.emitter_motion import INTERPOLATES, LOCAL, MOVES, TURNS

        how = movers[0].inputs
        written |= {MOVES} | ({INTERPOLATES} if how.interpolated_spawning else set()) | (
            {LOCAL} if how.local_space else set()) | ({TURNS} if movers[0].turns() else set())
    builtins = sorted((n, c) for n, c in REGISTRY.items() if c.builtin)
    for stage in ("particle_spawn", "particle_update", "end_of_frame"):
        loc = ("emitters", e) + ((stage,) if stage != "end_of_frame" else ())
        for where in ("first", "last"):
            covered = sim if stage == "end_of_frame" else [c.module for c in calls[stage]]
            placed = []
            for name, cls in builtins:
                if (stage, where) in cls.builtin_at:
                    inputs = cls.builtin_inputs(stage, covered, written)
                    if inputs is not None:
                        module = cls(cls.Inputs(**inputs), f"{format_path(loc)}.<{name}>")
                        placed.append(Call(module, loc, stage, stream_id("", stage, name, 0)))
            calls[stage] = placed + calls[stage] if where == "first" else calls[stage] + placed
