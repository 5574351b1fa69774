"""Where a particle's neighbours come from: the 27-cell scan of the grid (a run-time loop
over its 9 rows of 3 cells, or the rows unrolled), and the neighbour (Verlet) lists that
the Jacobi solve's later iterations read instead.

Lists change no result. Where the stage runs more than one iteration, no call of it
writes the radii, masses or unyielding flags and the grid is the emitter's own, a
step's first iteration lists for each particle the places of its 27-cell scan within
ri + rj + skin, in scan order (LIST_SLOTS - 1 at most; more: it scans), and the later
iterations read that list instead of the 27 cells. A particle that has moved half the
skin since it was listed, and every particle in the 27 cells around it, scan again in
that iteration (more than 1/LIST_FAR_REBUILD of them: all are listed again). A pair left
out is then still apart (each moved less than half the skin), and the sums are the
scan's in its order: bitwise the scan's frame. The skin starts at a quarter of the
grid's smallest cell side and adapts per step (x1.5 after a step in which more than
1/LIST_FAR_GROW moved far, x0.7 after one in which none moved a quarter of it), within
4-50% of the cell. Costs and measurements: docs/benchmarks.md.
"""

from ..api import INT, VEC3, ti

UNROLL_MIN_PARTICLES = 8192  # a grid's particles from which the fast scan is unrolled
LIST_SLOTS = 32  # a particle's list: 31 places and a slot to overflow into (more: it scans)
LIST_SLOTS_LARGE = 16  # from LIST_LARGE particles: 15 places (the lists' memory traffic)
LIST_LARGE = 1 << 18  # particles from which lists are LIST_SLOTS_LARGE long (32 MB of lists)
LIST_MAX_ENTRIES = 1 << 26  # lists for emitters of up to 4M particles (256 MB of them)
LIST_MARGIN = 0.999  # lists kept while twice the farthest move is under 0.999 x the skin
LIST_SKIN_MOST = 0.5  # the skin at most half the grid's smallest cell side
LIST_FAR_REBUILD = 16  # listed again when more than 1/16 of the particles moved far
LIST_FAR_GROW = 256  # the next step's skin grows where more than 1/256 did


def unrolled_scan(g, ctx) -> bool:
    """Are the fast scan's 9 rows unrolled for grid `g`? Only for grids of at least
    UNROLL_MIN_PARTICLES: unrolled, the kernel compiles several times slower for a frame
    a few per cent faster, which repays the compile only over long runs of large scenes;
    the same bits either way. Counted by the graph's capacity (a shared grid has no
    headroom: its places), so that a live preview, whose headroom stores a small emitter
    in 16,384 places, compiles the scan its run does."""
    return (g.total if g.shared else ctx.graph_capacity) >= UNROLL_MIN_PARTICLES


