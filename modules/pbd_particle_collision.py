"""PBD Particle Collision: Niagara's position-based sphere contacts, with working friction.

One Jacobi iteration (run it `iterations` times in its simulation stage). Reads come
from a snapshot taken before the iteration, gathered in cell order so the 27-cell scan
reads memory contiguously (9 runs of 3 cells in x). For every neighbour j with
d = |xi - xj| > 1e-5 and overlap o = ri + rj - d > 1e-5:

    w = mi / (mi + mj), lerped toward 0 by unyielding_mass_percentage when only j is
        unyielding and toward 1 when only i is
    offset += (1 - w) * o * (xi - xj) / d
    friction (Macklin et al. 2014, eqs. 23-24), n = (xi - xj) / d,
    D = (xi - Prev_i) - (xj - Prev_j), Dt = D - (D.n) n:
        |Dt| < static_friction * o  -> offset -= (1 - w) Dt
        otherwise                   -> offset -= (1 - w) Dt min(kinetic_friction o / |Dt|, 1)

then, for a particle with count > 0 contacts, xi += omega * offset / (count *
relaxation_amount) and Velocity = (xi - Previous.Position) / dt; an unyielding
particle's Velocity is 0.

Stability inputs beyond Niagara, each off by default (the seed's result is unchanged):
- sor_omega: omega above, successive over-relaxation of the averaged correction
  (Macklin et al. 2014, sec. 4.2.2); 1 = off, 1..2 converges faster, above 2 diverges.
- max_depenetration_speed (cm/s): the correction this module adds to a particle over
  one step (all iterations of a substep) is capped at speed * dt, so spheres spawned
  overlapping separate at most that fast instead of exploding.
- stack_mass_scaling k: masses in w are scaled by exp(-k * height) (z up, cm; Macklin
  2014 sec. 5.1), so lower particles of a stack act heavier and the stack holds with
  few iterations. Only height differences matter: w = mi / (mi + mj exp(-k (zj - zi))).
With `simulate` false contacts are found and counted, nothing moves. Stats: contacts
(touching pairs) and max_overlap (cm), both from the stage's last iteration.
"""

from typing import Annotated

from .api import (
    BOOL,
    FLOAT,
    INT,
    SIMULATION_STAGE,
    VEC3,
    Block,
    Bool,
    Float,
    Lit,
    Module,
    ModuleInputs,
    Piece,
    Range,
    Stat,
    ti,
)


