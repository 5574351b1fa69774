"""check: dataflow and placement of every module call, one problem per mistake.

Walks each emitter in execution order (particle_spawn, particle_update, simulation
stages) and reports: a module in a stage it does not allow, an attribute read before
any module writes it, kinds that disagree, a grid that is not declared or not yet
populated, an emitter-script input that is not a literal or user parameter.
"""

from __future__ import annotations

import heapq
import os
from pathlib import Path
from typing import Any

from takifx.modules.api import (
    ATTRIBUTES,
    DATA_INTERFACES,
    ENGINE,
    HOST_TIMES,
    EventRef,
    UserRef,
    split_foreign,
)

from .errors import Problem, did_you_mean, format_path
from .files import Outside, confine
from .load import Locator
from .model import STAGE_LISTS, SystemGraph

STAGE_ORDER = ("particle_spawn", "particle_update", "simulation_stage")


def user_kinds(graph: SystemGraph) -> dict[str, str]:
    def kind(v):
        if isinstance(v, bool):
            return "bool"
        if isinstance(v, float):
            return "float"
        return "vec3" if len(v) == 3 else "vec4"
    return {"User." + k: kind(v) for k, v in graph.user.items()}


def all_calls(calls: dict[str, Any]) -> list:
    """Particle calls in execution order (the built-ins included)."""
    out = list(calls["particle_spawn"]) + list(calls["particle_update"])
    for stage in calls["simulation_stages"]:
        out += stage
    return out + list(calls.get("end_of_frame", ()))


def check_path(rel: str, base: Path, allow_outside: bool, roots: tuple = (),
               written: str | None = None) -> str | None:
    """A problem with a file a graph references, or None. Paths are relative to the graph
    file and confined to its folder or one of `roots` (the library folders, for a parent's
    or a script's mesh), symlinks followed (graph/files.py), unless allowed. `written`:
    the name as the file that holds it writes it (a parent's, rebased to the graph)."""
    try:
        p = confine(rel, base, (base, *roots), allow_outside, written)
        name = written or rel
        if p.is_dir():
            return f"{name!r} is a folder, not a file"
        if not p.is_file():
            return f"no file {name!r} (looked for {p})"
        if not os.access(p, os.R_OK):
            return f"{name!r} cannot be read (permission denied)"
    except Outside as e:
        return str(e)
    except (OSError, RuntimeError, ValueError) as e:  # NUL bytes, symlink loops, long names
        why = getattr(e, "strerror", None) or str(e)
        return f"cannot use {written or rel!r} as a path: {why}"
    return None


def file_problems(plan) -> list[Problem]:
    """Every file `plan` references, checked again as at load (the preview runs this on
    each change of one: a file may have been replaced by a link to somewhere else)."""
    base = graph_folder(plan.source)
    out = []
    for e, em in enumerate(plan.emitters):
        for r, ren in enumerate(em.spec.renderers):
            for key, rel in ren.files():
                problem = check_path(rel, base, plan.allow_outside_paths, plan.roots)
                if problem:
                    out.append(Problem(f"emitters[{e}].renderers[{r}].{key}", problem,
                                       file=plan.source))
        for call in em.calls():
            for sub, rel in call.module.files():
                problem = check_path(rel, base, plan.allow_outside_paths, plan.roots)
                if problem:
                    out.append(Problem(format_path(call.loc + sub), problem, file=plan.source))
    return out


def check(graph: SystemGraph, emitter_calls: list[dict[str, Any]], where: Locator,
          allow_outside: bool = False) -> list[Problem]:
    problems = check_emitters(list(enumerate(graph.emitters)), emitter_calls, user_kinds(graph),
                              where, allow_outside, graph.user, graph.data_interfaces)
    for name, di in graph.data_interfaces.items():
        if not type(di).shareable:
            problems.append(where.problem(("data_interfaces", name, "type"), (
                f"a {di.type} cannot be shared by emitters (system-level data interfaces: "
                + ", ".join(sorted(t for t, c in DATA_INTERFACES.items() if c.shareable))
                + "); declare it in an emitter's data_interfaces")))
    problems += lockstep_problems(graph, emitter_calls, where)
    problems += event_problems(graph, emitter_calls, where)
    names = [em.name for em in graph.emitters]
    for e, n in enumerate(names):
        if names.index(n) != e:
            problems.append(where.problem(("emitters", e, "name"), f"emitter name {n!r} is used twice"))
    return problems + limit_problems(graph, where)


