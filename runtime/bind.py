"""bind: an EmitterPlan -> Taichi fields and one kernel per stage.

Every stage kernel has the signature (lo, hi, id0, it): the particle range it runs on
(the newborns for particle_spawn, all alive otherwise), the first UniqueID of the
newborns, and the iteration index within the step (modules read it as ctx.iteration).
Its body is: the modules' `pre` blocks, one parallel loop over [lo, hi)
calling each module's ti.func in stack order, then the `post` blocks.

Emitters sharing a data interface (a lockstep group) compile each simulation stage that
uses one into a single kernel for all of them (`make_group_kernel`, signature (it)):
block j of module m runs for every emitter before block j + 1 (or the next module's),
each emitter's particle loop in turn between pre and post, so a module's snapshot of
all emitters is complete before any emitter reads it.
"""


import inspect
from typing import Any, Callable

import numpy as np
import taichi as ti

from takifx.graph.check import shared_stage
from takifx.graph.plan import (EmitterPlan, KernelPlan, kernel_attributes, kernel_structure,
                               segment_size)
from takifx.runtime import backend
from takifx.runtime.colors import SRGB8, SRGB_STEPS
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
    constant,
    default_of,
    draw_id,
    field_kind,
    param_reader,
    split_foreign,
    uniform,
)
from takifx.modules._ti import element, traced


def new_field(kind: str, n: int):
    if kind in (VEC3, VEC4):
        return ti.Vector.field(WIDTH[kind], ti.f32, n)
    return ti.field(ti.i32 if kind in (INT, BOOL) else ti.f32, n)


class SystemFields:
    """What every emitter's kernels share: engine values and user parameters."""

    def __init__(self, graph, seed: int):
        self.engine_f = ti.field(ti.f32, 2)  # time, dt
        self.engine_i = ti.field(ti.i32, 2)  # frame, seed
        self.user = ParamBlock()
        self.user_kinds: dict[str, str] = {}
        for name, v in graph.user.items():
            vals = user_floats(v)
            self.user.add(vals, "User." + name)
            self.user_kinds["User." + name] = (BOOL if isinstance(v, bool) else FLOAT
                                               if isinstance(v, float) else VEC3 if len(v) == 3
                                               else VEC4)
        self.user.field = ti.field(ti.f32, max(1, len(self.user.values)))
        self.user.upload()
        self.seed = seed
        self.particles: dict[str, "ParticleFields"] = {}  # every emitter's, by name
        self.events: dict[tuple[str, str], "EventBuffer"] = {}  # (emitter, event) -> buffer
        # system grid -> (its storage, [(populating emitter, base, capacity), ...])
        self.grids: dict[str, tuple[Any, list[tuple[str, int, int]]]] = {}
        ef, ei = self.engine_f, self.engine_i

        @ti.kernel
        def set_engine(t: ti.f32, dt: ti.f32, frame: ti.i32, seed: ti.i32):
            ef[0], ef[1] = t, dt
            ei[0], ei[1] = frame, seed
        self.set_engine = backend.Launcher(set_engine)


def param_block(plan: EmitterPlan) -> ParamBlock:
    """The emitter's parameter layout (graph/plan.py's, ctx.param looks slots up): each
    kernel's numbers in a segment of `segment_size` floats."""
    block = ParamBlock()
    for segment in plan.params:
        start = len(block.values)
        for path, values in segment:
            block.add(list(values), path)
        block.pad_to(start + segment_size(len(block.values) - start))
    return block


def user_floats(v) -> list[float]:
    """A user parameter's value as the floats its slot holds (a bool is 0 or 1)."""
    return [float(x) for x in v] if isinstance(v, tuple) else [float(v)]


class ModuleError(RuntimeError):
    """A module's `build` broke the module contract (a bug in the module, not the graph)."""


