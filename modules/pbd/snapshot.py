"""The solve's shared state: its inputs, the snapshot in the grid's cell order, the
stats, and the passes every solver runs around its iterations (reset, the friction and
restitution flags, the gather, the per-particle outputs, the mean overlap)."""

from ..api import FLOAT, INT, VEC3, ti
from . import laws, neighbours


class Setup:
    """What one call's build decided, read by the solvers' factories: the inputs'
    readers, the flags that choose code at compile time, and the snapshot's fields
    (place k of g.sorted; on a shared grid one snapshot of every emitter's particles,
    each gathering its own)."""

    def __init__(self, module, ctx):
        inputs = module.inputs
        self.ctx = ctx
        self.g = g = ctx.grid(inputs.grid)
        self.capped = g.max_per_cell > 0
        self.fcombine = laws.combiner(inputs.friction_combine)
        self.ecombine = laws.combiner(inputs.restitution_combine)
        self.relax, self.simulate = ctx.input("relaxation_amount"), ctx.input("simulate")
        self.upct = ctx.input("unyielding_mass_percentage")
        self.muk, self.mus, self.rest = (ctx.input(n) for n in (
            "kinetic_friction", "static_friction", "restitution"))
        self.omega, self.kstack = ctx.input("sor_omega"), ctx.input("stack_mass_scaling")
        self.capped_speed = capped_speed = inputs.max_depenetration_speed is not None
        self.sleeps = inputs.sleep_speed is not None
        self.sleep_speed = ctx.input("sleep_speed") if self.sleeps else None
        self.cap_speed = ctx.input("max_depenetration_speed") if capped_speed else None
        self.iteration, self.last = ctx.iteration, ctx.iterations - 1
        self.P, self.V, self.Prev = (ctx.attr(n) for n in (
            "Particles.Position", "Particles.Velocity", "Particles.Previous.Position"))
        self.radius, self.mass = ctx.reader("Particles.CollisionRadius"), ctx.reader("Particles.Mass")
        self.unyielding, self.dt = ctx.reader("Particles.Unyielding"), ctx.reader("Engine.DeltaTime")
        self.scap = self.snap(FLOAT) if capped_speed else None
        self.sx, self.sprev = self.snap(VEC3), self.snap(VEC3)
        self.sr, self.sm, self.su = self.snap(FLOAT), self.snap(FLOAT), self.snap(INT)
        self.smus, self.smuk = self.snap(FLOAT), self.snap(FLOAT)
        self.rebounds = module.restitution_pass()
        self.rolling = rolling = inputs.rolling
        self.W = self.inertia = self.mur = self.sw = self.sinv = self.smur = None
        if rolling:
            self.W = ctx.attr("Particles.AngularVelocity")
            self.inertia = ctx.reader("Particles.RotationalInertia")
            self.mur = ctx.input("rolling_resistance")
            self.sw, self.sinv, self.smur = self.snap(VEC3), self.snap(FLOAT), self.snap(FLOAT)
        self.se, self.sv, self.svpre = ((self.snap(FLOAT), self.snap(VEC3), self.snap(VEC3))
                                        if self.rebounds else (None, None, None))
        self.pairwise = inputs.averaging == "pair"
        # pair averaging: each particle's contact count this iteration, by global index
        self.scount = ctx.shared_scratch(INT, g.total) if self.pairwise else None
        self.per_iteration = 1.0 / ctx.iterations  # the depenetration cap is per step
        self.contacts, self.max_overlap = ctx.stat("contacts"), ctx.stat("max_overlap")
        # summed in fixed point (1e-7 cm): integer adds do not depend on thread order
        self.mean_overlap, self.overlap_sum = ctx.stat("mean_overlap"), ctx.scalar(ti.i64)
        self.any_unyielding, self.any_friction = ctx.shared_scalar(ti.i32), ctx.shared_scalar(ti.i32)
        self.any_restitution = ctx.shared_scalar(ti.i32)
        self.base = g.base
        self.every = g.total if g.shared else "particles"  # the snapshot's places to fill
        # radius, mass and unyielding are snapshotted once per step where no call of the
        # stage writes them (on a grid of its own: a shared one's emitters may differ)
        self.steady = not g.shared and not ctx.stage_writes & {
            "Particles.CollisionRadius", "Particles.Mass", "Particles.Unyielding"}

        def zeros(*names):
            return all(module.literal(n) == 0.0 for n in names)
        # the flags' pass, unless its inputs are literal zeros (on a shared grid always:
        # every emitter's blocks must line up)
        self.flags = g.shared or not zeros("static_friction", "kinetic_friction", "restitution")
        # the general contact compiled in only where friction or stack mass scaling may be
        # non-zero (on a shared grid always: another emitter's friction combines with ours):
        # it is the kernel's slowest part to compile (docs/benchmarks.md)
        general_inputs = ("static_friction", "kinetic_friction", "stack_mass_scaling")
        self.general = rolling or g.shared or not zeros(*general_inputs)
        # the fast contact, unless one of those is a literal above zero: then every
        # particle takes the general one (the flags pass finds friction; ks != 0 at run
        # time), and the fast scan would never run
        self.fast = not rolling and not any((module.literal(n) or 0.0) > 0.0
                                            for n in general_inputs)
        self.seidel = inputs.solver == "gauss_seidel"
        assert not (self.seidel and g.shared), \
            "the graph check refuses it (system_interface_problem)"
        self.lists = neighbours.Lists(self)
        self.deepest = inputs.outputs.max_overlap is not None
        self.module = module

    def snap(self, kind):
        """A snapshot field of one value a place."""
        return self.ctx.shared_scratch(kind, self.g.total)

    def outputs(self):
        """The per-particle outputs' attributes the graph asked for (None: not asked)."""
        out, ctx = self.module.inputs.outputs, self.ctx
        self.o_hit = ctx.attr(out.collided) if out.collided else None
        self.o_count = ctx.attr(out.contacts) if out.contacts else None
        self.o_worst = ctx.attr(out.max_overlap) if out.max_overlap else None


