"""Neighbor Grid 3D: cell lists of the particles in a box, for neighbour queries.

The box of `world_bbox_size` centred on `center` is split into num_cells cells,
x fastest (linear = (z * ny + y) * nx + x), so three cells adjacent in x are one
contiguous run of the cell-sorted particle list. A grid whose every reader asks for it
(Module.grid_layouts: the Gauss-Seidel collision, whose half shell is runs in z) is
stored z fastest instead, "columns" (linear = (x * ny + y) * nz + z); readers address
cells through `linear` and `unlinear`, and `Simulation.grid_cells` numbers them x fastest
either way. `populate_neighbor_grid` fills it by
a counting sort; cell lists are ordered by particle index (= UniqueID order), which
makes every sum over neighbours deterministic. A particle outside the box is in no
cell (counted as grid_out_of_grid); with max_neighbors_per_cell, particles beyond it
are left out of their cell (counted as grid_overflow).

Shared by emitters (a system-level data interface): one storage for all of them, each
emitter's particles at global indices `base + i` (bases in emitter order, each emitter's
capacity wide), so cell lists are sorted by (emitter, UniqueID) and a sum over
neighbours visits them in the order the union of the emitters, one after another, would
be visited. Each emitter sees the storage through its own `view` (its base, capacity
and counters).
"""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

from pydantic import Field, field_validator
from pydantic_core import PydanticCustomError

from .._base import FLOAT32_TINY, INT, Stat
from .._ti import ti
from . import DataInterface

PosInt = Annotated[int, Field(ge=1)]
Positive = Annotated[float, Field(gt=0)]


class NeighborGrid3D(DataInterface):
    type: Literal["neighbor_grid_3d"]
    num_cells: tuple[PosInt, PosInt, PosInt]
    """cells per axis"""
    world_bbox_size: tuple[Positive, Positive, Positive]
    """size of the covered box, cm; a cell should be at least the largest contact distance"""
    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """centre of the box, cm"""
    max_neighbors_per_cell: PosInt | None = None
    """Niagara-style cap; particles beyond it are left out of the cell and counted"""

    stats = {
        "grid_out_of_grid": Stat(INT, "sum", "particles outside the grid's box",
                                 loss="particles outside the neighbour grid collide with nothing"),
        "grid_overflow": Stat(INT, "sum", "particles left out of full cells",
                              loss="grid cells over max_neighbors_per_cell left particles out"),
    }

    @field_validator("world_bbox_size")
    @classmethod
    def _cells_fit_float32(cls, size, info):
        """A cell below float32's normal range is 0 to the kernels (1 / cell: inf)."""
        for k, (s, n) in enumerate(zip(size, info.data.get("num_cells") or (1, 1, 1))):
            if not s >= n * FLOAT32_TINY:  # both sides normal numbers: no flush to zero
                raise PydanticCustomError("cell_size", (
                    f"{s!r} cm over {n:,} cells (axis {k}) makes cells below float32's "
                    f"smallest normal number ({FLOAT32_TINY:.4g} cm)"))
        return size

    def cell_count(self) -> int:
        nx, ny, nz = self.num_cells
        return nx * ny * nz

    def memory_bytes(self, capacity: int) -> int:
        """Its fields: count and start per cell; sorted, cell and slot per particle."""
        return (2 * self.cell_count() + 3 * capacity) * 4

    shareable: ClassVar[bool] = True

    def create(self, name: str, capacity: int) -> "GridFields":
        return GridFields(name, self, capacity)


