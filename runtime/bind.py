"""bind: an EmitterPlan -> Taichi fields and one kernel per stage.

Every stage kernel has the signature (lo, hi, id0, it): the particle range it runs on
(the newborns for particle_spawn, all alive otherwise), the first UniqueID of the
newborns, and the iteration index within the step (modules read it as ctx.iteration).
Its body is: the modules' `pre` blocks, one parallel loop over [lo, hi)
calling each module's ti.func in stack order, then the `post` blocks.
"""


import inspect
from typing import Any, Callable

import taichi as ti

from takifx.graph.plan import EmitterPlan, KernelPlan
from takifx.modules.api import (
    ATTRIBUTES,
    BOOL,
    ENGINE,
    FLOAT,
    INT,
    VEC3,
    VEC4,
    WIDTH,
    ParamBlock,
    Piece,
    draw_id,
    field_kind,
    nonfinite,
    nonfinite_vec,
    uniform,
    vec_from,
)

from .grid import NeighborGrid3D


def new_field(kind: str, n: int):
    if kind in (VEC3, VEC4):
        return ti.Vector.field(WIDTH[kind], ti.f32, n)
    return ti.field(ti.i32 if kind in (INT, BOOL) else ti.f32, n)


def default_of(name: str, kind: str) -> Any:
    a = ATTRIBUTES.get(name)
    if a is not None:
        return a.default
    return {FLOAT: 0.0, INT: 0, BOOL: False, VEC3: (0.0,) * 3, VEC4: (0.0,) * 4}[kind]


def constant(kind: str, value: Any) -> Callable:
    """A ti.func(i) returning a compile-time constant (absent optional attributes)."""
    if kind in (VEC3, VEC4):
        vals = tuple(float(x) for x in value)

        @ti.func
        def vec(i):
            return ti.Vector(vals, dt=ti.f32)
        return vec
    v = int(value) if kind in (INT, BOOL) else float(value)

    @ti.func
    def scalar(i):
        return v
    return scalar


class SystemFields:
    """What every emitter's kernels share: engine values and user parameters."""

    def __init__(self, graph, seed: int):
        self.engine_f = ti.field(ti.f32, 2)  # time, dt
        self.engine_i = ti.field(ti.i32, 2)  # frame, seed
        self.user = ParamBlock()
        self.user_kinds: dict[str, str] = {}
        for name, v in graph.user.items():
            vals = [float(v)] if isinstance(v, (bool, float)) else list(v)
            self.user.add(vals, "User." + name)
            self.user_kinds["User." + name] = (BOOL if isinstance(v, bool) else FLOAT
                                               if isinstance(v, float) else VEC3 if len(v) == 3
                                               else VEC4)
        self.user.field = ti.field(ti.f32, max(1, len(self.user.values)))
        if self.user.values:
            self.user.field.from_numpy(_f32(self.user.values))
        self.seed = seed
        ef, ei = self.engine_f, self.engine_i

        @ti.kernel
        def set_engine(t: ti.f32, dt: ti.f32, frame: ti.i32, seed: ti.i32):
            ef[0], ef[1] = t, dt
            ei[0], ei[1] = frame, seed
        self.set_engine = set_engine


def _f32(values):
    import numpy as np

    return np.asarray(values, dtype=np.float32)


class ModuleError(RuntimeError):
    """A module's `build` broke the module contract (a bug in the module, not the graph)."""


