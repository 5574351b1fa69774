"""layout and fuse: the compiled plan, plain frozen data that `bind` turns into kernels.

layout: an emitter's attribute set (every attribute some module writes, the built-ins
included) -> one SoA field each, sized to capacity; and the parameter layout (every
number the kernels read from the parameter field, by slot path).
fuse: one kernel per stage, its modules in stack order inside one particle loop;
emitter_update calls stay on the host as spawn scripts.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from typing import Any

from takifx.modules.api import shape_of, split_foreign

from .check import all_calls, frame_order, grid_readers, sharing
from .model import Emitter, SystemGraph
from .resolve import Call


@dataclass(frozen=True)
class KernelPlan:
    name: str            # <emitter>.<stage>, what a profiler shows
    stage: str           # particle_spawn | particle_update | simulation_stage
    label: str           # the stage's name in the graph
    iterations: int
    calls: tuple[Call, ...]


@dataclass(frozen=True)
class EmitterPlan:
    index: int
    spec: Emitter
    attributes: dict[str, str]     # name -> kind, in first-write order
    spawn_scripts: tuple[Call, ...]
    kernels: tuple[KernelPlan, ...]
    # the parameter layout: per kernel, (slot path, values) of every number it reads from
    # the emitter's parameter field, in call order; each kernel's segment of the field is
    # padded (`segment_size`) so that another kernel's edit does not move it
    params: tuple[tuple[tuple[str, tuple[float, ...]], ...], ...] = ()
    # the system data interfaces it uses: (name, spec JSON, ((emitter, capacity), ...) of
    # every emitter sharing it, in order); its shared stages compile with theirs
    shared: tuple[tuple[str, str, tuple[tuple[str, int], ...]], ...] = ()
    # the system grids it only reads, in the same form (the members: their populators)
    reads: tuple[tuple[str, str, tuple[tuple[str, int], ...]], ...] = ()
    # (name, reader emitters) of the shared grids it populates that others read: after
    # its end-of-frame compaction their cell lists are renumbered for them
    read_by: tuple[tuple[str, tuple[str, ...]], ...] = ()
    # the neighbour grid whose cell order its particles are stored in (`cell_order`), or
    # None: UniqueID order
    cell_order: str | None = None
    # its own neighbour grids numbered z fastest (`column_grids`)
    columns: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        return self.spec.name

    def calls(self) -> list[Call]:
        """Every call: the spawn scripts, then each kernel's in stage order."""
        return [*self.spawn_scripts, *(c for k in self.kernels for c in k.calls)]


@dataclass(frozen=True)
class Plan:
    graph: SystemGraph
    emitters: tuple[EmitterPlan, ...]
    source: str | None = None
    allow_outside_paths: bool = False  # files outside the graph's folder were allowed
    dependencies: tuple[str, ...] = ()  # parent and module-script files it was built from
    roots: tuple[str, ...] = ()  # library folders: a parent's files (meshes) may be there
    flat: Any = field(default=None, compare=False)  # the JSON with parents and scripts
    # expanded (None: it had neither)
    sources: dict = field(default_factory=dict, compare=False)  # call loc -> (where its
    # text is, the module script it came from): the calls parents and scripts brought in
    shared: dict = field(default_factory=dict, compare=False)  # system data interface ->
    # indices of the emitters sharing it
    readers: dict = field(default_factory=dict, compare=False)  # system data interface
    # -> indices of the emitters that read it without populating it (after its populators)
    groups: tuple[tuple[int, ...], ...] = ()  # emitters whose simulation stages run in
    # lockstep (connected by shared data interfaces), every emitter in one, in frame order
    # (an event's source before its handlers)


def _calls(cs) -> tuple:
    return tuple((c.module.name, shape_of(c.module.inputs), c.module.structure()) for c in cs)


def kernel_structure(k: KernelPlan) -> tuple:
    return (k.name, k.stage, k.iterations, _calls(k.calls))


def structure(em: EmitterPlan) -> tuple:
    """Everything of an emitter that its compiled kernels depend on (not input values)."""
    return (em.name, em.spec.capacity, em.spec.substeps, tuple(em.attributes.items()),
            _calls(em.spawn_scripts),
            tuple(kernel_structure(k) for k in em.kernels),
            tuple((n, d.model_dump_json()) for n, d in em.spec.data_interfaces.items()),
            em.shared, em.reads, em.read_by, em.cell_order, em.columns,
            tuple((h.source, h.event) for h in em.spec.event_handlers))


def same_kernels(a: EmitterPlan, b: EmitterPlan) -> bool:
    """Would `a` compile to the kernels `b` compiled to? Then an edit from b to a is only
    new numbers for the parameter field (the same slots, other values)."""
    return structure(a) == structure(b) and _slots(a) == _slots(b)