class GridFields:
    """The grid's Taichi storage and its addressing ti.funcs; as created, also the view
    of the one emitter that owns it (base 0)."""

    def __init__(self, name: str, spec: NeighborGrid3D, capacity: int):
        self.name = name
        self.base, self.capacity, self.total, self.shared = 0, capacity, capacity, False
        self.dims = tuple(int(n) for n in spec.num_cells)
        nx, ny, nz = self.dims
        self.n_cells = nx * ny * nz
        self.max_per_cell = int(spec.max_neighbors_per_cell or 0)
        size = tuple(float(s) for s in spec.world_bbox_size)
        self.cell_size = tuple(s / n for s, n in zip(size, self.dims))
        self.origin = tuple(c - s / 2 for c, s in zip(spec.center, size))
        self.columns = False  # numbered z fastest (store_by_columns)
        self.count = ti.field(ti.i32, self.n_cells)      # particles kept per cell
        self.start = ti.field(ti.i32, self.n_cells + 1)  # exclusive prefix sum of the counts
        self.sorted = ti.field(ti.i32, capacity)         # particle indices in cell order
        self.cell = ti.field(ti.i32, capacity)           # a particle's cell, -1 if none
        self.slot = ti.field(ti.i32, capacity)           # its place among its cell's, unsorted
        self.cursor_out = ti.field(ti.i32, ())           # next slot after the cells
        self.out_of_grid = ti.field(ti.i32, ())
        self.overflow = ti.field(ti.i32, ())

        origin = ti.Vector(self.origin, dt=ti.f32)
        inv = ti.Vector([1.0 / c for c in self.cell_size], dt=ti.f32)
        dims = ti.Vector(self.dims, dt=ti.i32)

        @ti.func
        def coord(p):
            return ti.cast(ti.floor((p - origin) * inv), ti.i32)

        @ti.func
        def inside(c):
            return (c >= 0).all() and (c < dims).all()

        @ti.func
        def linear(c):
            return (c[2] * ny + c[1]) * nx + c[0]

        @ti.func
        def unlinear(k):
            return ti.Vector([k % nx, (k // nx) % ny, k // (nx * ny)], dt=ti.i32)

        self.coord, self.inside, self.linear, self.unlinear = coord, inside, linear, unlinear
        self.own = _owner(self)

    def store_by_columns(self) -> None:
        """Number the cells z fastest (the module docstring): before any module builds
        (the runtime does it where Module.grid_layouts asks)."""
        nx, ny, nz = self.dims

        @ti.func
        def linear(c):
            return (c[0] * ny + c[1]) * nz + c[2]

        @ti.func
        def unlinear(k):
            return ti.Vector([k // (nz * ny), (k // nz) % ny, k % nz], dt=ti.i32)

        self.columns, self.linear, self.unlinear = True, linear, unlinear

    def in_rows(self, cell, start, count):
        """numpy: per-particle cells and per-cell starts and counts (as stored) with the
        cells numbered x fastest, the documented numbering, whatever this grid's."""
        if not self.columns:
            return cell, start, count
        import numpy as np

        nx, ny, nz = self.dims
        k = np.arange(self.n_cells)
        stored = (k % nx * ny + k // nx % ny) * nz + k // (nx * ny)  # x fastest -> stored
        number = np.empty_like(stored)
        number[stored] = k
        return np.where(cell >= 0, number[np.maximum(cell, 0)], -1), start[stored], count[stored]

    def view(self, base: int, capacity: int) -> "GridFields":
        """The storage as one of the emitters sharing it sees it: its particle i is at
        global index base + i; own counters; `own(k)`: that emitter's particle at place
        k of `sorted`, or -1."""
        v = object.__new__(GridFields)
        v.__dict__.update(self.__dict__)
        v.base, v.capacity, v.shared = base, capacity, True
        v.out_of_grid, v.overflow = ti.field(ti.i32, ()), ti.field(ti.i32, ())
        v.own = _owner(v)
        return v

    def counters(self) -> dict[str, int]:
        """This view's stats (a shared grid: this emitter's particles only)."""
        return {"grid_out_of_grid": int(self.out_of_grid[None]),
                "grid_overflow": int(self.overflow[None])}


def _owner(g: GridFields):
    """ti.func own(k): the view's particle at place k of g.sorted, or -1 (another
    emitter's, or past the filled places)."""
    base, cap, shared = g.base, g.capacity, g.shared

    @ti.func
    def own(k):
        j = -1
        if k < g.start[g.n_cells]:
            j = g.sorted[k] - base
            if ti.static(shared):
                if j < 0 or j >= cap:
                    j = -1
        return j
    return own