class BindContext:
    """The runtime's ModuleContext (takifx.modules.api): what a module's `build` sees."""

    def __init__(self, em: "ParticleFields", call, stage: str, stat_key: str = ""):
        self.em, self.call, self.stage, self.stat_key = em, call, stage, stat_key
        self._draw = 0
        m = call.module
        self._declared = {"Particles.UniqueID", *m.read_set(), *m.optional_reads, *m.write_set()}
        for _, kind, dyn in m.input_refs():
            self._declared |= dyn.reads(kind, em.kind_of)[0]

    def _refuse(self, name: str, how: str) -> None:
        m = type(self.call.module)
        where = inspect.getsourcefile(m) or m.__module__
        raise ModuleError(f"{where}: module {m.name!r} uses {name} through ctx.{how} but does "
                          "not declare it (add it to reads, optional_reads or writes)")

    @property
    def iteration(self):
        """0-d field: the index of the running iteration (0 .. iterations - 1)."""
        return self.em.iteration

    # storage
    @property
    def capacity(self) -> int:
        return self.em.capacity

    @property
    def params(self) -> ParamBlock:
        return self.em.params

    def param(self, values: list[float], path: str) -> int:
        return self.params.add(values, path)

    def attr(self, name: str):
        if name not in self._declared:
            self._refuse(name, "attr")
        return self.em.fields[name]

    def has(self, name: str) -> bool:
        return name in self.em.fields

    def grid(self, name: str):
        return self.em.grids[name]

    def stat(self, name: str, dtype: Any = None) -> Any:
        decl = self.call.module.stats.get(name)
        if decl is None:
            m = type(self.call.module)
            raise ModuleError(f"{inspect.getsourcefile(m) or m.__module__}: module {m.name!r} "
                              f"asks for stat {name!r}, which its `stats` does not declare")
        f = ti.field(ti.i32 if decl.dtype == INT else ti.f32, ())
        self.em.stat_fields[f"{self.stat_key}/{name}"] = (name, decl, f)
        return f

    def scratch(self, kind: str) -> Any:
        """A per-particle field of `kind` owned by the module (capacity long)."""
        return new_field(kind, self.em.capacity)

    def scalar(self, dtype) -> Any:
        """A 0-d field owned by the module (not reported in stats)."""
        return ti.field(dtype, ())

    # values
    def kind_of(self, name: str) -> str | None:
        return self.em.kind_of(name)

    def reader(self, name: str, kind: str | None = None) -> Callable:
        if name not in self._declared and not name.startswith(("Engine.", "User.")):
            self._refuse(name, "reader")
        return self.em.reader(name, kind)

    def input(self, name: str) -> Callable:
        m = self.call.module
        return getattr(m.inputs, name).compile(field_kind(type(m.inputs), name), self,
                                               f"{self.call.path}.{name}")

    # randomness: keyed by (seed, the call's stream, draw, UniqueID[, frame outside spawn])
    def next_draw(self) -> int:
        self._draw += 1
        return self._draw - 1

    def uniform(self, draw: int | str) -> Callable:
        if isinstance(draw, str):  # an input's draw: keyed by its place within the call
            draw = draw.removeprefix(self.call.path + ".")
        uid, ei, stream = self.em.fields["Particles.UniqueID"], self.em.system.engine_i, self.call.stream
        stream, key = _as_i32(stream), _as_i32(draw_id(draw))  # Taichi literals are i32
        per_frame = self.stage != "particle_spawn"

        @ti.func
        def u(i):
            frame = ei[0] if ti.static(per_frame) else 0
            return uniform(ei[1], uid[i], stream, key, frame)
        return u


def _as_i32(v: int) -> int:
    """The i32 with the bits of u32 `v` (the kernel casts it back to u32)."""
    return v - (1 << 32) if v >= 1 << 31 else v


class LayoutContext(BindContext):
    """Re-runs a module's build against a running emitter to learn its parameter layout
    and values, allocating nothing (the ti.funcs it makes are never compiled)."""

    def __init__(self, em: "ParticleFields", call, stage: str, block: ParamBlock):
        super().__init__(em, call, stage)
        self._block = block

    @property
    def params(self) -> ParamBlock:
        return self._block

    def stat(self, name: str, dtype: Any = None) -> Any:
        return None

    def scratch(self, kind: str) -> Any:
        return None

    def scalar(self, dtype) -> Any:
        return None


def param_layout(plan: EmitterPlan, em: "ParticleFields") -> ParamBlock:
    """The ParamBlock that binding `plan` would fill, computed against fields `em`."""
    block = ParamBlock()
    for k in plan.kernels:
        for call in k.calls:
            call.module.build(LayoutContext(em, call, k.stage, block))
    return block


def stat_keys(k: KernelPlan) -> list[str]:
    """A name per call of a kernel for its stats: '<stage label>/<module>' (#n if repeated)."""
    names = [c.module.name for c in k.calls]
    return [f"{k.label}/{n}" + (f"#{names[:i].count(n)}" if names.count(n) > 1 else "")
            for i, n in enumerate(names)]