def _slots(em: EmitterPlan) -> list:
    return [[(p, len(v)) for p, v in seg] for seg in em.params]


def changed_kernels(a: EmitterPlan, b: EmitterPlan) -> list[int] | None:
    """The kernels of `b` to compile again for `a`, where nothing else differs: the same
    storage, data interfaces, events and parameter segments (each kernel's stays where
    it was), only some stage kernels' calls or iterations, the spawn scripts (host
    code), attributes added or removed (those common to both of one kind) and the
    capacity (the caller checks that the storage holds it: Simulation._recompilable). A kernel
    whose calls are unchanged compiles again where the attributes it may touch
    (kernel_attributes: an optional read that now finds one, say) differ. None where
    more than that changed (the emitter is bound anew)."""
    def rest(em: EmitterPlan) -> tuple:
        whole = structure(em)
        kernels = tuple((k.name, k.stage) for k in em.kernels)
        events = [(n, v) for c in em.calls() for n, v in c.module.events().items()]
        segments = [segment_size(sum(len(v) for _, v in seg)) for seg in em.params]
        return whole[:1], whole[2:3], whole[6:], kernels, events, segments  # 1: capacity,
        # 3-5: attributes, scripts, kernels

    if len(a.kernels) != len(b.kernels) or rest(a) != rest(b) or any(
            b.attributes.get(n, k) != k for n, k in a.attributes.items()):
        return None
    sa, sb = _slots(a), _slots(b)
    return [s for s, (ka, kb) in enumerate(zip(a.kernels, b.kernels))
            if kernel_structure(ka) != kernel_structure(kb) or sa[s] != sb[s]
            or kernel_attributes(a, ka) != kernel_attributes(b, kb)]


def kernel_attributes(em: EmitterPlan, k: KernelPlan) -> tuple:
    """(name, kind) of the emitter's attributes that kernel k's calls may touch: those
    they read (optionally too), write or reference in inputs; every one for a call that
    sees every attribute (a built-in acting on all)."""
    names: set[str] = set()
    for c in k.calls:
        m = c.module
        if m.sees_every_attribute:
            return tuple(sorted(em.attributes.items()))
        names |= call_reads(m) | set(m.write_set())
    return tuple(sorted((n, kind) for n, kind in em.attributes.items() if n in names))


def layout(calls: dict[str, Any]) -> dict[str, str]:
    attrs: dict[str, str] = {}
    for call in all_calls(calls):
        for name, kind in call.module.write_set().items():
            attrs.setdefault(name, kind)
    return attrs


def _ident(s: str) -> str:
    return re.sub(r"\W+", "_", s).strip("_") or "stage"


def fuse(e: int, em: Emitter, calls: dict[str, Any], attrs: dict[str, str]) -> EmitterPlan:
    kernels = []
    for stage in ("particle_spawn", "particle_update"):
        kernels.append(KernelPlan(f"{em.name}.{stage}", stage, stage, 1, tuple(calls[stage])))
    for spec, stage_calls in zip(em.simulation_stages, calls["simulation_stages"]):
        kernels.append(KernelPlan(f"{em.name}.{_ident(spec.name)}", "simulation_stage", spec.name,
                                  spec.iterations, tuple(stage_calls)))
    kernels.append(KernelPlan(f"{em.name}.end_of_frame", "end_of_frame", "end_of_frame", 1,
                              tuple(calls["end_of_frame"])))
    return EmitterPlan(e, em, attrs, tuple(calls["emitter_update"]), tuple(kernels),
                       param_layout(kernels))


def param_layout(kernels) -> tuple[tuple[tuple[str, tuple[float, ...]], ...], ...]:
    """The parameter layout pass: per kernel, every module call's numbers
    (Module.params), in order."""
    return tuple(tuple((path, tuple(float(v) for v in values)) for c in k.calls
                       for path, values in c.module.params()) for k in kernels)


SEGMENT_MIN = 16  # floats


def segment_size(n: int) -> int:
    """The room a kernel's n parameter floats get in the field: a power of two, at least
    SEGMENT_MIN, so that adding or removing a module rarely moves the next kernel's
    segment (which would change that kernel's code, and the field's size every kernel's)."""
    return max(SEGMENT_MIN, 1 << max(n - 1, 0).bit_length())