class BindContext:
    """The runtime's ModuleContext (takifx.modules.api): what a module's `build` sees."""

    def __init__(self, em: "ParticleFields", call, stage: str, stat_key: str = "",
                 iterations: int = 1, share: tuple | None = None,
                 stage_writes: frozenset[str] = frozenset()):
        self.em, self.call, self.stage, self.stat_key = em, call, stage, stat_key
        self.iterations = iterations
        self.stage_writes = stage_writes | frozenset(call.module.write_set())
        self._draw = 0
        self._share, self._shared = share, 0  # (the group's store, this call's place)
        m = call.module
        self._declared = {"Particles.UniqueID", *m.read_set(), *m.optional_reads, *m.write_set()}
        if m.sees_every_attribute:
            self._declared |= set(em.kinds)
        for _, kind, dyn in m.input_refs():
            self._declared |= dyn.reads(kind, em.kind_of)[0]

    def _fail(self, what: str) -> None:
        """Stop the build: the module broke its contract; say so naming its file."""
        m = type(self.call.module)
        raise ModuleError(f"{inspect.getsourcefile(m) or m.__module__}: module {m.name!r} {what}")

    def _refuse(self, name: str, how: str) -> None:
        self._fail(f"uses {name} through ctx.{how} but does not declare it (add it to reads, "
                   "optional_reads or writes)")

    @property
    def iteration(self):
        """0-d field: the index of the running iteration (0 .. iterations - 1)."""
        return self.em.iteration

    # storage
    @property
    def capacity(self) -> int:
        return self.em.capacity

    @property
    def on_gpu(self) -> bool:
        """Is the kernel compiled for a GPU backend (CUDA, Vulkan, Metal, OpenGL)? There an
        outermost loop runs one iteration a thread, and a thread's own loops should stay
        short: a module may choose another parallel design (pbd's Gauss-Seidel sweep)."""
        return not backend.on_cpu()

    @property
    def graph_capacity(self) -> int:
        return self.em.plan.spec.capacity

    @property
    def params(self) -> ParamBlock:
        return self.em.params

    def param(self, values: list[float], path: str) -> int:
        """The base index of slot `path` of the parameter layout (Module.params)."""
        slot = self.params.slots.get(path)
        if slot is None or slot[1] != len(values):
            self._fail(f"asks for parameter {path!r} ({len(values)} values), which its params() "
                       "does not declare so (declare every number it keeps)")
        return slot[0]

    def attr(self, name: str):
        if name not in self._declared:
            self._refuse(name, "attr")
        return self.em.fields[name]

    def has(self, name: str) -> bool:
        return name in self.em.fields

    @property
    def attributes(self) -> dict[str, str]:
        return dict(self.em.kinds)

    @property
    def kill(self) -> Callable:
        dead = self.em.dead

        @ti.func
        def kill(i):
            dead[i] = 1
        return kill

    @property
    def newborn_id(self) -> Callable:
        base = self.em.id_base

        @ti.func
        def newborn_id(i):
            return base[None] + i
        return newborn_id

    def interface(self, name: str):
        """The runtime storage of data interface `name` (declared by `interfaces()`)."""
        if name not in self.call.module.interfaces().values():
            self._fail(f"uses data interface {name!r} that no input of its interfaces() names")
        if name in self.em.read_grids:
            return self.em.grid_for_reading(name)
        return self.em.interfaces[name]

    grid = interface  # the neighbour-grid modules read better with it

    def grid_position(self, name: str) -> Callable:
        """A ti.func(j): the position of the particle at place j of grid `name`'s
        storage (`sorted` holds these places: an emitter's own index, or on a shared grid
        base + index of the emitter that populated it)."""
        self.interface(name)
        return self.em.grid_position(name)

    def stat(self, name: str, dtype: Any = None) -> Any:
        decl = self.call.module.stats.get(name)
        if decl is None:
            self._fail(f"asks for stat {name!r}, which its `stats` does not declare")
        f = ti.field(ti.i32 if decl.dtype == INT else ti.f32, ())
        self.em.stat_fields[f"{self.stat_key}/{name}"] = (name, decl, f)
        return f

    def scratch(self, kind: str) -> Any:
        """A per-particle field of `kind` owned by the module (capacity long)."""
        return new_field(kind, self.em.capacity)

    def scalar(self, dtype) -> Any:
        """A 0-d field owned by the module (not reported in stats)."""
        return backend.scalar_field(dtype)

    def table(self, values) -> Any:
        """A field the module owns holding a numpy array (read-only data a module loaded:
        a baked vector field): float32, its shape; a last axis of 2-4 becomes vectors."""
        import numpy as np

        a = np.ascontiguousarray(values, dtype=np.float32)
        if a.ndim > 1 and 2 <= a.shape[-1] <= 4:
            f = ti.Vector.field(a.shape[-1], ti.f32, a.shape[:-1])
        else:
            f = ti.field(ti.f32, a.shape)
        f.from_numpy(a)
        return f

    def _shared_field(self, make: Callable) -> Any:
        if self._share is None:
            return make()
        store, place = self._share
        self._shared += 1
        key = (*place, self._shared)
        if key not in store:
            store[key] = make()
        return store[key]

    def shared_scratch(self, kind: str, n: int) -> Any:
        """A field of `kind`, n long, shared with the calls at the same place of this
        stage in every emitter of a lockstep group (its own where nothing is shared)."""
        return self._shared_field(lambda: new_field(kind, n))

    def shared_scalar(self, dtype) -> Any:
        """A 0-d field shared as `shared_scratch` is."""
        return self._shared_field(lambda: ti.field(dtype, ()))

    # values
    def kind_of(self, name: str) -> str | None:
        return self.em.kind_of(name)

    def reader(self, name: str, kind: str | None = None) -> Callable:
        if name not in self._declared and not name.startswith(("Engine.", "User.")):
            self._refuse(name, "reader")
        return self.em.reader(name, kind)

    @property
    def alive(self):
        """0-d field: the emitter's particles alive."""
        return self.em.alive

    def event_buffer(self, event: str):
        """The buffer of an event this call sends (its `events()` declares it)."""
        if event not in self.call.module.events():
            self._fail(f"asks for event {event!r}, which its events() does not declare")
        return self.em.events[event]

    def event_reader(self, name: str, kind: str) -> Callable:
        """particle_spawn: a ti.func(i) giving attribute `name` of the event that spawned
        newborn i (declared by an input's reads as Event.<name>)."""
        if "Event." + name not in self._declared:
            self._refuse("Event." + name, "event_reader")
        return self.em.event_reader(name, kind)

    def foreign_reader(self, name: str, kind: str, key: Callable | None = None) -> Callable:
        """A ti.func(i) reading another emitter's attribute "E.Particles.X" (declared by
        an input's reads): its particle i, or the one whose UniqueID is key(i)."""
        if name not in self._declared:
            self._refuse(name, "foreign_reader")
        return self.em.foreign_reader(name, kind, key)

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
        u = self._uniform_at(_as_i32(draw_id(draw)))  # Taichi literals are i32

        @ti.func
        def one(i):
            return u(i, 0)
        return one

    def draws(self, n: int) -> Callable:
        """The module's next n draws as one ti.func(i, k): draw k of them (k may vary at
        run time: a loop of tries), each as `uniform` would give it."""
        first = self.next_draw()
        for _ in range(n - 1):
            self.next_draw()
        return self._uniform_at(first)

    def _uniform_at(self, key: int) -> Callable:
        """ti.func(i, k): the draw with key `key + k` of particle i (keyed by the seed,
        the call's stream, the UniqueID and, outside particle_spawn, the frame)."""
        uid, ei, stream = self.em.fields["Particles.UniqueID"], self.em.system.engine_i, \
            _as_i32(self.call.stream)
        per_frame = self.stage != "particle_spawn"

        @ti.func
        def u(i, k):
            frame = ei[0] if ti.static(per_frame) else 0
            return uniform(ei[1], uid[i], stream, key + k, frame)
        return u


def _as_i32(v: int) -> int:
    """The i32 with the bits of u32 `v` (the kernel casts it back to u32)."""
    return v - (1 << 32) if v >= 1 << 31 else v


def stat_keys(k: KernelPlan) -> list[str]:
    """A name per call of a kernel for its stats: '<stage label>/<module>' (#n if repeated)."""
    names = [c.module.name for c in k.calls]
    return [f"{k.label}/{n}" + (f"#{names[:i].count(n)}" if names.count(n) > 1 else "")
            for i, n in enumerate(names)]


class EventBuffer:
    """An event's storage: the attributes it carries (capacity long) and its count."""

    def __init__(self, capacity: int, kinds: dict[str, str]):
        self.capacity, self.kinds = capacity, kinds
        self.fields = {n: new_field(k, capacity) for n, k in kinds.items()}
        self.count = ti.field(ti.i32, ())


SELECTED_MAX = 6  # Transfer: at most this many attributes get a kernel of their own
# kernels an in-place recompile that changes the attribute set makes besides the stages'
# (the compaction, a snapshot's read and write): RECOMPILE_LIMIT counts them
ATTRIBUTE_KERNELS = 3