class ParticleFields:
    """An emitter's particle storage: one field per attribute, plus bookkeeping."""

    def __init__(self, plan: EmitterPlan, system: SystemFields):
        self.plan, self.system = plan, system
        self.capacity = plan.spec.capacity
        self.kinds = dict(plan.attributes)
        self.fields = {n: new_field(k, self.capacity) for n, k in self.kinds.items()}
        self.dead = ti.field(ti.i32, self.capacity)
        self.nan_count = ti.field(ti.i32, ())
        self.alive_after = ti.field(ti.i32, ())
        self.iteration = ti.field(ti.i32, ())
        self.params = ParamBlock()
        self.stat_fields: dict[str, tuple[str, Any, Any]] = {}  # key -> (name, Stat, field)
        self.grids = {name: NeighborGrid3D(name, spec, self.capacity)
                      for name, spec in plan.spec.data_interfaces.items()}

    def kind_of(self, name: str) -> str | None:
        if name in ENGINE:
            return ENGINE[name]
        if name.startswith("User."):
            return self.system.user_kinds.get(name)
        return self.kinds.get(name)

    def reader(self, name: str, kind: str | None = None) -> Callable:
        if name == "Engine.Time" or name == "Engine.DeltaTime":
            ef, k = self.system.engine_f, 0 if name == "Engine.Time" else 1

            @ti.func
            def engine(i):
                return ef[k]
            return engine
        if name.startswith("User."):
            base, n = self.system.user.slots[name]
            get = vec_from(self.system.user, base, n)
            if self.system.user_kinds[name] == BOOL:
                @ti.func
                def user_b(i):
                    return get() != 0.0
                return user_b

            @ti.func
            def user(i):
                return get()
            return user
        f = self.fields.get(name)
        if f is None:  # an optional read nobody writes: its default
            a = ATTRIBUTES[name]
            return constant(a.kind, a.default)
        if self.kinds[name] == INT and kind == FLOAT:
            @ti.func
            def as_float(i):
                return ti.cast(f[i], ti.f32)
            return as_float

        @ti.func
        def read(i):
            return f[i]
        return read


def _pieces_for(k: KernelPlan, em: ParticleFields) -> list[Piece]:
    pieces = []
    if k.stage == "particle_spawn":
        pieces.append(_newborn_piece(em))
    if k.stage == "particle_update" and em.plan.has_age:
        pieces.append(_age_piece(em))
    for call, key in zip(k.calls, stat_keys(k)):
        pieces.append(call.module.build(BindContext(em, call, k.stage, key)))
    if k.stage in ("particle_spawn", "particle_update"):
        # Check what this stage wrote (simulation stages: at the end of the frame), so that
        # every attribute is checked once after it changes, before a neighbour reads it.
        written = written_by([k])
        if k.stage == "particle_update" and em.plan.has_age:
            written |= {"Particles.Age", "Particles.NormalizedAge"}
        pieces.append(_nan_piece(em, written))
    return pieces


def _newborn_piece(em: ParticleFields) -> Piece:
    """Every attribute of a newborn at its default; UniqueID from id0 (in `body` via lo)."""
    sets = [(em.fields[n], constant(k, default_of(n, k))) for n, k in em.kinds.items()
            if n != "Particles.UniqueID"]
    return Piece(body=_setter(sets))


def _setter(sets):
    @ti.func
    def body(i):
        for s in ti.static(range(len(sets))):
            sets[s][0][i] = sets[s][1](i)
    return body


def _age_piece(em: ParticleFields) -> Piece:
    """Niagara's Particle State: Age += dt, NormalizedAge = Age / Lifetime."""
    A, L, N = (em.fields[n] for n in ("Particles.Age", "Particles.Lifetime",
                                       "Particles.NormalizedAge"))
    ef = em.system.engine_f

    @ti.func
    def body(i):
        A[i] += ef[1]
        N[i] = A[i] / ti.max(L[i], 1e-30)
    return Piece(body)


def written_by(kernels) -> set[str]:
    """The attributes the modules of `kernels` write."""
    return {a for k in kernels for c in k.calls for a in c.module.write_set()}