def _over(what: str, n: int, key: str, limit: int) -> str:
    from .model import Limits

    most = next((m.le for m in Limits.model_fields[key].metadata if hasattr(m, "le")), None)
    if most is not None and n > most:
        return f"{n:,} {what} is over the most takifx can index ({most:,}: int32 indices)"
    return (f"{n:,} {what} is over the limit of {limit:,} (raise it explicitly with "
            f'"limits": {{"{key}": {n}}} in the graph)')


def limit_problems(graph: SystemGraph, where: Locator) -> list[Problem]:
    """Sizes over graph.limits (model.Limits), each with its place and the number."""
    lim, out = graph.limits, []
    for e, em in enumerate(graph.emitters):
        if em.capacity > lim.capacity:
            out.append(where.problem(("emitters", e, "capacity"),
                                     _over("particles", em.capacity, "capacity", lim.capacity)))
        if em.substeps > lim.substeps:
            out.append(where.problem(("emitters", e, "substeps"),
                                     _over("substeps", em.substeps, "substeps", lim.substeps)))
        stacks = [((key,), getattr(em, key)) for key in STAGE_LISTS] + [
            (("simulation_stages", s, "modules"), st.modules)
            for s, st in enumerate(em.simulation_stages)]
        for loc, calls in stacks:
            if len(calls) > lim.modules:
                out.append(where.problem(("emitters", e, *loc),
                                         _over("module calls", len(calls), "modules", lim.modules)))
        for s, stage in enumerate(em.simulation_stages):
            if stage.iterations > lim.iterations:
                out.append(where.problem(
                    ("emitters", e, "simulation_stages", s, "iterations"),
                    _over("iterations", stage.iterations, "iterations", lim.iterations)))
    interfaces = [(("emitters", e, "data_interfaces", name), di)
                  for e, em in enumerate(graph.emitters) for name, di in em.data_interfaces.items()]
    for loc, di in interfaces + [(("data_interfaces", n), di)
                                 for n, di in graph.data_interfaces.items()]:
        cells = di.cell_count()
        if cells > lim.grid_cells:
            out.append(where.problem(loc, _over("cells", cells, "grid_cells", lim.grid_cells)))
    return out


def events_sent(emitters: dict[int, Any], emitter_calls: list[dict[str, Any]]) -> dict:
    """(emitter name, event) -> (capacity, carried attributes, loc of the call) of every
    generate_event of the given {index: Emitter}."""
    out: dict[tuple[str, str], tuple] = {}
    for e, em in emitters.items():
        for call in all_calls(emitter_calls[e]):
            for name, (cap, carried) in call.module.events().items():
                out.setdefault((em.name, name), (cap, carried, call.loc))
    return out


def event_edges(graph: SystemGraph) -> list[tuple[int, int]]:
    """(source, handler) emitter indices of every event handler whose source exists."""
    index = {em.name: e for e, em in enumerate(graph.emitters)}
    return [(index[h.source], e) for e, em in enumerate(graph.emitters)
            for h in em.event_handlers if h.source in index]