class Transfer:
    """An emitter's attributes between its store and numpy, every attribute asked for in
    one launch each way: one parallel loop over the particles puts each attribute into
    its own segment of a float32 or an int32 buffer, which numpy then views as that
    attribute's (n,) or (n, width) array. Taichi's own to_numpy/from_numpy are one kernel
    per field, each compiled (or loaded from the offline cache, ~17 ms) for every new
    field: 45 of them for a two-emitter test that sets and reads particles, a quarter of
    its time. The two kernels are made on first use."""

    def __init__(self, em: "ParticleFields"):
        self.em = em
        self.attrs = list(em.fields)
        self.ints = {a for a in self.attrs if em.kinds[a] in (INT, BOOL)}  # the int32 buffer's
        self.colors = {a for a in self.attrs if em.kinds[a] == VEC4}  # may be read `packed`
        self._kernels: dict[frozenset | None, tuple] = {}  # `_make`'s, by selection

    def _make(self, selected: frozenset | None):
        """read, write: one parallel loop over the particles, moving each attribute of
        `selected` (slot indices, as _slots gives them) or, where None, each whose
        count[c] is non-zero. One task: a loop per attribute made one task each, and
        Taichi JITs every task again on each load from its offline cache (0.45 s for
        pbd_basic's 15 attributes, against 0.05 s). A selection (the few attributes a
        renderer reads, every frame) skips the run-time tests: 1.2 vs 1.8 ms at 100k."""
        em, A = self.em, len(self.attrs)

        def chosen(c):
            return selected is None or c in selected
        floats = [(c, em.fields[a], WIDTH[em.kinds[a]]) for c, a in enumerate(self.attrs)
                  if a not in self.ints and chosen(c)]
        ints = [(c, em.fields[a]) for c, a in enumerate(self.attrs) if a in self.ints and chosen(c)]
        packs = [(A + c, em.fields[a]) for c, a in enumerate(self.attrs)  # selected only
                 if a in self.colors and selected is not None and A + c in selected]
        table = ti.field(ti.i32, SRGB_STEPS + 1) if packs else None
        if packs:
            table.from_numpy(SRGB8.astype(np.int32))
        every = selected is None
        buf, ibuf = ti.types.ndarray(dtype=ti.f32, ndim=1), ti.types.ndarray(dtype=ti.i32, ndim=1)
        index = ti.types.ndarray(dtype=ti.i32, ndim=1)  # per attribute, or the order

        @ti.func
        def channel(x):  # linear -> the sRGB table's byte (colors.pack_colors, in f32)
            c = ti.min(x, 1.0) if x > 0.0 else 0.0  # NaN -> 0
            return ti.cast(table[ti.cast(c * SRGB_STEPS + 0.5, ti.i32)], ti.u32)

        # store place j goes to output place rank[j] (a scatter: at 100k particles after a
        # frame, 2.4x faster than gathering by the inverse order)
        @ti.kernel
        def read(n: ti.i32, start: index, count: index, fb: buf, ib: ibuf, rank: index,
                 ranked: ti.i32):
            for j in range(n):
                k = rank[j] if ranked else j
                for c, f, w in ti.static(floats):
                    if not ti.static(every) or count[c]:
                        if ti.static(w == 1):
                            fb[start[c] + k] = f[j]
                        else:
                            for d in ti.static(range(w)):
                                fb[start[c] + k * w + d] = f[j][d]
                for c, f in ti.static(ints):
                    if not ti.static(every) or count[c]:
                        ib[start[c] + k] = f[j]
                for c, f in ti.static(packs):  # 0xRRGGBBAA, alpha linear
                    v = f[j]
                    a = ti.min(v[3], 1.0) if v[3] > 0.0 else 0.0
                    word = (channel(v[0]) << 24) | (channel(v[1]) << 16) | \
                        (channel(v[2]) << 8) | ti.cast(ti.cast(a * 255.0 + 0.5, ti.i32), ti.u32)
                    ib[start[c] + k] = ti.bit_cast(word, ti.i32)

        dead = em.dead

        @ti.kernel
        def write(n: ti.i32, start: index, count: index, fb: buf, ib: ibuf):
            for i in range(n):
                dead[i] = 0  # alive, all n (Taichi's fill would be a kernel of its own)
                for c, f, w in ti.static(floats):
                    if not ti.static(every) or count[c]:
                        if ti.static(w == 1):
                            f[i] = fb[start[c] + i]
                        else:
                            for d in ti.static(range(w)):
                                f[i][d] = fb[start[c] + i * w + d]
                for c, f in ti.static(ints):
                    if not ti.static(every) or count[c]:
                        f[i] = ib[start[c] + i]
        return read, write

    def _slots(self, names, packed=frozenset()):
        """(index into start/count, attribute, int buffer?, width) of each segment moved:
        attribute c at c, its packed colour at len(attrs) + c."""
        A = len(self.attrs)
        for c, a in enumerate(self.attrs):
            if a in packed:
                yield A + c, a, True, 1
            elif a in names:
                yield c, a, a in self.ints, WIDTH[self.em.kinds[a]]

    def _layout(self, n: int, names, packed=frozenset()):
        """Each segment's start and count (n, or 0 where nothing is moved) and the two
        buffers, sized for them."""
        start, count = (np.zeros(max(1, 2 * len(self.attrs)), np.int32) for _ in range(2))
        size = [0, 0]
        for c, _, k, w in self._slots(names, packed):
            start[c], count[c] = size[k], n
            size[k] += n * w
        if max(size) >= 2**31:
            raise ValueError(f"{n} particles' attributes exceed what one transfer moves")
        return start, count, np.empty(max(size[0], 1), np.float32), np.empty(max(size[1], 1), np.int32)

    def _launch(self, which: int, n: int, start: np.ndarray, count: np.ndarray, *rest) -> None:
        """Kernel `which` (0 read, 1 write) for the slots with a count: a selected one
        for up to SELECTED_MAX slots (not packed colours: those always), else the one
        testing counts at run time."""
        used = frozenset(np.flatnonzero(count).tolist())
        packs = any(c >= len(self.attrs) for c in used)
        key = used if packs or len(used) <= SELECTED_MAX else None
        if key not in self._kernels:
            self._kernels[key] = self._make(key)
        self._kernels[key][which](n, start, count, *rest)

    def _views(self, n: int, names, start, fb, ib, packed=frozenset()) -> dict[str, np.ndarray]:
        """Each attribute moved: its segment of the buffers as an (n,) or (n, w) array (a
        packed colour: uint32)."""
        out = {}
        for c, a, k, w in self._slots(names, packed):
            seg = (ib if k else fb)[start[c]:start[c] + n * w]
            out[a] = seg.view(np.uint32) if a in packed else seg if w == 1 else seg.reshape(n, w)
        return out

    def read(self, n: int, names=None, rank: np.ndarray | None = None,
             packed=frozenset()) -> dict[str, np.ndarray]:
        """{attribute: its first n values} (float32 or int32, vectors (n, width)) for the
        attributes in `names` (all where None); with `rank` (a permutation of 0..n-1),
        store place j's value is value rank[j] (in the kernel, in parallel). The RGBA
        attributes in `packed` come as 0xRRGGBBAA uint32 in 8-bit sRGB
        (colors.pack_colors's table), for the viewer."""
        if rank is not None and (len(rank) != n or n and not 0 <= rank.min() <= rank.max() < n):
            raise ValueError(f"a rank of {len(rank)} places for {n} particles")  # the kernel trusts it
        names = set(self.attrs if names is None else names)
        packed = set(packed) & names
        if packed - self.colors:
            raise ValueError(f"only RGBA attributes pack as colours, not {sorted(packed - self.colors)}")
        start, count, fb, ib = self._layout(n, names, packed)
        if count.any():
            at = np.zeros(1, np.int32) if rank is None else np.ascontiguousarray(rank, np.int32)
            self._launch(0, n, start, count, fb, ib, at, int(rank is not None))
        return self._views(n, names, start, fb, ib, packed)

    def write(self, n: int, values: dict[str, np.ndarray]) -> None:
        """Store places 0..n-1 of each attribute in `values` (n values each)."""
        start, count, fb, ib = self._layout(n, set(values))
        for a, view in self._views(n, set(values), start, fb, ib).items():
            view[...] = values[a]  # numpy broadcasting: a wrong shape raises
        if count.any():
            self._launch(1, n, start, count, fb, ib)