def reset(s):
    contacts, max_overlap, overlap_sum = s.contacts, s.max_overlap, s.overlap_sum
    any_unyielding, any_friction, any_restitution = s.any_unyielding, s.any_friction, \
        s.any_restitution
    steady, iteration, listed = s.steady, s.iteration, s.lists.on
    lfar, lstamp = s.lists.lfar, s.lists.lstamp

    @ti.func
    def reset(_):
        contacts[None] = 0
        max_overlap[None] = 0.0
        overlap_sum[None] = 0
        if not ti.static(steady) or iteration[None] == 0:
            any_unyielding[None] = 0
        any_friction[None] = 0
        any_restitution[None] = 0
        if ti.static(listed):
            lfar[None] = 0
            lstamp[None] += 1  # this iteration's mark (dirty needs no clearing)
    return reset


def find_flags(s):
    mus, muk, rest, any_friction, any_restitution = s.mus, s.muk, s.rest, s.any_friction, \
        s.any_restitution

    @ti.func
    def find_flags(i):  # every writer writes 1: the values are race-free
        if mus(i) > 0.0 or muk(i) > 0.0:
            any_friction[None] = 1
        if rest(i) > 0.0:
            any_restitution[None] = 1
    return find_flags


def gather(s, snapped=(), gcount=None, gworst=None):
    """ti.func(k): the snapshot at place k from its particle (the Gauss-Seidel solve's
    per-place inputs `snapped`, contact counts and deepest overlaps too)."""
    g, P, Prev, V, W = s.g, s.P, s.Prev, s.V, s.W
    sx, sprev, smus, smuk, sw, smur, sinv = s.sx, s.sprev, s.smus, s.smuk, s.sw, s.smur, s.sinv
    scap, svpre, se, sr, sm, su = s.scap, s.svpre, s.se, s.sr, s.sm, s.su
    mus, muk, mur, inertia, cap_speed, dt, rest = s.mus, s.muk, s.mur, s.inertia, s.cap_speed, \
        s.dt, s.rest
    radius, mass, unyielding = s.radius, s.mass, s.unyielding
    capped_speed, rolling, seidel, rebounds, steady = s.capped_speed, s.rolling, s.seidel, \
        s.rebounds, s.steady
    iteration, per_iteration = s.iteration, s.per_iteration
    any_friction, any_restitution, any_unyielding = s.any_friction, s.any_restitution, \
        s.any_unyielding
    deepest, listed, mark_far = s.deepest, s.lists.on, s.lists.mark_far()

    @ti.func
    def gather(k):
        j = g.own(k)
        if j >= 0:
            sx[k] = P[j]
            if ti.static(capped_speed or rolling or seidel) or any_friction[None] != 0:
                sprev[k] = Prev[j]
                smus[k], smuk[k] = mus(j), muk(j)
            if ti.static(rolling):  # spin, 1/I (0: does not turn), mu_r
                sw[k], smur[k] = W[j], mur(j)
                sinv[k] = 1.0 / inertia(j) if inertia(j) > 0.0 else 0.0
            if ti.static(capped_speed):  # the most a contact may close this iteration, cm
                scap[k] = cap_speed(j) * dt(j) * per_iteration
            if ti.static(rebounds):
                if any_restitution[None] != 0 and iteration[None] == 0:
                    svpre[k], se[k] = V[j], rest(j)  # the velocities before the stage
            if not ti.static(steady) or iteration[None] == 0:
                sr[k], sm[k], su[k] = radius(j), mass(j), ti.cast(unyielding(j), ti.i32)
                if su[k] != 0:
                    any_unyielding[None] = 1  # every writer writes 1: race-free
            if ti.static(seidel):
                for field, value in ti.static(snapped):
                    field[k] = value(j)
                gcount[k] = 0
                if ti.static(deepest):
                    gworst[k] = 0.0
            if ti.static(listed):  # has a listable particle moved far since listed?
                mark_far(j)
    return gather