def event_problems(graph: SystemGraph, emitter_calls: list[dict[str, Any]],
                   where: Locator) -> list[Problem]:
    """Handlers name an existing emitter's event, not their own nor a lockstep partner's
    (its events come after their spawns), and events form no cycle; an event name is
    sent by one generate_event per emitter."""
    out: list[Problem] = []
    names = [em.name for em in graph.emitters]
    every: dict[tuple[str, str], list] = {}
    for e, em in enumerate(graph.emitters):
        for call in all_calls(emitter_calls[e]):
            for name in call.module.events():
                every.setdefault((em.name, name), []).append(call.loc)
    for (_, name), locs in every.items():
        for loc in locs[1:]:
            out.append(where.problem(loc + ("event",), (
                f"event {name!r} is already sent by {format_path(locs[0])}; give each "
                "generate_event its own name")))
    group_of = {e: g for g in lockstep_groups(graph, emitter_calls) for e in g}
    for e, em in enumerate(graph.emitters):
        for k, h in enumerate(em.event_handlers):
            loc = ("emitters", e, "event_handlers", k)
            if h.source not in names:
                out.append(where.problem(loc + ("source",), f"no emitter {h.source!r}"
                                         + (did_you_mean(h.source, names) or
                                            f" (emitters: {', '.join(names)})")))
                continue
            src = names.index(h.source)
            if src == e:
                out.append(where.problem(loc + ("source",), "an emitter handles another "
                                         "emitter's events, not its own"))
                continue
            theirs = [n for (s, n) in every if s == h.source]
            if (h.source, h.event) not in every:
                out.append(where.problem(loc + ("event",), (
                    f"{h.source} sends no event {h.event!r}" + (did_you_mean(h.event, theirs) or (
                        f" (it sends: {', '.join(theirs)})" if theirs else
                        " (add a generate_event to it)")))))
            elif src in group_of.get(e, ()):
                out.append(where.problem(loc + ("source",), (
                    f"{h.source} runs in lockstep with this emitter (a shared grid), so its "
                    "events come after this emitter has spawned: handle them in an emitter "
                    "outside the group")))
    if frame_order(graph, emitter_calls) is None:
        if grid_edges(graph, emitter_calls):
            why = ("the event handlers and shared-grid reads form a cycle (A handles or "
                   "reads B's and B handles or reads A's): no frame order runs each source "
                   "before its readers")
        else:
            why = ("the event handlers form a cycle (A handles B's events and B handles "
                   "A's): no frame order handles each in the frame it is sent")
        out.append(where.problem(("emitters",), why))
    populators = sharing(graph, emitter_calls)
    for n, readers in grid_readers(graph, emitter_calls).items():  # after the populators:
        members = populators.get(n, [])                            # not in lockstep with them
        for r in readers:
            mates = [graph.emitters[m].name for m in members if m in group_of.get(r, ())]
            if mates:
                loc = next(c.loc + (inp,) for c in all_calls(emitter_calls[r])
                           for inp, name in c.module.interfaces().items() if name == n)
                out.append(where.problem(loc, (
                    f"reads grid {n!r} that {', '.join(mates)} populate, but runs in lockstep "
                    "with them (another shared grid): it would read their grid mid-frame; "
                    "read it from an emitter outside their group, or populate it here too")))
    return out


def frame_order(graph: SystemGraph, emitter_calls: list[dict[str, Any]]) -> list[list[int]] | None:
    """The lockstep groups in the order a frame runs them: graph order, except that an
    event's source runs before its handlers and a shared grid's populators before the
    emitters that only read it (a stable topological sort); None for a cycle."""
    groups = lockstep_groups(graph, emitter_calls)
    group_of = {e: g for g, members in enumerate(groups) for e in members}
    after = {g: set() for g in range(len(groups))}  # g -> groups that must run first
    for src, dst in event_edges(graph) + grid_edges(graph, emitter_calls):
        if group_of[src] != group_of[dst]:
            after[group_of[dst]].add(group_of[src])
    # Kahn's sort, the smallest ready group first: the same order as taking, each time,
    # the first group whose predecessors have all run (linear, not cubic: 2,000 emitters)
    waiting = {g: len(before) for g, before in after.items()}
    then: dict[int, list[int]] = {g: [] for g in after}
    for g, before in after.items():
        for b in before:
            then[b].append(g)
    ready = [g for g, n in waiting.items() if n == 0]
    heapq.heapify(ready)
    order: list[int] = []
    while ready:
        g = heapq.heappop(ready)
        order.append(g)
        for h in then[g]:
            waiting[h] -= 1
            if waiting[h] == 0:
                heapq.heappush(ready, h)
    if len(order) < len(groups):
        return None  # a cycle
    return [groups[g] for g in order]


def _system_names(graph: SystemGraph, e: int, calls: dict[str, Any]) -> tuple[set, set]:
    """(named, populated): the system data interfaces emitter e's modules name, and
    those it populates (its own of the same name shadows the system's)."""
    em = graph.emitters[e]
    named, filled = set(), set()
    for call in all_calls(calls):
        named |= set(call.module.interfaces().values())
        filled |= call.module.populates()
    system = set(graph.data_interfaces) - set(em.data_interfaces)
    return named & system, filled & system


