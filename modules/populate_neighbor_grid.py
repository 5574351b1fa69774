"""Populate Neighbor Grid: cell lists of a neighbor_grid_3d by counting sort.

Counts per cell (an atomic add, which also gives each particle its slot among its cell's),
an exclusive prefix sum (on grids of 2^17 cells or more in two levels: runs of 4096
cells summed in parallel, then offset), a scatter to start + slot, then each cell's list
sorted by particle index so that the order never depends on thread timing (the store
may be in cell order, EmitterPlan.cell_order: then that is the previous frame's cell
order). With the grid's `max_neighbors_per_cell`, only the first that many in UniqueID
order stay in a cell (a grid of one emitter sorts such cells by UniqueID; a shared one,
whose emitters are stored in UniqueID order, by index), as in Niagara; the rest are
counted as grid_overflow. A particle outside the box is in no cell and is counted as
grid_out_of_grid. One whose position, CollisionRadius or Mass is not finite (written by a
simulation stage before this one: the finite guard sees it only at the end of the frame)
is in no cell either, so no neighbour reads its infinite overlap or weight; the end of
the frame removes and counts it.

On a grid shared by emitters each emitter bins its own particles (at global index
base + i); the blocks of all of them run interleaved in one lockstep kernel (every
emitter's bins before any prefix sum, every scatter before any sort), so clearing,
the prefix sum and the sort are each done by every emitter to the same result, and
each emitter counts only its own particles left out. The passes over all cells are
the clearing and the prefix sum; the sort visits the places, not the cells (most cells
of a large grid are empty: at 1M particles the grid stage 34 -> 23 ms, docs/benchmarks.md).
"""

from .api import (
    FLOAT,
    SIMULATION_STAGE,
    VEC3,
    Block,
    Module,
    ModuleInputs,
    Piece,
    nonfinite,
    nonfinite_vec,
    ti,
)

PREFIX_TWO_LEVEL_MIN = 1 << 17  # cells from which the prefix sum runs in two levels
PREFIX_RUN = 1 << 12  # cells a run of the two-level prefix sum