class ParticleFields:
    """An emitter's particle storage: one field per attribute, plus bookkeeping."""

    def __init__(self, plan: EmitterPlan, system: SystemFields, shared: "Shared | None" = None,
                 capacity: int | None = None):
        self.plan, self.system = plan, system
        # the places stored: the plan's capacity, or more (headroom_capacity); the plan's
        # is what spawning fills (Simulation._spawn), the kernels see only these
        self.capacity = plan.spec.capacity if capacity is None else capacity
        assert self.capacity >= plan.spec.capacity
        self.kinds = dict(plan.attributes)
        self.fields = {n: new_field(k, self.capacity) for n, k in self.kinds.items()}
        # every attribute field made, by (name, kind): an attribute stored again takes its own
        self._made_fields = {(n, self.kinds[n]): f for n, f in self.fields.items()}
        self.transfer = Transfer(self)
        self.dead = ti.field(ti.i32, self.capacity)
        self.id_base = ti.field(ti.i32, ())
        self.alive_after = ti.field(ti.i32, ())
        self.died = ti.field(ti.i32, ())  # removed this frame: the end-of-frame kernel counts
        self.iteration = ti.field(ti.i32, ())
        self.alive = ti.field(ti.i32, ())  # particles alive, for lockstep kernels
        self._scalars: dict[int, tuple[Any, backend.Scalar]] = {}
        self.params = param_block(plan)
        self.stat_fields: dict[str, tuple[str, Any, Any]] = {}  # key -> (name, Stat, field)
        self.events: dict[str, EventBuffer] = {}  # the events it sends
        for call in plan.calls():
            for name, (cap, carried) in call.module.events().items():
                self.events[name] = system.events[(plan.name, name)] = EventBuffer(
                    cap, {n: self.kinds[n] for n in carried})
        if plan.spec.event_handlers:  # which handler and event spawned a newborn
            self.event_from = ti.field(ti.i32, self.capacity)
            self.event_index = ti.field(ti.i32, self.capacity)
        self.specs = dict(plan.spec.data_interfaces)
        self.interfaces = {name: spec.create(name, self.capacity)
                           for name, spec in self.specs.items()}
        for name in plan.columns:  # before any module builds against it
            self.interfaces[name].store_by_columns()
        for name, _, members in plan.shared:  # a view of the system's, at this emitter's base
            base = next(b for e, b, _ in system.grids[name][1] if e == plan.name)
            self.specs[name] = shared.specs[name]
            store = shared.storage[name]  # one emitter alone on it: the storage is its view
            self.interfaces[name] = store.view(base, self.capacity) if len(members) > 1 else store
        # system grids it reads and others populate: found at compile time (SystemFields.grids)
        self.read_grids = {name: members for name, _, members in plan.reads}
        self._reading: dict[str, Any] = {}

    def take_attributes(self, attributes: dict[str, str]) -> None:
        """Store `attributes` (in their order): a new one gets a new field (in the running
        program, beside the others: Taichi frees fields only with the program), one
        stored before takes its field again (one no longer stored keeps it for an edit
        back). The transfers are made anew (their kernels compile on first use)."""
        self.kinds = dict(attributes)
        for key in self.kinds.items():
            if key not in self._made_fields:
                self._made_fields[key] = new_field(key[1], self.capacity)
        self.fields = {n: self._made_fields[(n, k)] for n, k in self.kinds.items()}
        self.transfer = Transfer(self)

    def storage(self) -> tuple:
        """What take_attributes changes, for restore_storage."""
        return dict(self.kinds), dict(self.fields), self.transfer

    def restore_storage(self, storage: tuple) -> None:
        kinds, fields, self.transfer = storage
        self.kinds, self.fields = dict(kinds), dict(fields)

    def scalar(self, f) -> "backend.Scalar":
        """The host's fast access to one of this emitter's 0-d fields (its counters, its
        stats, its events' counts: read and written every frame)."""
        got = self._scalars.get(id(f))
        if got is None or got[0] is not f:
            got = self._scalars[id(f)] = (f, backend.Scalar(f))
        return got[1]

    def grid_for_reading(self, name: str) -> Any:
        """A system grid this emitter reads and does not populate: its storage as an
        emitter with no particles in it sees it (own(k) is always -1)."""
        if name not in self._reading:
            self._reading[name] = self.system.grids[name][0].view(-1, 0)
        return self._reading[name]

    def grid_position(self, name: str) -> Callable:
        """A ti.func(j): the position at place j of grid `name` (see BindContext)."""
        if name in self.plan.spec.data_interfaces:  # its own grid: its own particles
            parts = [(0, self.capacity, self.fields["Particles.Position"])]
        else:  # a system grid: every populator's, at its base
            parts = [(base, cap, self.system.particles[e].fields["Particles.Position"])
                     for e, base, cap in self.system.grids[name][1]]
        if len(parts) == 1:
            f = parts[0][2]

            @ti.func
            def one(j):
                return f[j]
            return one
        bases, caps, fields = zip(*parts)

        @ti.func
        def position(j):
            p = ti.Vector([0.0, 0.0, 0.0])
            for m in ti.static(range(len(fields))):
                if bases[m] <= j and j < bases[m] + caps[m]:
                    p = fields[m][j - bases[m]]
            return p
        return position

    def kind_of(self, name: str) -> str | None:
        if name in ENGINE:
            return ENGINE[name]
        if name.startswith("User."):
            return self.system.user_kinds.get(name)
        foreign = split_foreign(name)
        if foreign is not None:
            other = self.system.particles.get(foreign[0])
            return None if other is None else other.kinds.get(foreign[1])
        if name.startswith("Event."):
            kinds = {b.kinds.get(name[6:]) for b in self.handled()}
            return kinds.pop() if len(kinds) == 1 else None
        return self.kinds.get(name)

    def handled(self) -> list[EventBuffer]:
        """The buffers of the events its handlers take, in handler order."""
        return [self.system.events[(h.source, h.event)] for h in self.plan.spec.event_handlers]

    def event_reader(self, name: str, kind: str) -> Callable:
        """A ti.func(i): attribute `name` of the event that spawned newborn i."""
        bufs = [b.fields[name] for b in self.handled()]
        have = self.handled()[0].kinds[name]
        missing = constant(have, default_of(name, have))
        src, at = self.event_from, self.event_index

        @ti.func
        def read(i):
            v = missing(i)
            for h in ti.static(range(len(bufs))):
                if src[i] == h:
                    v = bufs[h][at[i]]
            return v
        return as_kind(read, have, kind)

    def foreign_reader(self, name: str, kind: str, key: Callable | None) -> Callable:
        """A ti.func(i) reading another emitter's attribute ("E.Particles.X"): its
        particle i, or (key given) the one whose UniqueID is key(i); its default when
        there is none."""
        emitter, attr = split_foreign(name)
        other = self.system.particles[emitter]
        f, alive, uid = other.fields[attr], other.alive, other.fields["Particles.UniqueID"]
        have = other.kinds[attr]
        missing = constant(have, default_of(attr, have))
        by_id = key is not None

        @ti.func
        def find(i):
            j = -1
            if ti.static(by_id):  # the other's particles are in UniqueID order
                want, lo, hi = ti.cast(key(i), ti.i32), 0, alive[None]
                while lo < hi:
                    mid = (lo + hi) // 2
                    if uid[mid] < want:
                        lo = mid + 1
                    else:
                        hi = mid
                if lo < alive[None] and uid[lo] == want:
                    j = lo
            elif i < alive[None]:
                j = i
            return j

        @ti.func
        def read(i):
            j = find(i)
            v = missing(i)
            if j >= 0:
                v = f[j]
            return v
        return as_kind(read, have, kind)

    def reader(self, name: str, kind: str | None = None) -> Callable:
        if name == "Engine.Time" or name == "Engine.DeltaTime":
            ef, k = self.system.engine_f, 0 if name == "Engine.Time" else 1
            return traced(lambda i: element(ef, k))
        if name.startswith("User."):
            base, _ = self.system.user.slots[name]
            return param_reader(self.system.user, base, self.system.user_kinds[name])
        f = self.fields.get(name)
        if f is None:  # an optional read nobody writes: its default
            a = ATTRIBUTES[name]
            return constant(a.kind, a.default)
        return as_kind(traced(lambda i: element(f, i)), self.kinds[name], kind)