def sharing(graph: SystemGraph, emitter_calls: list[dict[str, Any]]) -> dict[str, list[int]]:
    """System data interface -> the emitters (indices, in order) that populate it: its
    particles are theirs, and their stages on it run in lockstep."""
    out: dict[str, list[int]] = {}
    for e in range(len(graph.emitters)):
        for n in sorted(_system_names(graph, e, emitter_calls[e])[1]):
            out.setdefault(n, []).append(e)
    return {n: out[n] for n in graph.data_interfaces if n in out}


def grid_readers(graph: SystemGraph, emitter_calls: list[dict[str, Any]]) -> dict[str, list[int]]:
    """System data interface -> the emitters that name it but do not populate it: they
    read its populators' particles after those emitters' frame."""
    out: dict[str, list[int]] = {}
    for e in range(len(graph.emitters)):
        named, filled = _system_names(graph, e, emitter_calls[e])
        for n in sorted(named - filled):
            out.setdefault(n, []).append(e)
    return out


def grid_edges(graph: SystemGraph, emitter_calls: list[dict[str, Any]]) -> list[tuple[int, int]]:
    """(populator, reader) emitter indices of every shared grid read by an emitter that
    does not populate it."""
    members = sharing(graph, emitter_calls)
    return [(m, r) for n, readers in grid_readers(graph, emitter_calls).items()
            for r in readers for m in members.get(n, ())]


def lockstep_groups(graph: SystemGraph, emitter_calls: list[dict[str, Any]]) -> list[list[int]]:
    """Emitters connected by shared data interfaces, each group in emitter order (a
    singleton for an emitter that shares nothing), groups ordered by first member."""
    root = list(range(len(graph.emitters)))

    def find(e):
        while root[e] != e:
            e = root[e]
        return e
    for members in sharing(graph, emitter_calls).values():
        for e in members[1:]:
            a, b = sorted((find(members[0]), find(e)))
            root[b] = a
    groups: dict[int, list[int]] = {}
    for e in range(len(graph.emitters)):
        groups.setdefault(find(e), []).append(e)
    return sorted(groups.values())


def shared_stage(stage_calls, shared: set[str]) -> bool:
    """Does a simulation stage use one of the `shared` data interfaces?"""
    return any(n in shared for c in stage_calls for n in c.module.interfaces().values())


def lockstep_problems(graph: SystemGraph, emitter_calls: list[dict[str, Any]],
                      where: Locator) -> list[Problem]:
    """Emitters sharing a data interface run their simulation stages in lockstep, matched
    by position: each must have the same stages (names, in order, and iterations) and
    substeps as the group's first emitter, and a stage that uses a shared interface the
    same modules (with the same `Module.lockstep` choices) in the same order."""
    out: list[Problem] = []
    shared = set(sharing(graph, emitter_calls))
    for group in lockstep_groups(graph, emitter_calls):
        first, lead = group[0], graph.emitters[group[0]]
        for e in group[1:]:
            em = graph.emitters[e]
            why = f"shares a data interface with {lead.name!r}, so its simulation stages run " \
                  f"in lockstep with {lead.name!r}'s"
            if em.substeps != lead.substeps:
                out.append(where.problem(("emitters", e, "substeps"), (
                    f"{why}: it needs the same substeps ({lead.substeps}), not {em.substeps}")))
            want = [(s.name, s.iterations) for s in lead.simulation_stages]
            have = [(s.name, s.iterations) for s in em.simulation_stages]
            if [n for n, _ in want] != [n for n, _ in have]:
                names = ", ".join(repr(n) for n, _ in want) or "none"
                out.append(where.problem(("emitters", e, "simulation_stages"), (
                    f"{why}, matched by position: it needs the same stages in the same order "
                    f"({names}), not " + (", ".join(repr(n) for n, _ in have) or "none"))))
                continue
            for s, ((_, it0), (_, it)) in enumerate(zip(want, have)):
                if it != it0:
                    out.append(where.problem(("emitters", e, "simulation_stages", s, "iterations"),
                                             f"{why}: it needs {it0} iterations here, as there"))
            for s, (mine, theirs) in enumerate(zip(emitter_calls[e]["simulation_stages"],
                                                   emitter_calls[first]["simulation_stages"])):
                if not (shared_stage(mine, shared) or shared_stage(theirs, shared)):
                    continue
                sig = [c.module.name for c in theirs]
                if [c.module.name for c in mine] != sig:
                    out.append(where.problem(("emitters", e, "simulation_stages", s, "modules"), (
                        f"{why}; this stage uses a shared data interface, so it needs the same "
                        f"modules in the same order ({', '.join(sig) or 'none'}), not "
                        + (", ".join(c.module.name for c in mine) or "none"))))
                    continue
                for c, c0 in zip(mine, theirs):
                    for (what, v), (_, v0) in zip(c.module.lockstep(), c0.module.lockstep()):
                        if v != v0:
                            out.append(where.problem(c.loc + ("module",), (
                                f"{why}; on a shared data interface its {c.module.name} must "
                                f"agree with {lead.name!r}'s on {what}: {v0!r} there, {v!r} here")))
    return out