class PopulateNeighborGrid(Module):
    name = "populate_neighbor_grid"
    stages = frozenset({SIMULATION_STAGE})
    summary = "build the cell lists of a neighbor_grid_3d"
    reads = {"Particles.Position": VEC3}
    optional_reads = {"Particles.CollisionRadius": FLOAT, "Particles.Mass": FLOAT}  # finite?

    class Inputs(ModuleInputs):
        grid: str
        """name of a neighbor_grid_3d in the emitter's or the system's data_interfaces"""

    def interfaces(self) -> dict[str, str]:
        return {"grid": self.inputs.grid}

    def grid_layouts(self) -> dict[str, str]:
        return {self.inputs.grid: "any"}  # cells through g.linear only

    def populates(self) -> set[str]:
        return {self.inputs.grid}

    def build(self, ctx) -> Piece:
        g = ctx.grid(self.inputs.grid)
        P = ctx.attr("Particles.Position")
        scalars = [ctx.attr(n) for n in self.optional_reads if ctx.has(n)]
        n_cells, cap, base = g.n_cells, g.max_per_cell, g.base

        @ti.func
        def clear_cells(c):
            g.count[c] = 0

        @ti.func
        def clear_particle(i):
            g.cell[base + i] = -1

        @ti.func
        def clear_counters(_):
            g.out_of_grid[None] = 0
            g.overflow[None] = 0

        @ti.func
        def bin_particle(i):
            p = P[i]
            c = g.coord(p)
            bad = nonfinite_vec(p)
            for s in ti.static(range(len(scalars))):
                bad = bad | nonfinite(scalars[s][i])
            if bad:
                pass  # the end of the frame's finite guard counts and kills it
            elif g.inside(c):
                k = g.linear(c)
                g.cell[base + i] = k
                g.slot[base + i] = ti.atomic_add(g.count[k], 1)
            else:
                ti.atomic_add(g.out_of_grid[None], 1)

        @ti.func
        def prefix_sum(_):
            g.start[0] = 0
            for c in range(n_cells):  # serial: inner loop of a one-thread block
                g.start[c + 1] = g.start[c] + g.count[c]

        # On large grids the prefix sum runs in two levels: each run of PREFIX_RUN cells
        # summed in parallel, the runs' offsets in one serial pass, then each run's
        # starts in parallel (integers: the same starts)
        runs = (n_cells + PREFIX_RUN - 1) // PREFIX_RUN
        # (on a GPU from 2 runs: one thread summing every cell is slow there, and a
        # software driver caps a thread's loop iterations at 65,535: docs/NOTES.md)
        in_two = n_cells >= PREFIX_TWO_LEVEL_MIN or (ctx.on_gpu and runs > 1)
        run_sum = ti.field(ti.i32, runs + 1) if in_two else None

        @ti.func
        def sum_run(r):
            total = 0
            for c in range(r * PREFIX_RUN, ti.min((r + 1) * PREFIX_RUN, n_cells)):
                total += g.count[c]
            run_sum[r + 1] = total

        @ti.func
        def offset_runs(_):
            run_sum[0] = 0
            for r in range(runs):  # serial: inner loop of a one-thread block (no atomic
                run_sum[r + 1] = run_sum[r + 1] + run_sum[r]  # in a loop: docs/NOTES.md)
            g.start[n_cells] = run_sum[runs]

        @ti.func
        def start_run(r):
            at = run_sum[r]
            for c in range(r * PREFIX_RUN, ti.min((r + 1) * PREFIX_RUN, n_cells)):
                g.start[c] = at
                at += g.count[c]

        @ti.func
        def scatter(i):
            k = g.cell[base + i]
            if k >= 0:
                g.sorted[g.start[k] + g.slot[base + i]] = base + i

        by_id = cap > 0 and not g.shared  # a full cell keeps its first by UniqueID
        uid = ctx.attr("Particles.UniqueID") if by_id else None

        @ti.func
        def key(v):
            k = v
            if ti.static(by_id):
                k = uid[v]
            return k

        @ti.func
        def sort_cell_at(k):
            """Sort the cell whose first place is k (a pass over the places, not over
            the cells: most cells of a large grid are empty). Places another thread is
            sorting hold particles of that same cell, which is not theirs to start."""
            if k < g.start[n_cells]:
                c = g.cell[g.sorted[k]]
                if g.start[c] == k:
                    sort_cell(c)

        @ti.func
        def sort_cell(c):
            lo, hi = g.start[c], g.start[c + 1]
            for a in range(lo + 1, hi):  # insertion sort: cells hold a handful
                v = g.sorted[a]
                kv = key(v)
                b = a
                while b > lo and key(g.sorted[b - 1]) > kv:
                    g.sorted[b] = g.sorted[b - 1]
                    b -= 1
                g.sorted[b] = v
            if ti.static(cap > 0):
                n = hi - lo
                if n > cap:
                    if ti.static(g.shared):  # each emitter counts its own left out
                        mine = 0  # (one atomic after the loop, not one in it: docs/NOTES.md)
                        for a in range(lo + cap, hi):
                            if g.own(a) >= 0:
                                mine += 1
                        ti.atomic_add(g.overflow[None], mine)
                    else:
                        ti.atomic_add(g.overflow[None], n - cap)
                    g.count[c] = cap

        @ti.func
        def start_outside(_):
            g.cursor_out[None] = g.start[n_cells]

        @ti.func
        def append_outside(i):
            # After the cells, the particles in none (outside, dead): `sorted` becomes a
            # permutation of all particles, the order grid readers visit them in. Their
            # order here may vary between runs; no result depends on it (readers compute
            # each particle from the snapshot alone).
            if g.cell[base + i] < 0:
                g.sorted[ti.atomic_add(g.cursor_out[None], 1)] = base + i

        return Piece(
            body=bin_particle,
            pre=[Block(clear_cells, n_cells), Block(clear_particle), Block(clear_counters, 1)],
            post=([Block(sum_run, runs), Block(offset_runs, 1), Block(start_run, runs)]
                  if in_two else [Block(prefix_sum, 1)])
            + [Block(scatter), Block(sort_cell_at, g.total), Block(start_outside, 1),
               Block(append_outside)],
        )