def as_kind(read: Callable, have: str, kind: str | None) -> Callable:
    """`read` (a ti.func(i) of kind `have`) as an input of `kind` wants it: an int read as
    a float is cast."""
    if not (have == INT and kind == FLOAT):
        return read
    return traced(lambda i: ti.cast(read(i), ti.f32))


def _pieces_for(k: KernelPlan, em: ParticleFields, store: dict | None = None) -> list[Piece]:
    writes = frozenset(a for call in k.calls for a in call.module.write_set())
    return [call.module.build(BindContext(em, call, k.stage, key, k.iterations,
                                          None if store is None else (store, (k.label, c)),
                                          writes))
            for c, (call, key) in enumerate(zip(k.calls, stat_keys(k)))]


def kernel_identifier(name: str) -> str:
    """An ASCII identifier for a kernel named after user text (emitter and stage names
    are free text; Taichi and LLVM see only this): [A-Za-z0-9_] kept, anything else as
    _xHEX_."""
    out = "".join(c if c.isascii() and (c.isalnum() or c == "_") else f"_x{ord(c):x}_"
                  for c in name)
    return out if out[:1].isalpha() else "k_" + out


# Taichi 1.7's CPU range-for hands out 512-1024 iterations a task (codegen_cpu.cpp: the
# adaptive block_dim, which overrides ti.loop_config): a spread block's loop runs 1024
# iterations per real one, the rest empty, so that each real one is a task of its own
TASK_STRIDE = 1024
# On the CPU a parallel top-level loop hands its tasks to Taichi's thread pool and the
# launching thread waits: ~50 us a loop on an idle machine (a sleeping core woken), ~12
# with the other core busy, whatever the work (docs/NOTES.md). A block over at most
# SERIAL_PARTICLES particles or SERIAL_ITERATIONS fixed iterations (cells, places), and
# the fused particle loop of an emitter of at most SERIAL_BODY (Taichi's smallest task:
# such a loop runs on one thread anyway), run on the launching thread instead: frames of
# pbd_basic 0.75 -> 0.07 ms, the 2000-grain silo 0.89x, granular columns 0.92x, pbd_10k
# 0.93x (docs/benchmarks.md); larger loops keep the threads. Not on a GPU (one thread).
SERIAL_PARTICLES = 16384
SERIAL_ITERATIONS = 1 << 16
SERIAL_BODY = 512
# A program of one CPU thread (a wedge's Ray task, --threads 1) has nothing to share
# out: every block runs on the launching thread (Gauss-Seidel columns 0.74x, sand_column
# 0.73x, pbd_10k 0.96x on one thread). Not the fused particle loops: serialized, LLVM
# compiles them differently enough to round differently (the silo scene's particles
# were not bitwise those of 2 threads), and a thread count must never change a result.
SERIAL_ONE_THREAD = True


def serial_class(capacity: int) -> tuple[bool, bool]:
    """(the fused loop, the particle blocks) serialized for an emitter of `capacity`:
    decided by the graph's capacity, so that a run and a preview (headroom) of a graph
    compile alike; a capacity edit in place keeps it (Simulation._recompilable)."""
    return capacity <= SERIAL_BODY, capacity <= SERIAL_PARTICLES


class _Run:
    """One top-level loop of a stage kernel: a block (`func`, `extent`), or an emitter's
    fused particle loop (`bodies`, in `order`). Its particle range is the kernel's
    (lo, hi) arguments when `bounded` (one emitter's kernel), else [0, alive)."""

    def __init__(self, em: ParticleFields, bounded: bool, func: Callable | None = None,
                 extent: Any = None, pieces: list[Piece] | None = None, spread: bool = False):
        cpu = backend.on_cpu()
        # spread: a CPU task per iteration (TASK_STRIDE); a GPU runs one a thread anyway
        self.func, self.extent, self.spread = func, extent, spread and cpu
        # by the graph's capacity, not the store: a preview's headroom compiles alike
        body, particles = serial_class(em.plan.spec.capacity)
        # self.serial: a block on the launching thread (a fused loop: serial_body)
        if func is None or extent == 1:  # a block of one: always
            self.serial = extent == 1
        elif cpu and SERIAL_ONE_THREAD and backend.threads() == 1:
            self.serial = True  # one thread: nothing to share out
        else:
            self.serial = cpu and not spread and (
                particles if extent == "particles"
                else isinstance(extent, int) and extent <= SERIAL_ITERATIONS)
        self.serial_body = cpu and body  # the same for any thread count
        self.bodies = [p.body for p in pieces or () if p.body is not None]
        self.dead = em.dead
        orders = [p.order for p in pieces or () if p.order is not None]
        self.order, self.ordered = (orders[0], True) if orders else (None, False)
        alive = em.alive

        @ti.func
        def arg(x):
            return x

        @ti.func
        def zero(_):
            return 0

        @ti.func
        def count(_):
            return alive[None]
        self.first, self.end = (arg, arg) if bounded else (zero, count)


def make_stage_kernel(name: str, pieces: list[Piece], em: ParticleFields, spawn: bool,
                      counts_dead: bool = False):
    """One emitter's stage kernel, (lo, hi, id0, it); `counts_dead`: it also counts the
    particles removed by the frame into em.died (the end of the frame's: no kernel of its
    own to launch for the count)."""
    return make_kernel(name, [(pieces, em)], spawn=spawn, bounded=True,
                       counts_dead=counts_dead)