class PbdParticleCollision(Module):
    name = "pbd_particle_collision"
    stages = frozenset({SIMULATION_STAGE})
    summary = "position-based sphere-sphere contacts through a neighbour grid"
    reads = {"Particles.Position": VEC3, "Particles.Previous.Position": VEC3,
             "Particles.CollisionRadius": FLOAT}
    optional_reads = {"Particles.Mass": FLOAT, "Particles.Unyielding": BOOL}
    writes = {"Particles.Position": VEC3, "Particles.Velocity": VEC3}
    stats = {"contacts": Stat(INT, "sum", "particle-neighbour constraints in the last iteration "
                              "(a touching pair counts twice)"),
             "max_overlap": Stat(FLOAT, "max", "deepest overlap in the last iteration, cm")}

    class Inputs(ModuleInputs):
        grid: str
        """name of a populated neighbor_grid_3d"""
        relaxation_amount: Annotated[Float, Range(gt=0)] = Lit(1.0)
        """divides the averaged correction (>1: softer)"""
        simulate: Bool = Lit(True)
        """false: detect and count contacts only"""
        unyielding_mass_percentage: Annotated[Float, Range(ge=0, le=1)] = Lit(1.0)
        """how far an unyielding neighbour acts as infinite mass (0..1)"""
        kinetic_friction: Annotated[Float, Range(ge=0)] = Lit(0.0)
        """Coulomb kinetic coefficient"""
        static_friction: Annotated[Float, Range(ge=0)] = Lit(0.0)
        """Coulomb static coefficient"""
        sor_omega: Annotated[Float, Range(gt=0, le=2)] = Lit(1.0)
        """over-relaxation of the averaged correction (1: off)"""
        max_depenetration_speed: Annotated[Float, Range(ge=0)] | None = None
        """cm/s; caps the correction per step (none: no cap)"""
        stack_mass_scaling: Annotated[Float, Range(ge=0)] = Lit(0.0)
        """k in exp(-k * height), 1/cm (0: off)"""

    def interfaces(self) -> dict[str, str]:
        return {"grid": self.inputs.grid}

    def build(self, ctx) -> Piece:
        g = ctx.grid(self.inputs.grid)
        nx, ny, nz = g.dims
        capped = g.max_per_cell > 0
        relax, simulate = ctx.input("relaxation_amount"), ctx.input("simulate")
        upct = ctx.input("unyielding_mass_percentage")
        muk, mus = ctx.input("kinetic_friction"), ctx.input("static_friction")
        omega, kstack = ctx.input("sor_omega"), ctx.input("stack_mass_scaling")
        capped_speed = self.inputs.max_depenetration_speed is not None
        cap_speed = ctx.input("max_depenetration_speed") if capped_speed else None
        acc = ctx.scratch(VEC3) if capped_speed else None
        iteration = ctx.iteration
        P, V, Prev = (ctx.attr(n) for n in ("Particles.Position", "Particles.Velocity",
                                             "Particles.Previous.Position"))
        radius, mass = ctx.reader("Particles.CollisionRadius"), ctx.reader("Particles.Mass")
        unyielding, dt = ctx.reader("Particles.Unyielding"), ctx.reader("Engine.DeltaTime")
        sx, sprev = ctx.scratch(VEC3), ctx.scratch(VEC3)
        sr, sm, su = ctx.scratch(FLOAT), ctx.scratch(FLOAT), ctx.scratch(INT)
        contacts, max_overlap = ctx.stat("contacts"), ctx.stat("max_overlap")
        any_unyielding, any_friction = ctx.scalar(ti.i32), ctx.scalar(ti.i32)

        @ti.func
        def reset(_):
            contacts[None] = 0
            max_overlap[None] = 0.0
            any_unyielding[None] = 0
            any_friction[None] = 0

        @ti.func
        def find_friction(i):
            if mus(i) > 0.0 or muk(i) > 0.0:
                any_friction[None] = 1  # every writer writes 1: the value is race-free

        @ti.func
        def gather(k):
            if k < g.start[g.n_cells]:
                j = g.sorted[k]
                sx[k] = P[j]
                if any_friction[None] != 0:  # only friction reads where neighbours came from
                    sprev[k] = Prev[j]
                sr[k], sm[k], su[k] = radius(j), mass(j), ti.cast(unyielding(j), ti.i32)
                if su[k] != 0:
                    any_unyielding[None] = 1  # every writer writes 1: the value is race-free

        def make_contact(general: bool):
            """One neighbour's contribution. `general` compiles friction and stack mass
            scaling in; the fast copy, used while both are 0, leaves them out (the result
            is the same: with them 0 they change nothing)."""

            @ti.func
            def contact(xi, di, ri, mi, ui, k, pct, s_mu, k_mu, ks, offset, count, worst):
                xj = sx[k]
                delta = xi - xj
                d = delta.norm()
                o = ri + sr[k] - d
                if d > 1e-5 and o > 1e-5:
                    mj = sm[k]
                    if ti.static(general):
                        if ks != 0.0:
                            mj *= ti.exp(-ks * (xj[2] - xi[2]))
                    w = mi / (mi + mj)
                    if any_unyielding[None] != 0:  # else no neighbour is: skip the reads
                        uj = su[k] != 0
                        if uj and not ui:
                            w += (0.0 - w) * pct
                        elif ui and not uj:
                            w += (1.0 - w) * pct
                    n = delta / d
                    offset += (1.0 - w) * o * n
                    if ti.static(general):
                        rel = di - (xj - sprev[k])
                        dt_ = rel - rel.dot(n) * n
                        lt = dt_.norm()
                        if lt > 0.0:
                            if lt < s_mu * o:
                                offset -= (1.0 - w) * dt_
                            else:
                                offset -= (1.0 - w) * dt_ * ti.min(k_mu * o / lt, 1.0)
                    count += 1
                    worst = ti.max(worst, o)
                return offset, count, worst
            return contact

        def make_scan(contact):
            """Sum `contact` over the 27 cells around cell coordinates cc."""

            @ti.func
            def scan(cc, xi, di, ri, mi, ui, pct, s_mu, k_mu, ks):
                offset = ti.Vector([0.0, 0.0, 0.0])
                count = 0
                worst = 0.0
                x0, x1 = ti.max(cc[0] - 1, 0), ti.min(cc[0] + 1, nx - 1)
                for dz in ti.static(range(-1, 2)):
                    for dy in ti.static(range(-1, 2)):
                        z, y = cc[2] + dz, cc[1] + dy
                        if 0 <= z and z < nz and 0 <= y and y < ny:
                            row = (z * ny + y) * nx
                            if ti.static(capped):
                                for x in range(x0, x1 + 1):
                                    s = g.start[row + x]
                                    for k in range(s, s + g.count[row + x]):
                                        offset, count, worst = contact(
                                            xi, di, ri, mi, ui, k, pct, s_mu, k_mu, ks,
                                            offset, count, worst)
                            else:
                                for k in range(g.start[row + x0], g.start[row + x1 + 1]):
                                    offset, count, worst = contact(
                                        xi, di, ri, mi, ui, k, pct, s_mu, k_mu, ks,
                                        offset, count, worst)
                return offset, count, worst
            return scan

        scan_general, scan_fast = make_scan(make_contact(True)), make_scan(make_contact(False))

        @ti.func
        def solve(i):
            if ti.static(capped_speed):
                if iteration[None] == 0:
                    acc[i] = ti.Vector([0.0, 0.0, 0.0])
            c = g.cell[i]
            if c >= 0:
                xi, previ = P[i], Prev[i]
                ri, mi, ui = radius(i), mass(i), unyielding(i) != 0
                pct, s_mu, k_mu, ks = upct(i), mus(i), muk(i), kstack(i)
                di = xi - previ
                cc = g.unlinear(c)
                offset = ti.Vector([0.0, 0.0, 0.0])
                count = 0
                worst = 0.0
                if s_mu > 0.0 or k_mu > 0.0 or ks != 0.0:
                    offset, count, worst = scan_general(cc, xi, di, ri, mi, ui, pct, s_mu,
                                                        k_mu, ks)
                else:
                    offset, count, worst = scan_fast(cc, xi, di, ri, mi, ui, pct, s_mu,
                                                     k_mu, ks)
                if count > 0:
                    ti.atomic_add(contacts[None], count)
                    ti.atomic_max(max_overlap[None], worst)
                    if simulate(i):
                        step = omega(i) * offset / (count * relax(i))
                        if ti.static(capped_speed):
                            total = acc[i] + step
                            limit = cap_speed(i) * dt(i)
                            length = total.norm()
                            if length > limit:
                                total *= limit / length
                            step = total - acc[i]
                            acc[i] = total
                        xi += step
                        P[i] = xi
                        V[i] = (xi - previ) / dt(i)
                if ui and simulate(i):
                    V[i] = ti.Vector([0.0, 0.0, 0.0])

        return Piece(body=solve, pre=[Block(reset, 1), Block(find_friction), Block(gather)], order=g.sorted)