def memory_budget(graph: SystemGraph) -> tuple[int, str]:
    """(bytes, where that number comes from) that a graph may need."""
    if graph.limits.memory_mb is not None:
        return graph.limits.memory_mb * 2**20, "limits.memory_mb"
    env = os.environ.get("TAKIFX_MAX_MEMORY", "").strip()
    if env:
        try:
            return int(float(env) * 2**20), "TAKIFX_MAX_MEMORY"
        except ValueError:
            pass
    try:
        with open("/proc/meminfo") as f:
            info = dict(line.split(":", 1) for line in f)
        return int(info["MemAvailable"].split()[0]) * 1024, "the memory available"
    except (OSError, KeyError, ValueError):
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"), "the machine's memory"


def memory_needed(plan) -> list[tuple[int, int, int]]:
    """(bytes, emitter index, values per particle) of each emitter: the memory it needs at
    least (attributes and bookkeeping per particle, each data interface's storage)."""
    from takifx.modules.api import WIDTH

    need = []
    for e, em in enumerate(plan.emitters):
        values = sum(WIDTH[k] for k in em.attributes.values())
        n = em.spec.capacity * (values + 1) * 4 + sum(  # + 1: the dead flag
            di.memory_bytes(em.spec.capacity) for di in em.spec.data_interfaces.values())
        if em.cell_order:  # the reorder's two index fields, a buffer of each kind (bools
            kinds = {"int" if k == "bool" else k for k in em.attributes.values()} | {"int"}
            n += em.spec.capacity * (2 + sum(WIDTH[k] for k in kinds)) * 4  # are ints)
        need.append((n, e, values))
    for name, members in plan.shared.items():  # a shared grid, sized for all its emitters,
        di = plan.graph.data_interfaces[name]   # counts with its first
        n, e, values = need[members[0]]
        need[e] = (n + di.memory_bytes(sum(plan.emitters[m].spec.capacity for m in members)),
                   e, values)
    return need


def memory_problems(plan, where: Locator) -> list[Problem]:
    """memory_needed against memory_budget: refused before Taichi allocates."""
    budget, source = memory_budget(plan.graph)
    need = memory_needed(plan)
    total = sum(n for n, _, _ in need)
    if total <= budget:
        return []
    n, e, values = max(need)
    buffers = " and the buffers of its cell order" if plan.emitters[e].cell_order else ""
    return [where.problem(("emitters", e, "capacity"), (
        f"the graph needs at least {total / 1e9:.1f} GB (this emitter {n / 1e9:.1f} GB: "
        f"{plan.emitters[e].spec.capacity:,} particles × {values} "
        f"values, plus its data interfaces{buffers}) but the budget is {budget / 1e9:.1f} GB "
        f"({source}; set TAKIFX_MAX_MEMORY or \"limits\": {{\"memory_mb\": …}} to change it)"))]