def make_group_kernel(name: str, members: list[tuple[list[Piece], ParticleFields]]):
    """One lockstep stage of several emitters (the same modules at the same places, see
    the module docstring for the order); each emitter's particle count is its `alive`
    (call it with lo = hi = id0 = 0)."""
    return make_kernel(name, members)


def make_kernel(name: str, members: list[tuple[list[Piece], ParticleFields]],
                spawn: bool = False, bounded: bool = False, counts_dead: bool = False):
    """pre blocks, each member's fused particle loop, post blocks; with several members
    block j of module m runs for every member before block j + 1 or module m + 1."""
    def blocks(which: str) -> list[_Run]:
        out = []
        for m in range(len(members[0][0])):
            for j in range(max(len(getattr(ps[m], which)) for ps, _ in members)):
                out += [_Run(em, bounded, b.func, b.extent, spread=b.spread) for ps, em in members
                        for b in getattr(ps[m], which)[j:j + 1]]
        return out
    loops = [r for r in (_Run(em, bounded, pieces=ps) for ps, em in members)
             if r.bodies or counts_dead]
    died = members[0][1].died if counts_dead else None
    runs = blocks("pre") + loops + blocks("post")
    iterations = [em.iteration for _, em in members]
    id_base = members[0][1].id_base

    def stage(lo: ti.i32, hi: ti.i32, id0: ti.i32, it: ti.i32):
        for f in ti.static(iterations):
            f[None] = it
        if ti.static(counts_dead):
            died[None] = 0
        if ti.static(spawn):
            id_base[None] = id0 - lo  # the newborn in slot i gets UniqueID id_base + i
        for r in ti.static(runs):
            if ti.static(len(r.bodies) > 0 or counts_dead):
                if ti.static(r.serial_body):
                    ti.loop_config(serialize=True)
                for k in range(r.first(lo), r.end(hi)):
                    i = k
                    if ti.static(r.ordered):
                        i = r.order[k]
                    if ti.static(spawn):
                        r.dead[i] = 0
                    if r.dead[i] == 0:
                        for f in ti.static(r.bodies):
                            f(i)
                    if ti.static(counts_dead):  # removed before or by this kernel
                        if r.dead[i] != 0:
                            ti.atomic_add(died[None], 1)
            elif ti.static(r.extent == "particles"):
                if ti.static(r.serial):
                    ti.loop_config(serialize=True)
                for i in range(r.first(lo), r.end(hi)):
                    r.func(i)
            elif ti.static(r.spread and not r.serial):  # one iteration in each task
                for i in range(r.extent * TASK_STRIDE):
                    if i % TASK_STRIDE == 0:
                        r.func(i // TASK_STRIDE)
            else:  # serial: on the launching thread (a block of one always: a parallel
                if ti.static(r.serial):  # task of one costs ~15 us of thread-pool dispatch)
                    ti.loop_config(serialize=True)
                for i in range(r.extent):
                    r.func(i)

    stage.__name__ = stage.__qualname__ = kernel_identifier(name)
    return backend.Launcher(ti.kernel(stage))


class Shared:
    """A lockstep group's shared storage: the system data interfaces its emitters use
    (sized for all of them) and the fields their calls share (`ctx.shared_scratch`)."""

    def __init__(self, graph, names: list[str], capacity: dict[str, int]):
        self.specs = {n: graph.data_interfaces[n] for n in names}
        self.storage = {n: self.specs[n].create(n, capacity[n]) for n in names}
        self.store: dict = {}


def make_compaction(em: ParticleFields):
    """compact(n): a stable in-place compaction of the survivors of a frame that removed
    some (em.died, which the end-of-frame kernel counts; UniqueID order is kept). The
    shared grids it populates that other emitters read (after this one's frame) are
    renumbered: a survivor's place follows it, a removed one's becomes -1 (readers skip
    it). On the CPU one thread walks the places; on a GPU, make_parallel_compaction."""
    if not backend.on_cpu():
        return make_parallel_compaction(em)
    dead, out = em.dead, em.alive_after
    fields = list(em.fields.values())
    grids = [em.interfaces[name] for name, _ in em.plan.read_by]
    renumber = bool(grids)
    moved = ti.field(ti.i32, em.capacity if renumber else 1)

    @ti.kernel
    def compact(n: ti.i32):
        for _ in range(1):  # one thread: dst <= src, so moving forward in place is safe
            k = 0
            for i in range(n):
                if ti.static(renumber):
                    moved[i] = -1
                if dead[i] == 0:
                    if k != i:
                        for f in ti.static(fields):
                            f[k] = f[i]
                    if ti.static(renumber):
                        moved[i] = k
                    k += 1
            out[None] = k
        for i in range(n):
            dead[i] = 0
        for g in ti.static(grids):
            renumber_grid(g, moved, n)

    return backend.Launcher(compact)


# places a thread of the GPU compaction counts and moves (a GPU thread's loops stay
# short: a software driver caps them at 65,535 iterations, docs/NOTES.md)
COMPACT_RUN = 1 << 12


def kind_buffers(em: ParticleFields, also: tuple = ()) -> tuple[dict, list]:
    """A capacity-long buffer for each attribute kind (bools share the ints') and for
    the kinds in `also`, and each attribute paired with its kind's: (buffers by kind,
    [(field, buffer)]). Made in a fixed order: the fields' SNode ids are in a kernel's
    offline-cache key (a set's order changes with the process's hash seed: the kernel
    compiled every run)."""
    canon = {BOOL: INT}
    kinds = sorted({canon.get(k, k) for k in em.kinds.values()} | set(also))
    temps = {k: new_field(k, em.capacity) for k in kinds}
    return temps, [(f, temps[canon.get(em.kinds[a], em.kinds[a])]) for a, f in em.fields.items()]


def make_parallel_compaction(em: ParticleFields):
    """compact(n) for a GPU backend, the same result as the CPU's walk: each run of
    COMPACT_RUN places counts its survivors (in parallel), one thread turns the counts
    into the runs' first new places, each run then numbers its survivors in place order
    (in parallel), and every attribute is permuted through a buffer of its kind."""
    dead, out, cap = em.dead, em.alive_after, em.capacity
    _, pairs = kind_buffers(em)
    grids = [em.interfaces[name] for name, _ in em.plan.read_by]
    runs = (cap + COMPACT_RUN - 1) // COMPACT_RUN
    first, src, moved = ti.field(ti.i32, runs + 1), ti.field(ti.i32, cap), ti.field(ti.i32, cap)

    @ti.kernel
    def compact(n: ti.i32):
        used = (n + COMPACT_RUN - 1) // COMPACT_RUN
        for r in range(used):
            c = 0
            for i in range(r * COMPACT_RUN, ti.min((r + 1) * COMPACT_RUN, n)):
                c += ti.cast(dead[i] == 0, ti.i32)
            first[r + 1] = c
        for _ in range(1):
            first[0] = 0
            for r in range(used):
                first[r + 1] = first[r + 1] + first[r]
            out[None] = first[used]
        for r in range(used):
            k = first[r]
            for i in range(r * COMPACT_RUN, ti.min((r + 1) * COMPACT_RUN, n)):
                moved[i] = -1
                if dead[i] == 0:
                    src[k], moved[i] = i, k
                    k += 1
        permute(pairs, src, out, dead, n)
        for g in ti.static(grids):
            renumber_grid(g, moved, n)

    return backend.Launcher(compact)


@ti.func
def permute(pairs: ti.template(), src: ti.template(), count: ti.template(), dead: ti.template(), n):
    """Every attribute f of `pairs` (f, the buffer of its kind) takes f[src[k]] at k, for
    k < count[None], through its buffer; the n places' removal marks are cleared."""
    for f, t in ti.static(pairs):
        for k in range(count[None]):
            t[k] = f[src[k]]
        for k in range(count[None]):
            f[k] = t[k]
    for i in range(n):
        dead[i] = 0


@ti.func
def renumber_grid(g: ti.template(), moved: ti.template(), n):
    """The entries of g's cell lists (and of the places after them) that are an
    emitter's particles 0..n-1 (its view's base) follow them to their new places
    `moved` (-1: removed; readers skip it)."""
    for a in range(g.cursor_out[None]):
        j = g.sorted[a] - g.base
        if 0 <= j and j < n:
            g.sorted[a] = -1
            if moved[j] >= 0:
                g.sorted[a] = g.base + moved[j]


def cell_order(plan: EmitterPlan) -> bool:
    """Is the emitter stored in its grid's cell order (plan.cell_order) here? On the CPU
    only: the reorder walks the grid on one thread, and a GPU's threads read memory
    apart anyway (the store stays in UniqueID order, which nothing else depends on)."""
    return bool(plan.cell_order) and backend.on_cpu()


def make_reorder(em: ParticleFields):
    """reorder(n): the end of frame of an emitter stored in cell order (plan.cell_order):
    the survivors (dead 0) move to the order of that grid's last population — its cells
    in order, then the particles in none by place — every attribute permuted in
    parallel through a buffer of its kind; `alive_after` is their count. Each grid it
    uses is renumbered to the new places (a removed particle's entry becomes -1) and its
    per-particle cells permuted, so the cell lists stay true for whoever reads them
    before the next population (grid_cells, readers of a shared grid). Deterministic: the
    order is the grid's, which is sorted within each cell."""
    dead, out, cap = em.dead, em.alive_after, em.capacity
    g = em.interfaces[em.plan.cell_order]
    grids = list({id(v): v for v in em.interfaces.values()}.values())
    temps, pairs = kind_buffers(em, also=(INT,))
    cells = temps[INT]
    src, moved = ti.field(ti.i32, cap), ti.field(ti.i32, cap)
    base = g.base

    @ti.kernel
    def reorder(n: ti.i32):
        for i in range(n):
            moved[i] = -1
        for _ in range(1):  # one thread: the new order, walking the grid's
            m = 0
            for a in range(g.start[g.n_cells]):
                j = g.sorted[a] - base
                if 0 <= j and j < n:  # (on a shared grid, others' entries are not)
                    if dead[j] == 0:
                        src[m], moved[j] = j, m
                        m += 1
            for i in range(n):
                if g.cell[base + i] < 0 and dead[i] == 0:
                    src[m], moved[i] = i, m
                    m += 1
            out[None] = m
        permute(pairs, src, out, dead, n)
        for gr in ti.static(grids):
            renumber_grid(gr, moved, n)
            for k in range(n):
                cells[k] = -1
                if k < out[None]:
                    cells[k] = gr.cell[gr.base + src[k]]
            for k in range(n):
                gr.cell[gr.base + k] = cells[k]
    return backend.Launcher(reorder)


class CompiledEmitter:
    """An emitter ready to step: fields, stage kernels, spawn scripts. Its fields are
    made first (`SystemFields.particles` knows them: another emitter's modules may read
    them), its kernels by `compile`. In a lockstep group, `shared_stages` (indices into
    plan.kernels) are left to the group's kernels and their pieces kept in `pieces`."""

    def __init__(self, plan: EmitterPlan, system: SystemFields, shared: Shared | None = None,
                 shared_stages: frozenset[int] = frozenset(), capacity: int | None = None):
        self.plan, self._shared, self._stages = plan, shared, shared_stages
        self.f = ParticleFields(plan, system, shared, capacity)
        system.particles[plan.name] = self.f
        self.kernels: list[tuple[KernelPlan, Any]] = []
        self.pieces: dict[int, list[Piece]] = {}
        self._stats_of: dict[int, dict[str, Any]] = {}  # kernel index -> its stat_fields
        # every kernel made (`compile`, `recompile`), by `made_key`: an edit back to a
        # structure seen before takes its kernel again, compiled
        self._made: dict[tuple, tuple[Any, dict[str, Any]]] = {}
        self.recompiled = 0  # kernels `recompile` made (each holds memory until a restart)
        self.grouped = False  # in a lockstep group with other emitters (CompiledGroup)

    def _make_kernel(self, s: int, k: KernelPlan) -> Any:
        """Kernel s of the plan (its stats recorded as its own)."""
        before = set(self.f.stat_fields)
        if s in self._stages:
            self.pieces[s] = _pieces_for(k, self.f, self._shared.store)
            kern = None
        else:
            kern = make_stage_kernel(k.name, _pieces_for(k, self.f), self.f,
                                     k.stage == "particle_spawn", k.stage == "end_of_frame")
        self._stats_of[s] = {key: v for key, v in self.f.stat_fields.items() if key not in before}
        return kern

    def compile(self) -> None:
        for s, k in enumerate(self.plan.kernels):
            self.kernels.append((k, self._make_kernel(s, k)))
        p = self.f.params
        self._made = {made_key(self.plan, s): (kern, self._stats_of[s])
                      for s, (_, kern) in enumerate(self.kernels)}
        p.field = ti.field(ti.f32, max(1, len(p.values)))
        p.upload()
        self.compact = make_compaction(self.f)
        self.reorder = make_reorder(self.f) if cell_order(self.plan) else None
        # each attribute set's storage and the kernels that move all of it (`recompile`)
        self._kept = {attribute_set(self.f.kinds): (self.f.storage(), self.compact, self.reorder)}
        handlers = self.plan.spec.event_handlers
        self.assign_events = make_event_assignment(self.f) if handlers else None
        self.assign_listed = make_listed_assignment(self.f) if handlers else None

    def recompile(self, plan: EmitterPlan, stages: list[int]) -> tuple:
        """Take `plan` (graph/plan.changed_kernels(plan, self.plan) == stages: the same
        fields and parameter segments) with new kernels for `stages` only; the others,
        compiled, are kept. Returns what `undo` needs to go back. Not in a lockstep group.
        The caller writes the plan's values (Simulation._write_values); here only the
        slots the new kernels look up are set."""
        assert not self._stages
        f = self.f
        old = (self.plan, list(self.kernels), dict(self._stats_of), f.params.slots,
               f.storage(), self.compact, self.reorder)
        self.plan = f.plan = plan
        f.params.slots = param_block(plan).slots
        key = attribute_set(plan.attributes)
        if key != attribute_set(f.kinds):  # attributes added or removed: the kernels that
            kept = self._kept.get(key)  # move every one, made once a set
            if kept is None:
                f.take_attributes(plan.attributes)
                kept = self._kept[key] = (f.storage(), make_compaction(f),
                                          make_reorder(f) if cell_order(plan) else None)
                self.recompiled += ATTRIBUTE_KERNELS
            else:
                f.restore_storage(kept[0])
            self.compact, self.reorder = kept[1:]
        for s in stages:
            k = plan.kernels[s]
            for key in self._stats_of.pop(s, {}):
                f.stat_fields.pop(key, None)
            made = made_key(plan, s)
            if made not in self._made:
                self._made[made] = (self._make_kernel(s, k), self._stats_of[s])
                self.recompiled += 1
            kern, self._stats_of[s] = self._made[made]
            self.kernels[s] = (k, kern)
        self._order_stats()
        return old

    def holds(self, capacity: int) -> bool:
        """Can this emitter take `capacity` in place: its store holds that many, and its
        kernels compile for it as for its capacity now (serial_class)?"""
        return capacity <= self.f.capacity and \
            serial_class(capacity) == serial_class(self.plan.spec.capacity)

    def compiles(self, plan: EmitterPlan, stages: list[int]) -> int:
        """How many kernels `recompile(plan, stages)` would compile (not made before):
        with other attributes, also the compaction and the transfers (read-back, write)."""
        return sum(made_key(plan, s) not in self._made for s in stages) + \
            (ATTRIBUTE_KERNELS if attribute_set(plan.attributes) not in self._kept else 0)

    def undo(self, old: tuple) -> None:
        """Back to the plan and kernels before a `recompile` (its return value); the
        caller writes the old plan's values."""
        self.plan, self.kernels, self._stats_of, self.f.params.slots, storage, \
            self.compact, self.reorder = old
        self.f.restore_storage(storage)
        self.f.plan = self.plan
        self._order_stats()

    def _order_stats(self) -> None:
        """stat_fields in kernel order, as a fresh bind would list them."""
        self.f.stat_fields = {key: v for s in sorted(self._stats_of)
                              for key, v in self._stats_of[s].items()}


HEADROOM_MOST = 1 << 18  # places of headroom at most (2x up to 256k, then +256k)


def headroom_capacity(capacity: int) -> int:
    """The places stored for an emitter of `capacity` with headroom (live previews), so
    that an edit of the capacity up to that (or any edit down) keeps every field and
    kernel (Simulation.reload): the end of its serial class (serial_class: up to
    SERIAL_BODY, then up to SERIAL_PARTICLES), where an edit past the store would have to
    compile every kernel anyway, or twice the capacity where that is more, at most
    HEADROOM_MOST more. So every capacity edit of a preview within its serial class is in
    place: 64 -> 500 stores 512 places (~15 KB for pbd_basic's attributes), 600 -> 16,000
    stores 16,384 (the kernels loop over the particles alive, not the places stored)."""
    body, particles = serial_class(capacity)
    end = SERIAL_BODY if body else SERIAL_PARTICLES if particles else 0
    return max(end, capacity + min(capacity, HEADROOM_MOST))


def attribute_set(kinds: dict[str, str]) -> tuple:
    """An emitter's attributes and their kinds, whatever their order."""
    return tuple(sorted(kinds.items()))


def made_key(plan: EmitterPlan, s: int) -> tuple:
    """What kernel s of `plan` compiles to, among plans whose parameter segments lie
    where `plan`'s do (graph/plan.changed_kernels)."""
    k = plan.kernels[s]
    return (s, kernel_structure(k), tuple((p, len(v)) for p, v in plan.params[s]),
            kernel_attributes(plan, k))


def make_event_assignment(em: ParticleFields):
    """assign(lo, hi, handler, first, per): newborns [lo, hi) come from `handler`'s
    events, `per` each, numbered from event `first`; assign(lo, hi, -1, 0, 1): from
    no event."""
    src, at = em.event_from, em.event_index

    @ti.kernel
    def assign(lo: ti.i32, hi: ti.i32, handler: ti.i32, first: ti.i32, per: ti.i32):
        for i in range(lo, hi):
            src[i] = handler
            at[i] = first + (i - lo) // per
    return backend.Launcher(assign)


def make_listed_assignment(em: ParticleFields):
    """assign(lo, handler, at): newborn lo + j comes from event at[j] of `handler`."""
    src, ev = em.event_from, em.event_index

    @ti.kernel
    def assign(lo: ti.i32, handler: ti.i32, at: ti.types.ndarray(dtype=ti.i32, ndim=1)):
        for j in range(at.shape[0]):
            src[lo + j] = handler
            ev[lo + j] = at[j]
    return assign


class CompiledGroup:
    """The emitters of one lockstep group (Plan.groups), bound together: the system data
    interfaces they share, each emitter's own kernels, and one kernel per simulation
    stage that uses a shared interface (`kernels`: stage index -> kernel), run in
    place of the members' own. Fields first; `compile` (once every group's fields
    exist) makes the kernels."""

    def __init__(self, plan, group: tuple[int, ...], system: SystemFields,
                 headroom: bool = False):
        eps = [plan.emitters[e] for e in group]
        sizes = {n: sum(c for _, c in members) for ep in eps for n, _, members in ep.shared}
        shared = Shared(plan.graph, sorted(sizes), sizes)
        for n, storage in shared.storage.items():  # readers of other groups find them here
            members = next(m for ep in eps for name, _, m in ep.shared if name == n)
            bases = [sum(c for _, c in members[:k]) for k in range(len(members))]
            system.grids[n] = (storage, [(e, b, c) for (e, c), b in zip(members, bases)])
        names = set(sizes) if len(eps) > 1 else set()
        self.stages = frozenset(s for s, k in enumerate(eps[0].kernels)
                                if k.stage == "simulation_stage" and
                                any(shared_stage(ep.kernels[s].calls, names) for ep in eps))
        alone = len(eps) == 1 and not eps[0].shared  # headroom only where nothing else
        self.emitters = [CompiledEmitter(ep, system, shared, self.stages,  # sizes by its capacity
                                         headroom_capacity(ep.spec.capacity)
                                         if headroom and alone else None) for ep in eps]
        for ce in self.emitters:
            ce.grouped = len(eps) > 1
        self.kernels: dict[int, Any] = {}

    def compile(self) -> None:
        for ce in self.emitters:
            ce.compile()
        for s in sorted(self.stages):
            eps = [ce.plan for ce in self.emitters]
            label = "+".join(ep.name for ep in eps) + "." + eps[0].kernels[s].label
            self.kernels[s] = make_group_kernel(label, [(ce.pieces[s], ce.f)
                                                        for ce in self.emitters])