def _finite_check(em: ParticleFields, names: set[str]) -> Callable:
    """ti.func(i): is any float attribute of `names` of particle i NaN or inf?"""
    vecs = [em.fields[n] for n, k in em.kinds.items() if k in (VEC3, VEC4) and n in names]
    scalars = [em.fields[n] for n, k in em.kinds.items() if k == FLOAT and n in names]

    @ti.func
    def bad(i):
        b = False
        for s in ti.static(range(len(vecs))):
            b = b | nonfinite_vec(vecs[s][i])
        for s in ti.static(range(len(scalars))):
            b = b | nonfinite(scalars[s][i])
        return b
    return bad


def _nan_piece(em: ParticleFields, names) -> Piece:
    """A particle with a non-finite attribute of `names` is killed and counted."""
    bad, dead, nan = _finite_check(em, names), em.dead, em.nan_count

    @ti.func
    def body(i):
        if bad(i):
            dead[i] = 1
            ti.atomic_add(nan[None], 1)
    return Piece(body)


def make_stage_kernel(name: str, pieces: list[Piece], em: ParticleFields, spawn: bool):
    pre = [b for p in pieces for b in p.pre]
    post = [b for p in pieces for b in p.post]
    bodies = [p.body for p in pieces if p.body is not None]
    dead, uid, iteration = em.dead, em.fields["Particles.UniqueID"], em.iteration
    orders = [p.order for p in pieces if p.order is not None]
    order, ordered = (orders[0], True) if orders else (None, False)

    def stage(lo: ti.i32, hi: ti.i32, id0: ti.i32, it: ti.i32):
        iteration[None] = it
        for b in ti.static(pre):
            if ti.static(b.extent == "particles"):
                for i in range(lo, hi):
                    b.func(i)
            else:
                for i in range(b.extent):
                    b.func(i)
        if ti.static(len(bodies) > 0):
            for k in range(lo, hi):
                i = k
                if ti.static(ordered):
                    i = order[k]
                if ti.static(spawn):
                    dead[i] = 0
                    uid[i] = id0 + i - lo
                if dead[i] == 0:
                    for f in ti.static(bodies):
                        f(i)
        for b in ti.static(post):
            if ti.static(b.extent == "particles"):
                for i in range(lo, hi):
                    b.func(i)
            else:
                for i in range(b.extent):
                    b.func(i)

    stage.__name__ = stage.__qualname__ = name.replace(".", "__").replace(" ", "_")
    return ti.kernel(stage)


def make_end_of_frame(em: ParticleFields):
    """(mark, compact): kill aged-out and non-finite particles; stable in-place compaction."""
    dead, nan, out = em.dead, em.nan_count, em.alive_after
    # the spawn and update kernels checked what they wrote; the simulation stages' writes
    # are checked here
    bad = _finite_check(em, written_by(k for k in em.plan.kernels
                                       if k.stage == "simulation_stage"))
    has_age = em.plan.has_age
    A = em.fields.get("Particles.Age")
    L = em.fields.get("Particles.Lifetime")
    fields = list(em.fields.values())

    @ti.kernel
    def mark(n: ti.i32) -> ti.i32:
        died = 0
        for i in range(n):
            if dead[i] == 0 and bad(i):
                dead[i] = 1
                ti.atomic_add(nan[None], 1)
            if ti.static(has_age):
                if A[i] >= L[i]:
                    dead[i] = 1
            died += dead[i]
        return died

    @ti.kernel
    def compact(n: ti.i32):
        for _ in range(1):  # one thread: dst <= src, so moving forward in place is safe
            k = 0
            for i in range(n):
                if dead[i] == 0:
                    if k != i:
                        for f in ti.static(fields):
                            f[k] = f[i]
                    k += 1
            out[None] = k
        for i in range(n):
            dead[i] = 0

    return mark, compact


class CompiledEmitter:
    """An emitter ready to step: fields, stage kernels, spawn scripts."""

    def __init__(self, plan: EmitterPlan, system: SystemFields):
        self.plan = plan
        self.f = ParticleFields(plan, system)
        self.kernels: list[tuple[KernelPlan, Any]] = []
        for k in plan.kernels:
            pieces = _pieces_for(k, self.f)
            kern = make_stage_kernel(k.name, pieces, self.f, k.stage == "particle_spawn")
            self.kernels.append((k, kern))
        p = self.f.params
        p.field = ti.field(ti.f32, max(1, len(p.values)))
        if p.values:
            p.field.from_numpy(_f32(p.values))
        self.mark, self.compact = make_end_of_frame(self.f)