def check_emitters(emitters: list[tuple[int, Any]], emitter_calls: list[dict[str, Any]],
                   users: dict[str, str], where: Locator, allow_outside: bool = False,
                   user_values: dict[str, Any] | None = None,
                   system_interfaces: dict[str, Any] | None = None) -> list[Problem]:
    """Check the given (index, Emitter) pairs; also used on the valid parts of a graph
    that failed elsewhere, so that one run reports every problem. `system_interfaces`:
    the system's data interfaces by name (the emitters' modules may name them)."""
    problems: list[Problem] = []
    base = graph_folder(where.file)
    def attributes(e):  # what an emitter writes (new attributes typed once it is checked)
        return {a: k for call in all_calls(emitter_calls[e])
                for a, k in call.module.write_set().items() if k}
    others = {em.name: attributes(e) for e, em in emitters}
    sent = events_sent(dict(emitters), emitter_calls)
    filled_by: dict[str, list[str]] = {}  # system grid -> the emitters that populate it
    for e, em in emitters:
        for call in all_calls(emitter_calls[e]):
            for n in call.module.populates():
                if n in (system_interfaces or {}) and n not in em.data_interfaces:
                    filled_by.setdefault(n, []).append(em.name)
    # An event's source first: the handler reads the types of what it carries.
    todo, done = list(emitters), set()
    while todo:
        ready = [(e, em) for e, em in todo if all(
            h.source in done or h.source not in others for h in em.event_handlers)] or todo[:1]
        e, em = ready[0]
        todo.remove((e, em))
        problems += _check_emitter(e, em, emitter_calls[e], users, user_values or {}, where, base,
                                   allow_outside, system_interfaces or {}, others, sent,
                                   filled_by)
        others[em.name] = attributes(e)
        done.add(em.name)
    return sorted(problems, key=lambda p: _emitter_index(p.path))


def _emitter_index(path: str) -> int:
    """Where a problem's emitter is in the graph (problems are reported in that order)."""
    head = path.split("]", 1)[0]
    return int(head[len("emitters["):]) if head.startswith("emitters[") and \
        head[len("emitters["):].isdigit() else -1


def graph_folder(file: str | None) -> Path:
    """Files a graph names are relative to its file (the working folder for a dict)."""
    return Path(file).resolve().parent if file else Path.cwd()