def plan(graph: SystemGraph, emitter_calls: list[dict[str, Any]], source: str | None,
         allow_outside_paths: bool = False) -> Plan:
    shared = {n: tuple(es) for n, es in sharing(graph, emitter_calls).items()}
    readers = {n: tuple(es) for n, es in grid_readers(graph, emitter_calls).items()}
    emitters = []

    def grids(e, table):
        return tuple((n, graph.data_interfaces[n].model_dump_json(),
                      tuple((graph.emitters[m].name, graph.emitters[m].capacity)
                            for m in shared[n]))
                     for n, es in table.items() if e in es)
    for e, (em, calls) in enumerate(zip(graph.emitters, emitter_calls)):
        ep = fuse(e, em, calls, layout(calls))
        read_by = tuple((n, tuple(graph.emitters[r].name for r in readers[n]))
                        for n, members in shared.items() if e in members and n in readers)
        emitters.append(dataclasses.replace(ep, shared=grids(e, shared), reads=grids(e, readers),
                                            read_by=read_by,
                                            cell_order=cell_order(graph, emitter_calls, e),
                                            columns=column_grids(em, calls)))
    groups = tuple(tuple(g) for g in frame_order(graph, emitter_calls))
    return Plan(graph, tuple(emitters), source, allow_outside_paths, shared=shared,
                readers=readers, groups=groups)


# Below this capacity the store fits in cache whatever its order: a reorder gains nothing
# measurable (10k particles, docs/benchmarks.md) and its kernel costs ~0.6 s to compile.
CELL_ORDER_MIN_CAPACITY = 32_768


def cell_order(graph: SystemGraph, emitter_calls: list[dict[str, Any]], e: int) -> str | None:
    """The grid emitter e's particles are stored in the cell order of (docs/design.md,
    "Particle order"): the first neighbour_grid_3d it populates, where `particle_order`
    is "auto", the capacity is at least CELL_ORDER_MIN_CAPACITY, and nothing depends on
    the store's order — no other emitter's attribute is read by it or its attributes by
    another (those pair particles by place or find them
    by UniqueID), it sends no events (they are sent in store order), every data interface
    it uses is a neighbour grid (their particle places are renumbered with the store),
    and every capped grid is its own (a full cell keeps its first particles by UniqueID).
    None: UniqueID order."""
    from takifx.modules.data_interfaces.neighbor_grid_3d import NeighborGrid3D

    em = graph.emitters[e]
    if em.particle_order != "auto" or em.capacity < CELL_ORDER_MIN_CAPACITY:
        return None
    calls = all_calls(emitter_calls[e])

    def spec(name):
        return em.data_interfaces.get(name) or graph.data_interfaces.get(name)
    populated = [n for c in calls for n in sorted(c.module.populates())]
    named = {n for c in calls for n in c.module.interfaces().values()} | set(populated)
    if not populated or not all(isinstance(spec(n), NeighborGrid3D) for n in named):
        return None
    if any(spec(n).max_neighbors_per_cell and n not in em.data_interfaces for n in named):
        return None

    if any(foreign_reads(c.module) - {em.name} or c.module.events() for c in calls):
        return None
    for o, calls_o in enumerate(emitter_calls):
        if o != e and any(em.name in foreign_reads(c.module) for c in all_calls(calls_o)):
            return None
    return populated[0]


def column_grids(em: Emitter, calls: dict[str, Any]) -> tuple[str, ...]:
    """The emitter's own neighbour grids to number z fastest (neighbor_grid_3d's
    docstring): those a call asks to walk by columns (Module.grid_layouts) and every
    call naming them walks by columns or addresses cells through the grid's functions."""
    from takifx.modules.data_interfaces.neighbor_grid_3d import NeighborGrid3D

    asked: dict[str, set[str]] = {}
    for c in all_calls(calls):
        layouts = c.module.grid_layouts()
        for n in c.module.interfaces().values():
            asked.setdefault(n, set()).add(layouts.get(n, "rows"))
    return tuple(sorted(n for n, ways in asked.items()
                        if "columns" in ways and ways <= {"columns", "any"}
                        and isinstance(em.data_interfaces.get(n), NeighborGrid3D)))


def shared_names(p: Plan, e: int) -> set[str]:
    """The system data interfaces emitter `e` uses."""
    return {n for n, members in p.shared.items() if e in members}


