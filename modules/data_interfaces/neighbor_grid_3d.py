"""Neighbor Grid 3D: cell lists of the particles in a box, for neighbour queries.

The box of `world_bbox_size` centred on `center` is split into num_cells cells,
x fastest (linear = (z * ny + y) * nx + x), so three cells adjacent in x are one
contiguous run of the cell-sorted particle list. `populate_neighbor_grid` fills it by
a counting sort; cell lists are ordered by particle index (= UniqueID order), which
makes every sum over neighbours deterministic. A particle outside the box is in no
cell (counted as grid_out_of_grid); with max_neighbors_per_cell, particles beyond it
are left out of their cell (counted as grid_overflow).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from .._base import INT, Stat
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

    def cell_count(self) -> int:
        nx, ny, nz = self.num_cells
        return nx * ny * nz

    def memory_bytes(self, capacity: int) -> int:
        """Its fields: count, start, cursor per cell; sorted and cell per particle."""
        return (3 * self.cell_count() + 2 * capacity) * 4

    def create(self, name: str, capacity: int) -> "GridFields":
        return GridFields(name, self, capacity)


class GridFields:
    """The grid's Taichi storage and its addressing ti.funcs."""

    def __init__(self, name: str, spec: NeighborGrid3D, capacity: int):
        self.name = name
        self.dims = tuple(int(n) for n in spec.num_cells)
        nx, ny, nz = self.dims
        self.n_cells = nx * ny * nz
        self.max_per_cell = int(spec.max_neighbors_per_cell or 0)
        size = tuple(float(s) for s in spec.world_bbox_size)
        self.cell_size = tuple(s / n for s, n in zip(size, self.dims))
        self.origin = tuple(c - s / 2 for c, s in zip(spec.center, size))
        self.count = ti.field(ti.i32, self.n_cells)      # particles kept per cell
        self.start = ti.field(ti.i32, self.n_cells + 1)  # exclusive prefix sum of the counts
        self.cursor = ti.field(ti.i32, self.n_cells)
        self.sorted = ti.field(ti.i32, capacity)         # particle indices in cell order
        self.cell = ti.field(ti.i32, capacity)           # a particle's cell, -1 if none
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

    def counters(self) -> dict[str, int]:
        return {"grid_out_of_grid": int(self.out_of_grid[None]),
                "grid_overflow": int(self.overflow[None])}