def weight(s):
    """ti.func(mi, mj, ui, k, pct): w of DESIGN for a particle of mass mi (unyielding
    ui) against the one at place k (laws.mass_weight, laws.unyielding_lerp)."""
    any_unyielding, su = s.any_unyielding, s.su
    mass_weight, unyielding_lerp = laws.mass_weight, laws.unyielding_lerp

    @ti.func
    def weight(mi, mj, ui, k, pct):
        w = mass_weight(mi, mj)
        if any_unyielding[None] != 0:  # else no neighbour is: skip the reads
            w = unyielding_lerp(w, ui, su[k] != 0, pct)
        return w
    return weight


def record(s):
    """ti.func(i, count, worst): the per-particle outputs the graph asked for."""
    s.outputs()
    o_hit, o_count, o_worst, iteration, last = s.o_hit, s.o_count, s.o_worst, s.iteration, s.last
    hit, counts, deepest = o_hit is not None, o_count is not None, s.deepest

    @ti.func
    def record(i, count, worst):
        first = iteration[None] == 0
        if ti.static(hit):
            if first:
                o_hit[i] = 0
            if count > 0:
                o_hit[i] = 1
        if ti.static(counts):
            if iteration[None] == last:
                o_count[i] = count
        if ti.static(deepest):
            if first:
                o_worst[i] = 0.0
            o_worst[i] = ti.max(o_worst[i], worst[0])
    return record


def average(s):
    mean_overlap, overlap_sum, contacts = s.mean_overlap, s.overlap_sum, s.contacts

    @ti.func
    def average(_):
        mean_overlap[None] = ti.cast(overlap_sum[None], ti.f32) * 1e-7 / ti.max(
            ti.cast(contacts[None], ti.f32), 1.0)
    return average