def _check_emitter(e: int, em, calls, users, user_values, where: Locator, base: Path,
                   allow_outside: bool, system_interfaces: dict[str, Any],
                   others: dict[str, dict[str, str]],
                   sent: dict[tuple[str, str], tuple],
                   filled_by: dict[str, list[str]]) -> list[Problem]:
    out: list[Problem] = []

    def report(loc, msg):
        out.append(where.problem(loc, msg))

    # Placement.
    for key in ("emitter_update", "particle_spawn", "particle_update"):
        for call in calls[key]:
            if call.stage not in call.module.stages:
                allowed = ", ".join(sorted(call.module.stages))
                report(call.loc + ("module",), f"{call.module.name} cannot run in {key} "
                       f"(it runs in: {allowed})")
    for stage in calls["simulation_stages"]:
        for call in stage:
            if "simulation_stage" not in call.module.stages:
                allowed = ", ".join(sorted(call.module.stages))
                report(call.loc + ("module",), f"{call.module.name} cannot run in a simulation "
                       f"stage (it runs in: {allowed})")

    # A module that decides when the scripts spawn (emitter_state) comes first, once.
    for k, call in enumerate(calls["emitter_update"]):
        if call.module.gates_spawning and k > 0:
            report(call.loc + ("module",), f"{call.module.name} decides when the scripts after "
                   "it spawn: make it the first call of emitter_update (and the only one)")
    movers = [call for call in calls["emitter_update"] if call.module.moves_emitter]
    for call in calls["emitter_update"]:
        if call.module.needs_emitter_motion and not movers:
            report(call.loc + ("module",), f"{call.module.name} spawns by the emitter's motion: "
                   "add an emitter_transform to emitter_update")
    for call in movers[1:]:  # one position for the emitter
        report(call.loc + ("module",), f"{call.module.name}: the emitter already has one at "
               f"{format_path(movers[0].loc)}")
    # Emitter scripts run on the host: literals and user parameters only.
    for call in calls["emitter_update"]:
        for sub, kind, dyn in call.module.input_refs():
            if not dyn.on_host:
                report(call.loc + sub, "an emitter_update input takes a literal, "
                       "{\"user\": name} or a curve of Emitter.Age or Emitter.LoopedAge")
                continue
            _, errs = dyn.reads(kind, lambda n: HOST_TIMES.get(n) or users.get(n))
            for msg in errs:
                if isinstance(dyn, UserRef) and msg.startswith("unknown"):
                    msg += did_you_mean(dyn.name, [u[5:] for u in users])
                report(call.loc + sub, msg)

    # Ranges: a user parameter feeding a ranged input is checked against the range too.
    for call in [*calls["emitter_update"], *all_calls(calls)]:
        for sub, _kind, rng, dyn in call.module.ranged_inputs(call.module.inputs):
            if isinstance(dyn, UserRef):
                problem = rng.first_problem(dyn.user_numbers(user_values))
                if problem:
                    report(call.loc + sub, f"user parameter {dyn.name}: {problem}")

    # Grids: declared (here or in the system), populated in an earlier simulation stage;
    # or a system grid other emitters populate, read by a module that reads others' grids.
    known = {**system_interfaces, **em.data_interfaces}
    mine = {n for c in all_calls(calls) for n in c.module.populates()}
    populated: set[str] = set()
    for s, stage in enumerate([calls["particle_update"], *calls["simulation_stages"]]):
        filled_here = set()
        for call in stage:
            for inp, grid in call.module.interfaces().items():
                loc = call.loc + (inp,)
                if grid not in known:
                    where_ = " or the system" if system_interfaces else ""
                    report(loc, f"no data interface {grid!r} in this emitter" + where_
                           + (did_you_mean(grid, known) or " (declare it in data_interfaces)"))
                    continue
                spec_problem = known[grid] is not None and \
                    call.module.interface_problem(inp, known[grid])
                if spec_problem:
                    report(loc, spec_problem)
                system_problem = grid not in em.data_interfaces and \
                    call.module.system_interface_problem(inp)
                if system_problem:
                    report(loc, system_problem)
                if grid not in em.data_interfaces and grid not in mine:  # others' particles
                    if not call.module.reads_others_grid:
                        report(loc, f"{call.module.name} works on this emitter's own particles "
                               f"in grid {grid!r}, and it populates it nowhere: put "
                               "populate_neighbor_grid on it in an earlier simulation stage")
                    elif not filled_by.get(grid):
                        report(loc, f"no emitter populates the shared grid {grid!r}: put "
                               "populate_neighbor_grid on it in the emitters whose particles "
                               "it should hold")
                elif grid in call.module.populates():
                    filled_here.add(grid)
                elif s == 0 and grid not in mine:
                    pass  # an interface nothing populates (a plugin's counter), as a stage may
                elif grid not in populated:
                    fillers = sorted({c.module.name for st in calls["simulation_stages"]
                                      for c in st if grid in c.module.populates()})
                    how = " or ".join(fillers) or "the module that populates it"
                    report(loc, f"grid {grid!r} is read before it is populated: "
                           f"put {how} in an earlier simulation stage")
        populated |= filled_here

    # Dataflow in execution order.
    written: dict[str, tuple[str, tuple]] = {}
    later: dict[str, tuple] = {}
    seq = all_calls(calls)
    for call in seq:
        for attr in call.module.write_set():
            later.setdefault(attr, call.loc)

    def kind_of(name: str) -> str | None:
        if name in ENGINE:
            return ENGINE[name]
        if name.startswith("User."):
            return users.get(name)
        if name in written:
            return written[name][0]
        foreign = split_foreign(name)
        if foreign is not None and foreign[0] != em.name:
            return others.get(foreign[0], {}).get(foreign[1])
        if name.startswith("Event.") and em.event_handlers:  # every handler's event has it
            kinds = {others.get(h.source, {}).get(name[6:]) if name[6:] in
                     sent.get((h.source, h.event), (0, ()))[1] else None
                     for h in em.event_handlers}
            return kinds.pop() if len(kinds) == 1 else None
        return None

    unresolved = calls.get("unresolved", set())  # what calls in error might write (None: any)

    def explain_missing(loc, name):
        foreign = split_foreign(name)
        if name.startswith("Event."):
            lacking = [f"{h.source}.{h.event}" for h in em.event_handlers
                       if name[6:] not in sent.get((h.source, h.event), (0, ()))[1]]
            if not em.event_handlers:
                report(loc, "reads an event's payload, but this emitter has no event_handlers")
            elif lacking:
                report(loc, f"the event {', '.join(lacking)} does not carry {name[6:]} (add it "
                       "to its generate_event's payload)")
            else:
                report(loc, f"the events this emitter handles carry {name[6:]} with "
                       "different kinds")
        elif foreign is not None:
            emitter, attr = foreign
            if emitter == em.name:
                report(loc, f"{name}: this emitter's own attributes are read as {attr}")
            elif emitter not in others:
                report(loc, f"no emitter {emitter!r}" + (did_you_mean(emitter, others) or
                                                          f" (emitters: {', '.join(others)})"))
            else:
                report(loc, f"emitter {emitter!r} has no attribute {attr}"
                       + did_you_mean(attr, others[emitter]))
        elif name in HOST_TIMES:
            report(loc, f"{name} is known in emitter_update (a spawn script's input), not in "
                   "a particle stage")
        elif name.startswith("User."):
            report(loc, f"unknown user parameter {name[5:]!r}"
                   + did_you_mean(name[5:], [u[5:] for u in users]))
        elif name in (unresolved if unresolved is not None else ATTRIBUTES):
            pass  # a call in error might write it: that call's problem is what to fix
        elif name in later and later[name] != loc[:len(later[name])]:
            report(loc, f"reads {name} before any module writes it (first written at "
                   f"{format_path(later[name])})")
        elif name in later:
            report(loc, f"reads {name}, which no earlier module writes")
        elif name in ATTRIBUTES:
            report(loc, f"reads {name}, which no module of this emitter writes")
        else:
            known = list(ATTRIBUTES) + list(written) + list(ENGINE) + list(users)
            hint = did_you_mean(name, known)
            if unresolved is not None or hint:  # an unknown call cannot explain a typo
                report(loc, f"unknown attribute {name!r}" + hint)

    for call in seq:
        m = call.module
        for sub, msg in m.infer_writes(kind_of):
            report(call.loc + sub, msg)
        required = m.read_set()
        for attr, kind in {**m.optional_reads, **required}.items():
            if kind_of(attr) is None:
                if attr in required:  # an optional read nobody writes takes its default
                    explain_missing(call.loc + ("module",), attr)
            elif kind_of(attr) != kind:
                report(call.loc + ("module",), f"{m.name} reads {attr} as {kind}, "
                       f"but it is a {kind_of(attr)}")
        for sub, kind, dyn in m.input_refs():
            if isinstance(dyn, EventRef) and call.stage != "particle_spawn":
                report(call.loc + sub, "an event's payload is read in particle_spawn (where "
                       "the particles its handlers spawn are born)")
                continue
            known = (*ATTRIBUTES, *written, *ENGINE, *users)
            reads, errs = dyn.reads(kind, kind_of, known)
            missing = [r for r in reads if kind_of(r) is None]
            for r in sorted(missing):
                explain_missing(call.loc + sub, r)
            if not missing:
                for msg in errs:
                    report(call.loc + sub, msg)
        for attr, kind in m.write_set().items():
            if kind is None:
                continue  # its type could not be settled: reported above
            have = written.get(attr)
            if have and have[0] != kind:
                report(call.loc + ("module",), f"writes {attr} as {kind}, but it is a {have[0]}")
            written.setdefault(attr, (kind, call.loc))
    for call in [*calls["emitter_update"], *all_calls(calls)]:  # files modules read
        named = call.module.files()
        bad = False
        for sub, rel in named:
            problem = check_path(rel, base, allow_outside, getattr(where, "roots", ()),
                                 getattr(where, "written", {}).get(call.loc + sub))
            if problem:
                report(call.loc + sub, problem)
                bad = True
        if named and not bad:
            problem = call.module.read_files({rel: (base / rel).resolve() for _, rel in named})
            if problem:
                report(call.loc + named[0][0], problem)
    for r, ren in enumerate(em.renderers):
        for key, (want, optional) in ren.ATTRS.items():
            v = getattr(ren, key)
            loc = ("emitters", e, "renderers", r, key)
            if not isinstance(v, str) or (v == optional and kind_of(v) is None):
                continue  # a literal, or a default attribute the emitter does not have
            if kind_of(v) is None:
                explain_missing(loc, v)
            elif kind_of(v) != want:
                report(loc, f"{v} is a {kind_of(v)}, a {ren.type} renderer's {key} needs a {want}")
        for key, (name, want) in ren.needs().items():
            loc = ("emitters", e, "renderers", r, key)
            if kind_of(name) is None:
                report(loc, f"{ren.type} renderer's {key} {getattr(ren, key)!r} draws by {name}, "
                       "which no module writes")
            elif kind_of(name) != want:
                report(loc, f"{name} is a {kind_of(name)}, a {ren.type} renderer's {key} needs a {want}")
        for key, rel in ren.files():
            loc = ("emitters", e, "renderers", r, key)
            problem = check_path(rel, base, allow_outside, getattr(where, "roots", ()),
                                 getattr(where, "written", {}).get(loc))
            if problem:
                report(loc, problem)
    return out