def describe(p: Plan) -> str:
    """`takifx explain`: stages, kernels, attributes, who reads and writes what."""
    g = p.graph
    lines = [f"system {g.name!r}  seed={g.seed}  fixed_dt={g.fixed_dt:g} s"]
    if g.user:
        lines.append("user parameters: " + ", ".join(f"{k}={v}" for k, v in g.user.items()))
    for name, di in g.data_interfaces.items():
        users = ", ".join(g.emitters[e].name for e in p.shared.get(name, ())) or "no emitter"
        readers = ", ".join(g.emitters[e].name for e in p.readers.get(name, ()))
        lines.append(f"system data interface {name!r} ({di.type}), shared by {users}"
                     + (f"; read by {readers} (after them)" if readers else ""))
    for group in p.groups:
        if len(group) > 1:
            lines.append("lockstep: " + ", ".join(g.emitters[e].name for e in group)
                         + " (simulation stages run together, matched by position)")
    for em in p.emitters:
        lines.append("")
        lines.append(f"emitter {em.name!r}  capacity={em.spec.capacity}")
        lines.append("  attributes (one SoA field each):")
        for name, kind in em.attributes.items():
            lines.append(f"    {name:<32} {kind}")
        if em.spec.event_handlers:
            lines.append("  event_handlers: " + ", ".join(
                f"{h.source}.{h.event} ×" + "..".join(str(k) for k in sorted(set(h.counts())))
                for h in em.spec.event_handlers)
                + " (spawned in particle_spawn after the scripts' newborns)")
        if em.spawn_scripts:
            lines.append("  emitter_update (host script, once a frame):")
            for c in em.spawn_scripts:
                lines.append(f"    {c.module.name}")
        for k in em.kernels:
            it = f" x{k.iterations}" if k.iterations > 1 else ""
            lines.append(f"  kernel {k.name}{it}  ({k.stage}"
                         + (f" '{k.label}'" if k.stage == "simulation_stage" else "") + ")")
            for c in k.calls:
                m = c.module
                reads = sorted(set(m.read_set()) | input_reads(m))
                lines.append(f"    {m.name}" + ("  (built-in)" if m.builtin else ""))
                if c.loc in p.sources:
                    at, script = p.sources[c.loc]
                    lines.append(f"      from   {at}"
                                 + (f"  (module script {script})" if script else ""))
                if reads:
                    lines.append(f"      reads  {', '.join(reads)}")
                optional = [a + ("" if a in em.attributes else " (absent: its default)")
                            for a in sorted(set(m.optional_reads) - set(reads))]
                if optional:
                    lines.append(f"      reads if present  {', '.join(optional)}")
                if m.sees_every_attribute:
                    what = getattr(m.inputs, "attributes", None)
                    lines.append("      sees   " + (", ".join(what) if what is not None
                                                    else "every attribute"))
                if m.write_set():
                    lines.append(f"      writes {', '.join(m.write_set())}")
                for name, (cap, carried) in m.events().items():
                    lines.append(f"      sends  event {name} (capacity {cap}; " + ", ".join(
                        c.removeprefix("Particles.") for c in carried) + ")")
                if m.interfaces():
                    lines.append("      uses   " + ", ".join(
                        _shared_with(p, em, n) for n in m.interfaces().values()))
            if k.stage == "end_of_frame":
                lines.append("    then the removed particles go; the rest are stored in "
                             + (f"{em.cell_order!r}'s cell order (read back in UniqueID order)"
                                if em.cell_order else "UniqueID order"))
    return "\n".join(lines)


def _shared_with(p: Plan, em: EmitterPlan, name: str) -> str:
    if name in em.spec.data_interfaces:
        return name
    others = [p.emitters[e].name for e in p.shared.get(name, ()) if e != em.index]
    if em.index in p.readers.get(name, ()):
        return f"{name} (reads the particles of {', '.join(others)})"
    return name + (f" (shared with {', '.join(others)})" if others else "")


def lint(p: Plan) -> list[str]:
    """What runs but is probably not meant: each a sentence with its emitter (validate,
    run and preview print them as warnings; none stops a graph)."""
    out = []
    for e, em in enumerate(p.emitters):
        for name in sorted(set(em.spec.data_interfaces) & set(p.graph.data_interfaces)):
            out.append(f"emitters[{e}] ({em.name}): its data interface {name!r} shadows the "
                       "system's: its modules use its own (rename one to share the system's)")
        moving = [k for k in em.kernels if k.stage != "particle_spawn"]
        writes = {a for k in moving for c in k.calls for a in c.module.write_set()}
        if writes & {"Particles.Velocity", "Particles.PhysicsForce"} and \
                "Particles.Position" not in writes:
            out.append(f"emitters[{e}] ({em.name}): velocities or forces change but nothing "
                       "moves the particles (no module after spawn writes Particles.Position; "
                       "add solve_forces_and_velocity)")
    return out


def call_reads(m) -> set[str]:
    """Every attribute a module call may read: declared (optionally too) or in its inputs."""
    return set(m.read_set()) | set(m.optional_reads) | input_reads(m)


def foreign_reads(m) -> set[str]:
    """The emitters whose attributes a module call reads (Name.Particles.X)."""
    return {split_foreign(n)[0] for n in call_reads(m) if split_foreign(n)}


def input_reads(m) -> set[str]:
    """The particle attributes a module's inputs read (attribute refs, expressions, curves)."""
    names: set[str] = set()
    for _, kind, dyn in m.input_refs():
        names |= dyn.reads(kind, lambda n, k=kind: k)[0]
    return {n for n in names if n.startswith("Particles.") or split_foreign(n)}
