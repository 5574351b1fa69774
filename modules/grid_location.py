"""Grid Location: Position on an nx × ny × nz lattice filling a box of `size` about
`center`; particle k (its UniqueID, modulo the lattice's count) takes the point
(k mod nx, (k / nx) mod ny, k / (nx ny)), x fastest, at the cell centres, moved by up to
`jitter` × a cell in each axis (uniform)."""

from typing import Annotated

from pydantic import Field

from .api import INT, PARTICLE_SPAWN, VEC3, Float, Lit, Module, ModuleInputs, Piece, Range, Vec3, ti
from .box_location import BoxLocation

Count = Annotated[int, Field(ge=1, le=100_000)]


class GridLocation(Module):
    name = "grid_location"
    stages = frozenset({PARTICLE_SPAWN})
    summary = "Position on a regular lattice in a box, with jitter"
    reads = {"Particles.UniqueID": INT}
    writes = {"Particles.Position": VEC3}

    class Inputs(ModuleInputs):
        counts: tuple[Count, Count, Count] = (10, 10, 10)
        """points per axis (compiled in)"""
        size: Annotated[Vec3, Range(ge=0)] = Lit((100.0, 100.0, 100.0))
        """box edge lengths, cm"""
        center: Vec3 = Lit((0.0, 0.0, 0.0))
        """cm"""
        jitter: Annotated[Float, Range(ge=0, le=1)] = Lit(0.0)
        """random offset, as a fraction of a cell (0: exact lattice)"""

    def structure(self):
        return tuple(self.inputs.counts)

    bounds = BoxLocation.bounds  # the same box: center and size

    def build(self, ctx) -> Piece:
        nx, ny, nz = (int(c) for c in self.inputs.counts)
        size, center, jitter = ctx.input("size"), ctx.input("center"), ctx.input("jitter")
        u = [ctx.uniform(ctx.next_draw()) for _ in range(3)]
        P, uid = ctx.attr("Particles.Position"), ctx.attr("Particles.UniqueID")
        dims = ti.Vector([nx, ny, nz], dt=ti.f32)

        @ti.func
        def body(i):
            k = uid[i] % (nx * ny * nz)
            idx = ti.Vector([k % nx, (k // nx) % ny, k // (nx * ny)], dt=ti.f32)
            r = ti.Vector([u[a](i) for a in ti.static(range(3))], dt=ti.f32) - 0.5
            cell = size(i) / dims
            P[i] = center(i) - 0.5 * size(i) + (idx + 0.5 + jitter(i) * r) * cell
        return Piece(body)
