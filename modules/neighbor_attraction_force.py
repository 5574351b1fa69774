"""Neighbor Attraction Force: pull toward the nearest particle of a grid, or toward the
centre of those near, found through a neighbor_grid_3d (Houdini's POP Attract and POP
Interact to another stream; flocking's cohesion).

For particle i at x, the neighbours are the grid's particles j (not i itself) with
d_j = |x_j - x| < radius. The target t is the nearest of them (`target` "nearest"; ties
go to the lower place in the grid, so the result does not depend on thread timing) or
their mean position ("centroid"); with d = |t - x| > 1e-4:

    F += strength * (t - x) / d * (1 - d / radius)^falloff_exponent

(a negative strength repels). `outputs` may name attributes for the nearest distance
(cm; `radius` when there is none) and the neighbour count.

The grid is the emitter's own, a shared one it populates (every populator's particles,
read as the stage runs), or, the point of this module, a system grid that *other*
emitters populate and this one does not: debris drawn to the nearest rock, a swarm
toward another population. Such a reader runs after the grid's populators each frame
(the frame order puts them first): it sees their cell lists as last populated in their
frame and their positions as they ended it, the particles removed at their end of
frame left out. The search covers ceil(radius / cell size) cells each way (the grid's
size, fixed when it compiles: `radius` is a literal, an edit recompiles).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from .api import (
    FLOAT,
    INT,
    PARTICLE_UPDATE,
    SIMULATION_STAGE,
    VEC3,
    Float,
    Lit,
    Module,
    ModuleInputs,
    Piece,
    Range,
    ti,
)
from .pbd import AttributeName

MAX_SPAN = 8  # cells each way: a radius of more cells is refused as a likely mistake


class Outputs(BaseModel):
    """Per-particle results, each written to the attribute it names."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)
    nearest_distance: AttributeName | None = None
    """float, cm: distance to the nearest neighbour within radius (radius when none)"""
    neighbors: AttributeName | None = None
    """int: neighbours within radius"""

    def kinds(self) -> dict[str, str]:
        return {n: k for n, k in ((self.nearest_distance, FLOAT), (self.neighbors, INT)) if n}


class NeighborAttractionForce(Module):
    name = "neighbor_attraction_force"
    stages = frozenset({PARTICLE_UPDATE, SIMULATION_STAGE})
    summary = "force toward the nearest particle of a grid (or their centroid), another emitter's too"
    reads = {"Particles.Position": VEC3}
    optional_reads = {"Particles.PhysicsForce": VEC3}
    writes = {"Particles.PhysicsForce": VEC3}
    reads_others_grid = True

    class Inputs(ModuleInputs):
        grid: str
        """a neighbor_grid_3d: the emitter's, or a system one (another emitter's particles)"""
        radius: Annotated[float, Field(gt=0)] = 50.0
        """neighbours closer than this count, cm (a literal: it sets the cells searched)"""
        strength: Float = Lit(100.0)
        """force magnitude, kg cm/s^2 (negative repels)"""
        falloff_exponent: Annotated[Float, Range(ge=0)] = Lit(0.0)
        """0: constant inside the radius"""
        target: Literal["nearest", "centroid"] = "nearest"
        """pull toward the nearest neighbour, or the mean position of those within radius"""
        outputs: Outputs = Outputs()
        """attributes to write per particle (nearest_distance, neighbors)"""

    def interfaces(self) -> dict[str, str]:
        return {"grid": self.inputs.grid}

    def grid_layouts(self) -> dict[str, str]:
        return {self.inputs.grid: "any"}  # cells through g.linear only

    def structure(self) -> tuple:
        return (self.inputs.radius, self.inputs.target, tuple(self.inputs.outputs.kinds()))

    def write_set(self) -> dict[str, str]:
        return {**self.writes, **self.inputs.outputs.kinds()}

    def interface_problem(self, input: str, spec) -> str | None:
        span = self._span([s / n for s, n in zip(spec.world_bbox_size, spec.num_cells)])
        if span > MAX_SPAN:
            return (f"radius {self.inputs.radius:g} cm spans {span} cells of the grid each way "
                    f"(at most {MAX_SPAN}): use fewer, larger cells or a smaller radius")
        return None

    def _span(self, cell_size) -> int:
        """Cells searched each way: the radius in the grid's smallest cell size."""
        return math.ceil(self.inputs.radius / min(cell_size) - 1e-9)

    def build(self, ctx) -> Piece:
        g = ctx.grid(self.inputs.grid)
        at = ctx.grid_position(self.inputs.grid)
        P, F = ctx.attr("Particles.Position"), ctx.attr("Particles.PhysicsForce")
        strength, falloff = ctx.input("strength"), ctx.input("falloff_exponent")
        r = float(self.inputs.radius)
        span = min(self._span(g.cell_size), MAX_SPAN)  # validated: within
        base, r2, centroid = g.base, r * r, self.inputs.target == "centroid"
        out = self.inputs.outputs
        o_near = ctx.attr(out.nearest_distance) if out.nearest_distance else None
        o_count = ctx.attr(out.neighbors) if out.neighbors else None
        near_out, count_out = o_near is not None, o_count is not None

        @ti.func
        def body(i):
            x = P[i]
            me = -1  # its own place in the grid (none: a reader of others' particles)
            if ti.static(base >= 0):
                me = base + i
            c = g.coord(x)
            best, best_j = r2, -1
            total = ti.Vector([0.0, 0.0, 0.0])
            n = 0
            for dz in range(-span, span + 1):
                for dy in range(-span, span + 1):
                    for dx in range(-span, span + 1):
                        cc = c + ti.Vector([dx, dy, dz])
                        if g.inside(cc):
                            k = g.linear(cc)
                            s = g.start[k]
                            for a in range(s, s + g.count[k]):
                                j = g.sorted[a]
                                if j >= 0 and j != me:
                                    d2 = (at(j) - x).norm_sqr()
                                    if d2 < r2:
                                        n += 1
                                        total += at(j)
                                        if d2 < best or (d2 == best and j < best_j):
                                            best, best_j = d2, j
            if n > 0:
                t = total / n
                if ti.static(not centroid):
                    t = at(best_j)
                delta = t - x
                d = delta.norm()
                if d > 1e-4:
                    F[i] += strength(i) * (delta / d) * ti.pow(ti.max(1.0 - d / r, 0.0),
                                                               falloff(i))
            if ti.static(near_out):
                o_near[i] = r
                if n > 0:
                    o_near[i] = ti.sqrt(best)
            if ti.static(count_out):
                o_count[i] = n
        return Piece(body)