class Lists:
    """The neighbour lists' fields and decisions for one call (`on` false: no lists).
    nlist: each particle's places in slots i * slots ..; n_listed how many (-1: more than
    fit, or not listed: it scans); xb where it was listed; dirty the cells around a far
    mover (marked with this iteration's lstamp)."""

    def __init__(self, s):
        ctx, g = s.ctx, s.g
        self.g, self.base, self.iteration = g, s.base, s.iteration
        self.slots = LIST_SLOTS if ctx.capacity < LIST_LARGE else LIST_SLOTS_LARGE
        self.on = (not s.seidel and ctx.iterations > 1 and s.steady
                   and ctx.capacity * self.slots <= LIST_MAX_ENTRIES)
        self.nlist = self.n_listed = self.xb = self.dirty = None
        self.lbuild = self.lseen = self.lstamp = self.lfar = self.lquarter = self.lgrow = None
        self.lskin = None
        self.skin_most = LIST_SKIN_MOST * min(g.cell_size)  # cm: the skin's range
        if self.on:
            self.nlist = ti.field(ti.i32, ctx.capacity * self.slots)
            self.n_listed, self.xb = ctx.scratch(INT), ctx.scratch(VEC3)
            self.dirty = ti.field(ti.i32, g.n_cells)
            self.lbuild, self.lseen, self.lstamp, self.lfar, self.lquarter, self.lgrow = (
                ctx.scalar(ti.i32) for _ in range(6))
            self.lskin = ctx.scalar(ti.f32)
        self.P = s.P

    def mark_far(self):
        """ti.func(j), in the gather: has particle j moved far since it was listed? A far
        mover and the particles of the 27 cells around it (those that can touch it) scan
        this iteration."""
        g, base, iteration, P = self.g, self.base, self.iteration, self.P
        xb, lskin, lfar, dirty, lstamp, lquarter = self.xb, self.lskin, self.lfar, self.dirty, \
            self.lstamp, self.lquarter

        @ti.func
        def mark_far(j):
            if iteration[None] == 0:
                xb[j] = P[j]
            elif g.cell[base + j] >= 0:
                moved = (P[j] - xb[j]).norm()
                if moved >= 0.5 * LIST_MARGIN * lskin[None]:
                    ti.atomic_add(lfar[None], 1)
                    cc = g.unlinear(g.cell[base + j])
                    for n in range(27):
                        c = cc + ti.Vector([n % 3 - 1, (n // 3) % 3 - 1, n // 9 - 1])
                        if g.inside(c):
                            dirty[g.linear(c)] = lstamp[None]
                if moved >= 0.25 * lskin[None]:
                    lquarter[None] = 1  # every writer writes 1: race-free
        return mark_far

    def decide(self):
        """ti.func(_), once an iteration after the gather: list at a step's first
        iteration, and again where many particles moved far; the skin adapts per step."""
        g, iteration, skin_most = self.g, self.iteration, self.skin_most
        lskin, lseen, lbuild, lgrow, lquarter, lfar = self.lskin, self.lseen, self.lbuild, \
            self.lgrow, self.lquarter, self.lfar

        @ti.func
        def decide(_):
            if iteration[None] == 0:
                skin = 0.5 * skin_most
                if lseen[None] != 0:
                    skin = lskin[None]
                    if lgrow[None] != 0:
                        skin = ti.min(1.5 * skin, skin_most)
                    elif lquarter[None] == 0:
                        skin = ti.max(0.7 * skin, 0.08 * skin_most)
                lskin[None], lseen[None], lbuild[None] = skin, 1, 1
                lgrow[None], lquarter[None] = 0, 0
            else:
                placed = g.start[g.n_cells]  # the particles in cells
                lbuild[None] = 0
                if lfar[None] * LIST_FAR_REBUILD > placed:  # many scan: list them again
                    lbuild[None] = 1
                if lfar[None] * LIST_FAR_GROW > placed:
                    lgrow[None] = 1
        return decide

    def readers(self):
        """(reads_list, list_place, close_list): the ti.funcs a neighbour sum uses to read,
        write and close a particle's list."""
        g, base, slots = self.g, self.base, self.slots
        n_listed, dirty, lstamp, nlist, xb = self.n_listed, self.dirty, self.lstamp, \
            self.nlist, self.xb

        @ti.func
        def reads_list(i, building):
            """Does particle i read its list this iteration (one listed, not a listing
            iteration, not beside a far mover)?"""
            return building == 0 and n_listed[i] >= 0 and \
                dirty[g.cell[base + i]] != lstamp[None]

        @ti.func
        def list_place(at, listed_n, k, o, skin):
            """A listing scan's candidate k (overlap o): written always, kept (the count
            advanced) where within ri + rj + skin; branch-free (docs/benchmarks.md)."""
            nlist[at + ti.min(listed_n, slots - 1)] = k
            return listed_n + ti.select(o > -skin, 1, 0)

        @ti.func
        def close_list(i, xi, listed_n):
            """Particle i was listed at xi with listed_n places (more than fit: it scans)."""
            xb[i] = xi
            n_listed[i] = listed_n if listed_n < slots else -1
        return reads_list, list_place, close_list


def make_scan(setup, contact, unrolled, builds=False):
    """Sum `contact` (the fast one) over the 27 cells around cell coordinates cc, row by
    row (9 rows of 3 cells in x). `unrolled`: the 9 rows as 9 copies of the code (large
    grids: unrolled_scan). `builds`: where `building` is set at run time, the places
    within ri + rj + skin are listed at nlist[at ..] in scan order, as many as there are
    (the count returned)."""
    g, capped = setup.g, setup.capped
    nx, ny, nz = g.dims
    _, list_place, _ = setup.lists.readers()

    @ti.func
    def visit(k, xi, di, ri, mi, ui, pct, s_mu, k_mu, ks, cap, ci, roll, offset, shift,
              spin, count, worst, at, building, skin, listed_n):
        offset, shift, spin, count, worst, o = contact(
            xi, di, ri, mi, ui, k, pct, s_mu, k_mu, ks, cap, ci, roll, offset, shift,
            spin, count, worst)
        if ti.static(builds):
            if building != 0:
                listed_n = list_place(at, listed_n, k, o, skin)
        return offset, shift, spin, count, worst, listed_n

    @ti.func
    def row_sum(n, cc, x0, x1, xi, di, ri, mi, ui, pct, s_mu, k_mu, ks, cap, ci, roll,
                offset, shift, spin, count, worst, at, building, skin, listed_n):
        """Row n (0..8) of the 9 rows of 3 cells around cc, added to the sums."""
        z, y = cc[2] + n // 3 - 1, cc[1] + n % 3 - 1
        if 0 <= z and z < nz and 0 <= y and y < ny:
            row = (z * ny + y) * nx
            if ti.static(capped):
                for x in range(x0, x1 + 1):
                    s = g.start[row + x]
                    for k in range(s, s + g.count[row + x]):
                        offset, shift, spin, count, worst, listed_n = visit(
                            k, xi, di, ri, mi, ui, pct, s_mu, k_mu, ks, cap, ci, roll,
                            offset, shift, spin, count, worst, at, building, skin,
                            listed_n)
            else:
                for k in range(g.start[row + x0], g.start[row + x1 + 1]):
                    offset, shift, spin, count, worst, listed_n = visit(
                        k, xi, di, ri, mi, ui, pct, s_mu, k_mu, ks, cap, ci, roll,
                        offset, shift, spin, count, worst, at, building, skin, listed_n)
        return offset, shift, spin, count, worst, listed_n

    @ti.func
    def scan(cc, xi, di, ri, mi, ui, pct, s_mu, k_mu, ks, cap, ci, roll, at, building,
             skin):
        offset = ti.Vector([0.0, 0.0, 0.0])
        shift = ti.Vector([0.0, 0.0, 0.0])
        spin = ti.Vector([0.0, 0.0, 0.0])
        count, listed_n = 0, 0
        worst = ti.Vector([0.0, 0.0])
        x0, x1 = ti.max(cc[0] - 1, 0), ti.min(cc[0] + 1, nx - 1)
        if ti.static(unrolled):
            for n in ti.static(range(9)):
                offset, shift, spin, count, worst, listed_n = row_sum(
                    n, cc, x0, x1, xi, di, ri, mi, ui, pct, s_mu, k_mu, ks, cap, ci, roll,
                    offset, shift, spin, count, worst, at, building, skin, listed_n)
        else:
            for n in range(9):
                offset, shift, spin, count, worst, listed_n = row_sum(
                    n, cc, x0, x1, xi, di, ri, mi, ui, pct, s_mu, k_mu, ks, cap, ci, roll,
                    offset, shift, spin, count, worst, at, building, skin, listed_n)
        return offset, shift, spin, count, worst, listed_n
    return scan


def make_list_sum(s, contact):
    """ti.func: the fast contact over the places listed at nlist[at ..] (the scan's order)."""
    nlist = s.lists.nlist

    @ti.func
    def list_sum(at, n_listed, xi, di, ri, mi, ui, pct, s_mu, k_mu, ks, cap, ci, roll):
        offset = ti.Vector([0.0, 0.0, 0.0])
        shift = ti.Vector([0.0, 0.0, 0.0])
        spin = ti.Vector([0.0, 0.0, 0.0])
        count = 0
        worst = ti.Vector([0.0, 0.0])
        for q in range(at, at + n_listed):
            offset, shift, spin, count, worst, _ = contact(
                xi, di, ri, mi, ui, nlist[q], pct, s_mu, k_mu, ks, cap, ci, roll, offset,
                shift, spin, count, worst)
        return offset, shift, spin, count, worst
    return list_sum


def make_segment_sum(s, contact):
    """ti.func: the general contact's sums for particle i, over its list or the 27-cell
    scan (listing it where this iteration lists), with one copy of the contact code: the
    list's places and the scan's runs are segments of one loop (a segment a listed place,
    a row of 3 cells, or a cell of a capped grid), so both read the neighbours through
    the same instructions and their sums agree bitwise (fast-math would round two copies
    apart: docs/NOTES.md)."""
    g, capped, L = s.g, s.capped, s.lists
    nx, ny, nz = g.dims
    listed, slots, n_listed, lbuild, lskin, nlist = L.on, L.slots, L.n_listed, L.lbuild, \
        L.lskin, L.nlist
    reads_list, list_place, close_list = L.readers()

    @ti.func
    def segment_sum(i, cc, xi, di, ri, mi, ui, pct, s_mu, k_mu, ks, cap, ci, roll):
        offset = ti.Vector([0.0, 0.0, 0.0])
        shift = ti.Vector([0.0, 0.0, 0.0])
        spin = ti.Vector([0.0, 0.0, 0.0])
        count, listed_n = 0, 0
        worst = ti.Vector([0.0, 0.0])
        at, building, from_list, skin = i * slots, 0, 0, 0.0
        segments = 9
        if ti.static(capped):
            segments = 27
        if ti.static(listed):
            building, skin = lbuild[None], lskin[None]
            if reads_list(i, building):
                from_list, segments = 1, n_listed[i]
        x0, x1 = ti.max(cc[0] - 1, 0), ti.min(cc[0] + 1, nx - 1)
        for seg in range(segments):
            lo, hi = at + seg, at + seg + 1  # listed: nlist[lo] is the place
            if from_list == 0:
                lo, hi = 0, 0
                n = seg
                if ti.static(capped):
                    n = seg // 3
                z, y = cc[2] + n // 3 - 1, cc[1] + n % 3 - 1
                if 0 <= z and z < nz and 0 <= y and y < ny:
                    row = (z * ny + y) * nx
                    if ti.static(capped):
                        x = cc[0] + seg % 3 - 1
                        if 0 <= x and x < nx:
                            lo = g.start[row + x]
                            hi = lo + g.count[row + x]
                    else:
                        lo, hi = g.start[row + x0], g.start[row + x1 + 1]
            for q in range(lo, hi):
                k = q
                if ti.static(listed):
                    if from_list != 0:
                        k = nlist[q]
                o = 0.0
                offset, shift, spin, count, worst, o = contact(
                    xi, di, ri, mi, ui, k, pct, s_mu, k_mu, ks, cap, ci, roll, offset,
                    shift, spin, count, worst)
                if ti.static(listed):
                    if building != 0:
                        listed_n = list_place(at, listed_n, k, o, skin)
        if ti.static(listed):
            if building != 0:
                close_list(i, xi, listed_n)
        return offset, shift, spin, count, worst
    return segment_sum


def make_fast_sum(s, contact):
    """ti.func: the fast contact's sums for particle i: over its list where it has one, by
    the 27-cell scan where not (and listing it where this iteration lists)."""
    L = s.lists
    listed, slots, lbuild, n_listed, lskin = L.on, L.slots, L.lbuild, L.n_listed, L.lskin
    reads_list, _, close_list = L.readers()
    list_sum = make_list_sum(s, contact)
    scan_fast = make_scan(s, contact, unrolled_scan(s.g, s.ctx), builds=listed)

    @ti.func
    def fast_sum(i, cc, xi, di, ri, mi, ui, pct, s_mu, k_mu, ks, cap, ci, roll):
        offset, shift, spin, count, worst = (ti.Vector([0.0, 0.0, 0.0]),
                                             ti.Vector([0.0, 0.0, 0.0]),
                                             ti.Vector([0.0, 0.0, 0.0]), 0,
                                             ti.Vector([0.0, 0.0]))
        args = (cc, xi, di, ri, mi, ui, pct, s_mu, k_mu, ks, cap, ci, roll)
        if ti.static(listed):  # one call of each: every call is a copy of the code
            at, building = i * slots, lbuild[None]
            if reads_list(i, building):
                offset, shift, spin, count, worst = list_sum(
                    at, n_listed[i], xi, di, ri, mi, ui, pct, s_mu, k_mu, ks, cap, ci, roll)
            else:
                n = 0
                offset, shift, spin, count, worst, n = scan_fast(*args, at, building,
                                                                 lskin[None])
                if building != 0:
                    close_list(i, xi, n)
        else:
            offset, shift, spin, count, worst, _ = scan_fast(*args, 0, 0, 0.0)
        return offset, shift, spin, count, worst
    return fast_sum


def around(setup, visit):
    """A ti.func(k, cc, dv, c): `visit(k, q, dv, c)` for every place q in the 27 cells
    around cell coordinates cc (9 rows of 3 cells, as the scan), summing a vector and a
    count — the passes outside the solve's scan."""
    g = setup.g
    nx, ny, nz = g.dims

    @ti.func
    def walk(k, cc, dv, c):
        x0, x1 = ti.max(cc[0] - 1, 0), ti.min(cc[0] + 1, nx - 1)
        for row9 in range(9):
            z, y = cc[2] + row9 // 3 - 1, cc[1] + row9 % 3 - 1
            if 0 <= z and z < nz and 0 <= y and y < ny:
                for x in range(x0, x1 + 1):
                    cell = g.linear(ti.Vector([x, y, z]))
                    s = g.start[cell]
                    for q in range(s, s + g.count[cell]):
                        dv, c = visit(k, q, dv, c)
        return dv, c
    return walk
