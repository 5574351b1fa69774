"""PBD Particle Collision: Niagara's position-based sphere contacts, with working friction.

One Jacobi iteration (run it `iterations` times in its simulation stage). Reads come
from a snapshot taken before the iteration, gathered in cell order so the 27-cell scan
reads memory contiguously (9 runs of 3 cells in x); radii, masses and unyielding flags,
where no call of the stage writes them (ctx.stage_writes) and the grid is the emitter's
own, are gathered at the step's first iteration only. For every neighbour j with
d = |xi - xj| > 1e-5 and overlap o = ri + rj - d > 1e-5:

    w = mi / (mi + mj), lerped toward 0 by unyielding_mass_percentage when only j is
        unyielding and toward 1 when only i is
    offset += (1 - w) * o * (xi - xj) / d
    friction (Macklin et al. 2014, eqs. 23-24), n = (xi - xj) / d,
    D = (xi - Prev_i) - (xj - Prev_j), Dt = D - (D.n) n:
        |Dt| < mu_s * o  -> offset -= (1 - w) Dt
        otherwise        -> offset -= (1 - w) Dt min(mu_k o / |Dt|, 1)

then, for a particle with count > 0 contacts, xi += omega * offset / (count *
relaxation_amount) and Velocity = (xi - Previous.Position) / dt; an unyielding
particle with a contact this iteration gets Velocity 0 (the seed's ConstraintCount > 0
&& IsMobile: an isolated one keeps moving under its forces).

Neighbour lists (they change no result): where the stage runs more than one iteration,
no call of it writes the radii, masses or unyielding flags and the grid is the emitter's
own, a step's first iteration lists for each particle the places of its 27-cell scan within
ri + rj + skin, in scan order (31 at most, 15 from 2^18 particles; more: it scans), and
the later iterations read
that list instead of the 27 cells. A particle that has moved half the skin since it was
listed, and every particle in the 27 cells around it, scan again in that iteration (more
than 1/16 of them: all are listed again). A pair left out is then still apart (each moved
less than half the skin), and the sums are the scan's in its order: bitwise the scan's
frame. The skin starts at a quarter of the grid's smallest cell side and adapts per step
(x1.5 after a step in which more than 1/256 moved far, x0.7 after one in which none moved
a quarter of it), within 4-50% of the cell. The fast contact (friction and stack mass
scaling 0, not rolling) and the general one list alike; the general one reads its list
and its scan through one copy of its code (fast-math would round two copies apart:
docs/NOTES.md). Cost: 144 bytes a particle (80 from 2^18) and 4 a cell; emitters over
4M particles do not list (docs/benchmarks.md: the 4 iterations of the 1M frame 30%
faster; granular scenes with friction 3-8%; 31 places instead of 15: the dense 10k
frame 6.0 -> 3.3 ms, 100k -3%, 1M +4%, whose lists' traffic then outweighs them).

The fast contact without the depenetration cap and with particle averaging (the seed's)
adds its test's outcome by selects instead of a branch: the same sums, bitwise (a test
holds it); 10k frames 7-9% faster until the ball is dense (then the same), 100k and 1M
within the noise.

A contact has one coefficient for both of its spheres, so it conserves momentum: mu_s,
mu_k (and e below) combine the two particles' inputs by `friction_combine`
(`restitution_combine`) — "average" (default), "min", "multiply" or "max", as
Unreal's physical materials.

Inputs beyond Niagara, each off by default (the seed's result is unchanged):
- sor_omega: omega above, successive over-relaxation of the averaged correction
  (Macklin et al. 2014, sec. 4.2.2); 1 = off, 1..2 converges faster, above 2 diverges.
- max_depenetration_speed (cm/s): of the overlap a contact had before this step (from
  Previous.Position) at most speed * dt / iterations per iteration (the smaller cap of
  the pair) turns into velocity; the rest is resolved in position too, moving
  Previous.Position along (a shift, as stack mass scaling's), so spheres spawned
  overlapping come apart without flying apart, as PhysX's maxDepenetrationVelocity;
  overlap made by this step's motion is resolved in full, with its velocity. Both
  spheres of a pair see the same cap: momentum is kept. (Capping the position
  correction itself, as before, let stacks sink into themselves: a sphere between two
  neighbours got equal and opposite capped pushes, so gravity's new overlap, halved by
  the floor, accumulated until spheres coincided.)
- stack_mass_scaling k: the correction is split as if masses were scaled by
  exp(-k * height) (z up, cm; Macklin 2014 sec. 5.1), so lower particles of a stack act
  heavier and the stack holds with few iterations: w' = mi / (mi + mj exp(-k (zj - zi))).
  Only the true-mass share (w) makes velocity; the rest, (w - w') o n, moves Position
  and Previous.Position together (a pre-stabilisation shift, Macklin 2014 sec. 5.2), so
  the scaling adds no momentum.
- sleep_speed (cm/s): after the last iteration, a particle with a contact that moved
  less than sleep_speed * dt this step is put back where the step began, at rest and
  without spin (Macklin et al. 2014, "particle sleeping"): the residual motion of an
  unconverged Jacobi solve no longer keeps a settled bed creeping; a grain that flows
  moves faster and is not touched. It takes momentum out where it acts: off by default.
- restitution e: after the last iteration a velocity pass (Mueller et al. 2020,
  "Detailed Rigid Body Simulation with Extended Position Based Dynamics", sec. 3.5) sets
  the relative normal velocity of each pair the solve left touching (closer than 1.001
  (ri + rj)) to -e times its value before the stage, when the pair was approaching:
  dv = (target - vn) (1 - w) n, averaged over those pairs. A literal 0: no velocity pass
  is compiled (Niagara's behaviour: the contact is resolved in position only; editing it
  to a value recompiles).
- averaging "pair" (default "particle", the seed's): each contact's correction (its
  friction, shifts and spin included) is divided by max(count_i, count_j), the larger
  contact count of its two particles (from a counting pass over the snapshot before the
  solve), and a particle adds the sum over relaxation_amount. Both spheres of a contact
  then get the same impulse, so a dense bed keeps its linear momentum (with "particle"
  each divides by its own count: a pair of different counts moves the bed's centre of
  mass). It converges more slowly (each contact's weight is at most its particle's) and
  the counting pass costs about as much as the scan. The restitution pass keeps its own
  per-particle averaging.
- rolling (off: Niagara's spheres do not turn): friction acts on the slip of the
  contact points, D = Dt - dt (ri wi + rj wj) x n (w: Particles.AngularVelocity, rad/s),
  and its correction p (kg cm) is shared between the positions and the spins: with
  A = 1/mi + 1/mj and W = A + ri^2/Ii + rj^2/Ij (I: RotationalInertia; 0 does not turn),
  p = -D / W sticks when |D| / W < mu_s o / A, else |p| = min(mu_k o / A, |D| / W);
  offset += (1 - w) A p (= p / mi), wi += -ri n x p / (Ii dt) (the levers are the radii,
  as in DEM: angular momentum is kept to first order in the overlap). Without spins
  (I = 0 everywhere) this is the friction above. rolling_resistance mu_r (combined as
  friction) is the torque mu_r r* N (r* = ri rj / (ri + rj), N = o / (A dt)) against
  the pair's relative rotation wi - wj (rolling and twisting alike), stopping it at most:
  it lets piles of turning spheres stand at sand-like angles. An unyielding sphere
  turns as little as it moves (its 1/I scaled like its share of the correction).
  Updated per iteration like the positions (Jacobi, averaged over contacts).
- solver "gauss_seidel" (default "jacobi", the above): each contact is resolved once per
  iteration, whole, on both spheres, from their current positions: xi += f (1 - w) o n,
  xj -= f w o n, friction's correction t as -f (1 - w) t on i and +f w t on j, rolling's
  impulse p as +p / mi and -p / mj with both spins turned (the formulas above, with
  the pair's mean unyielding percentage), the cap's rest and stack scaling's excess
  moving x and Previous.Position of both; f is the mean of the two spheres' omega /
  relaxation_amount (0 for a sphere that does not simulate). The grid's cells are swept
  in slabs of one x, each column of cells (y) from the bottom up, a particle with the
  later ones of its cell and 13 cells around it (a half shell: the cell above, and at
  z - 1 .. z + 1 the cells (x + 1, y), (x, y + 1), (x + 1, y + 1), (x + 1, y - 1)):
  the even slabs in parallel, then the odd ones (a slab writes itself and the next), so
  the result does not depend on the thread count. Nothing is averaged and a stack's
  correction climbs its whole column in one sweep: a deep bed converges as the Jacobi
  solve's at ~3/8 of the substeps (24 against 64, docs/physics.md), and every contact
  keeps its pair's momentum. It takes the emitter's own grid (a system one is refused:
  its contacts write both spheres) and not averaging "pair". The grid is then stored
  z fastest (columns, `grid_layouts`, where every other call on it allows): the half
  shell is 5 runs of places (the later ones of its cell with the cell above's, then
  z - 1 .. z + 1 of each of the 4 columns), the same contacts in the same order as 14
  cells of a grid in rows, bitwise; a frame 0.70x the rows' (the a ~ 2 column collapse,
  2026-12-24). Its iteration then costs about a Jacobi one (the a ~ 1 column, 16 x 4:
  28.7 ms against 28.7); the neighbour lists are the Jacobi solve's only.
On a grid shared by emitters (a system-level data interface) the snapshot holds every
emitter's particles, each emitter gathering its own, and each particle collides with
all of them by the formulas above: iteration k of every emitter reads the same
snapshot, so the result is the one-emitter result of the union of their particles
(emitters one after another), bitwise. The calls on one shared grid must agree on
whether restitution and the depenetration cap are compiled in and on the combine modes.
With `simulate` false contacts are found and counted, nothing moves. `outputs` names
attributes for per-particle results (the seed's CollidesOut and NumberOfNeighbors, and
the deepest overlap), which later stages, expressions and renderers read: collided (had
a contact in any iteration of this step), contacts (in the last iteration) and
max_overlap (cm, over the step's iterations); a particle outside the grid gets false,
0 and 0. With substeps they describe the last substep. Stats: contacts
(touching pairs), max_overlap and mean_overlap (cm, over the touching pairs), all from
the stage's last iteration.
"""

import math
import re
from typing import Annotated, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, model_validator
from pydantic_core import PydanticCustomError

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
    ModuleInputs,
    Piece,
    Range,
    Stat,
    ti,
)
from .collision import TurningSpheres

Combine = Literal["average", "min", "multiply", "max"]
def _attribute_name(v: str) -> str:
    if not re.fullmatch(r"Particles\.[A-Za-z_][A-Za-z0-9_]*", v):
        hint = " (did you mean 'Particles.{v}'?)" if re.fullmatch(r"[A-Za-z_]\w*", v) else ""
        raise PydanticCustomError("takifx", "an attribute to write: 'Particles.<Name>'; got "
                                  "'{v}'" + hint, {"v": v})
    return v


AttributeName = Annotated[str, AfterValidator(_attribute_name)]


class Outputs(BaseModel):
    """Per-particle results of the stage, each written to the attribute it names."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)
    collided: AttributeName | None = None
    """bool: had a contact in any iteration of this step"""
    contacts: AttributeName | None = None
    """int: its constraints in the last iteration (Niagara's NumberOfNeighbors)"""
    max_overlap: AttributeName | None = None
    """float, cm: its deepest overlap over the step's iterations"""

    def kinds(self) -> dict[str, str]:
        return {name: kind for name, kind in ((self.collided, BOOL), (self.contacts, INT),
                                              (self.max_overlap, FLOAT)) if name}

BRANCH_FREE = True  # the fast contact without a branch on its contact test
UNROLL_MIN_PARTICLES = 8192  # a grid's particles from which the fast scan is unrolled
TOUCH = 1.001  # restitution acts on pairs closer than 1.001 (ri + rj) after the solve
LIST_SLOTS = 32  # a particle's list: 31 places and a slot to overflow into (more: it scans)
LIST_SLOTS_LARGE = 16  # from LIST_LARGE particles: 15 places (the lists' memory traffic)
LIST_LARGE = 1 << 18  # particles from which lists are LIST_SLOTS_LARGE long (32 MB of lists)
LIST_MAX_ENTRIES = 1 << 26  # lists for emitters of up to 4M particles (256 MB of them)
LIST_MARGIN = 0.999  # lists kept while twice the farthest move is under 0.999 x the skin
LIST_SKIN_MOST = 0.5  # the skin at most half the grid's smallest cell side
LIST_FAR_REBUILD = 16  # listed again when more than 1/16 of the particles moved far
LIST_FAR_GROW = 256  # the next step's skin grows where more than 1/256 did
_COMBINE = {"average": 0, "min": 1, "multiply": 2, "max": 3}


def unrolled_scan(g, ctx) -> bool:
    """Are the fast scan's 9 rows unrolled for grid `g`? Only for grids of at least
    UNROLL_MIN_PARTICLES: unrolled the kernel compiles in 1.9 s instead of 0.4 (cached
    0.36 / 0.12 s) and the frame is ~4% faster, which repays the compile only over long
    runs of large scenes; the same bits either way. Counted by the graph's capacity (a
    shared grid has no headroom: its places), so that a live preview, whose headroom
    stores a small emitter in 16,384 places, compiles the scan its run does."""
    return (g.total if g.shared else ctx.graph_capacity) >= UNROLL_MIN_PARTICLES


def combiner(mode: str):
    """A ti.func(a, b): one coefficient for a pair from its two particles' (Unreal's
    combine modes)."""
    m = _COMBINE[mode]

    @ti.func
    def combined(a, b):
        r = 0.5 * (a + b)
        if ti.static(m == 1):
            r = ti.min(a, b)
        elif ti.static(m == 2):
            r = a * b
        elif ti.static(m == 3):
            r = ti.max(a, b)
        return r
    return combined


class PbdParticleCollision(TurningSpheres):
    name = "pbd_particle_collision"
    stages = frozenset({SIMULATION_STAGE})
    summary = "position-based sphere-sphere contacts through a neighbour grid"
    reads = {"Particles.Position": VEC3, "Particles.Previous.Position": VEC3,
             "Particles.CollisionRadius": FLOAT}
    optional_reads = {"Particles.Mass": FLOAT, "Particles.Unyielding": BOOL,
                      "Particles.AngularVelocity": VEC3}
    writes = {"Particles.Position": VEC3, "Particles.Velocity": VEC3,
              "Particles.Previous.Position": VEC3}
    stats = {"contacts": Stat(INT, "sum", "particle-neighbour constraints in the last iteration "
                              "(a touching pair counts twice)"),
             "max_overlap": Stat(FLOAT, "max", "deepest overlap in the last iteration, cm",
                                 unit="cm"),
             "mean_overlap": Stat(FLOAT, "max", "mean overlap of the touching pairs in the "
                                  "last iteration, cm", unit="cm")}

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
        friction_combine: Combine = "average"
        """how a contact's coefficient comes from its two particles' (average, min, multiply, max)"""
        restitution: Annotated[Float, Range(ge=0, le=1)] = Lit(0.0)
        """particle-particle coefficient of restitution (0: inelastic, 1: elastic)"""
        restitution_combine: Combine = "average"
        """how a contact's restitution comes from its two particles'"""
        sor_omega: Annotated[Float, Range(gt=0, le=2)] = Lit(1.0)
        """over-relaxation of the averaged correction (1: off)"""
        max_depenetration_speed: Annotated[Float, Range(ge=0)] | None = None
        """cm/s; caps each contact's separation speed (none: no cap)"""
        sleep_speed: Annotated[Float, Range(ge=0)] | None = None
        """cm/s; a touching particle slower after the step is put back at rest (none: off)"""
        stack_mass_scaling: Annotated[Float, Range(ge=0)] = Lit(0.0)
        """k in exp(-k * height), 1/cm (0: off)"""
        averaging: Literal["particle", "pair"] = "particle"
        """how corrections are averaged: "particle" (Niagara's: each particle divides its
        sum by its own contact count) or "pair" (each contact's by the larger count of its
        two particles: both get the same impulse, so a dense bed keeps its momentum; a
        counting pass per iteration)"""
        solver: Literal["jacobi", "gauss_seidel"] = "jacobi"
        """"jacobi" (Niagara's: every particle from a snapshot, averaged over its contacts)
        or "gauss_seidel" (each contact once, whole, in a fixed sweep of the cells: deep
        beds converge at ~3/8 of the substeps; the emitter's own grid only)"""
        rolling: bool = False
        """spheres turn: friction acts on the contact points' slip and spins
        Particles.AngularVelocity through RotationalInertia"""
        rolling_resistance: Annotated[Float, Range(ge=0)] = Lit(0.0)
        """mu_r of the torque mu_r r* N against the pair's relative rotation (needs rolling)"""
        outputs: Outputs = Outputs()
        """per-particle results: {"collided": "Particles.Collided", "contacts": ..., "max_overlap": ...}"""

        @model_validator(mode="after")
        def _gauss_seidel_does_not_average(self):
            if self.solver == "gauss_seidel" and self.averaging == "pair":
                raise PydanticCustomError(
                    "takifx", "averaging 'pair' is the Jacobi solver's: solver 'gauss_seidel' "
                    "resolves each contact whole, keeping momentum without it (drop averaging "
                    "or use solver 'jacobi')", {})
            return self

    def write_set(self) -> dict[str, str]:
        return {**super().write_set(), **self.inputs.outputs.kinds()}

    def interfaces(self) -> dict[str, str]:
        return {"grid": self.inputs.grid}

    def grid_layouts(self) -> dict[str, str]:
        """The Gauss-Seidel sweep's half shell is 5 runs of places in a grid stored by
        columns (14 cells otherwise: the module docstring); the Jacobi scan reads rows in x."""
        return {self.inputs.grid: "columns"} if self.inputs.solver == "gauss_seidel" else {}

    def restitution_pass(self) -> bool:
        """Is the velocity pass compiled in? Not for a literal 0 (today's behaviour, and
        no cost); an edit from 0 to a value is then structural (a recompile)."""
        return self.literal("restitution") != 0.0

    # the inputs whose literal zeros compile code out (build: the flags pass, the general
    # and the fast contact)
    ZERO_COMPILED = ("static_friction", "kinetic_friction", "stack_mass_scaling", "restitution")

    def structure(self) -> tuple:
        # a literal's zero-ness and sign choose the contact code: an edit across zero
        # recompiles (as a value edit, friction 0 -> 0.3 would leave it inert)
        literals = tuple((self.literal(n) == 0.0, (self.literal(n) or 0.0) > 0.0)
                         for n in self.ZERO_COMPILED)
        return (tuple(self.inputs.outputs.kinds()), self.inputs.rolling, self.inputs.averaging,
                self.inputs.solver, literals)  # literals hold restitution_pass() too

    def system_interface_problem(self, input: str) -> str | None:
        if self.inputs.solver == "gauss_seidel":
            return ("solver 'gauss_seidel' needs a grid of the emitter's own (its contacts "
                    "write both spheres): declare the grid in this emitter's data_interfaces, "
                    "or use solver 'jacobi' on a system grid")
        return None

    def lockstep(self) -> tuple:
        return (("restitution (a literal 0 or not)", self.restitution_pass()),
                ("max_depenetration_speed (set or not)",
                 self.inputs.max_depenetration_speed is not None),
                ("friction_combine", self.inputs.friction_combine),
                ("rolling", self.inputs.rolling),
                ("averaging", self.inputs.averaging),
                ("restitution_combine", self.inputs.restitution_combine))

    def build(self, ctx) -> Piece:
        g = ctx.grid(self.inputs.grid)
        nx, ny, nz = g.dims
        capped = g.max_per_cell > 0
        fcombine = combiner(self.inputs.friction_combine)
        ecombine = combiner(self.inputs.restitution_combine)
        relax, simulate = ctx.input("relaxation_amount"), ctx.input("simulate")
        upct = ctx.input("unyielding_mass_percentage")
        muk, mus, rest = (ctx.input(n) for n in ("kinetic_friction", "static_friction",
                                                 "restitution"))
        omega, kstack = ctx.input("sor_omega"), ctx.input("stack_mass_scaling")
        capped_speed = self.inputs.max_depenetration_speed is not None
        sleeps = self.inputs.sleep_speed is not None
        sleep_speed = ctx.input("sleep_speed") if sleeps else None
        cap_speed = ctx.input("max_depenetration_speed") if capped_speed else None
        iteration, last = ctx.iteration, ctx.iterations - 1
        P, V, Prev = (ctx.attr(n) for n in ("Particles.Position", "Particles.Velocity",
                                             "Particles.Previous.Position"))
        radius, mass = ctx.reader("Particles.CollisionRadius"), ctx.reader("Particles.Mass")
        unyielding, dt = ctx.reader("Particles.Unyielding"), ctx.reader("Engine.DeltaTime")
        # The snapshot, in the grid's cell order (place k of g.sorted); on a shared grid
        # one snapshot of every emitter's particles, each gathering its own.
        def snap(kind):
            return ctx.shared_scratch(kind, g.total)
        scap = snap(FLOAT) if capped_speed else None
        sx, sprev = snap(VEC3), snap(VEC3)
        sr, sm, su = snap(FLOAT), snap(FLOAT), snap(INT)
        smus, smuk = snap(FLOAT), snap(FLOAT)
        rebounds = self.restitution_pass()
        rolling = self.inputs.rolling
        W = inertia = mur = sw = sinv = smur = None
        if rolling:
            W, inertia = ctx.attr("Particles.AngularVelocity"), ctx.reader("Particles.RotationalInertia")
            mur = ctx.input("rolling_resistance")
            sw, sinv, smur = snap(VEC3), snap(FLOAT), snap(FLOAT)
        se, sv, svpre = (snap(FLOAT), snap(VEC3), snap(VEC3)) if rebounds else (None, None, None)
        pairwise = self.inputs.averaging == "pair"
        # pair averaging: each particle's contact count this iteration, by global index
        scount = ctx.shared_scratch(INT, g.total) if pairwise else None
        per_iteration = 1.0 / ctx.iterations  # the depenetration cap is per step
        contacts, max_overlap = ctx.stat("contacts"), ctx.stat("max_overlap")
        # summed in fixed point (1e-7 cm): integer adds do not depend on thread order
        mean_overlap, overlap_sum = ctx.stat("mean_overlap"), ctx.scalar(ti.i64)
        any_unyielding, any_friction = ctx.shared_scalar(ti.i32), ctx.shared_scalar(ti.i32)
        any_restitution = ctx.shared_scalar(ti.i32)
        base = g.base
        every = g.total if g.shared else "particles"  # the snapshot's places to fill
        # radius, mass and unyielding are snapshotted once per step where no call of the
        # stage writes them (on a grid of its own: a shared one's emitters may differ)
        steady = not g.shared and not ctx.stage_writes & {
            "Particles.CollisionRadius", "Particles.Mass", "Particles.Unyielding"}
        # the flags' pass, unless its inputs are literal zeros (on a shared grid always:
        # every emitter's blocks must line up)
        def zeros(*names):
            return all(self.literal(n) == 0.0 for n in names)
        flags = g.shared or not zeros("static_friction", "kinetic_friction", "restitution")
        # the general contact compiled in only where friction or stack mass scaling may be
        # non-zero (on a shared grid always: another emitter's friction combines with ours);
        # it costs the kernel ~0.9 s of cold compile
        general_inputs = ("static_friction", "kinetic_friction", "stack_mass_scaling")
        general = rolling or g.shared or not zeros(*general_inputs)
        # the fast contact, unless one of those is a literal above zero: then every
        # particle takes the general one (the flags pass finds friction; ks != 0 at run
        # time), and the fast scan would never run
        fast = not rolling and not any((self.literal(n) or 0.0) > 0.0 for n in general_inputs)
        # The fast contact's neighbour (Verlet) lists, where the stage's iterations keep the
        # radii (the grid they keep: an earlier stage populates it, the graph check's rule);
        # module docstring. nlist: each particle's places in slots i * slots ..,
        # n_listed how many (-1: more than fit, or not listed: it scans)
        seidel = self.inputs.solver == "gauss_seidel"
        assert not (seidel and g.shared), "the graph check refuses it (system_interface_problem)"
        slots = LIST_SLOTS if ctx.capacity < LIST_LARGE else LIST_SLOTS_LARGE
        listed = (not seidel and ctx.iterations > 1 and steady
                  and ctx.capacity * slots <= LIST_MAX_ENTRIES)
        nlist = n_listed = xb = dirty = None
        lbuild = lseen = lstamp = lfar = lquarter = lgrow = lskin = None
        skin_most = LIST_SKIN_MOST * min(g.cell_size)  # cm: the skin's range
        if listed:
            nlist = ti.field(ti.i32, ctx.capacity * slots)
            n_listed, xb = ctx.scratch(INT), ctx.scratch(VEC3)  # xb: where it was listed
            dirty = ti.field(ti.i32, g.n_cells)  # cells around a far mover: lstamp there
            lbuild, lseen, lstamp, lfar, lquarter, lgrow = (ctx.scalar(ti.i32) for _ in range(6))
            lskin = ctx.scalar(ti.f32)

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

        @ti.func
        def find_flags(i):  # every writer writes 1: the values are race-free
            if mus(i) > 0.0 or muk(i) > 0.0:
                any_friction[None] = 1
            if rest(i) > 0.0:
                any_restitution[None] = 1

        # The Gauss-Seidel solve's inputs per place, its contact counts and deepest overlaps
        # (gathered with the snapshot)
        gain = gpct = gks = gsim = gcount = gworst = None
        snapped, deepest = [], self.inputs.outputs.max_overlap is not None
        shifts = False
        if seidel:
            def per_place(names, kind, value):
                """ti.func(k): value(j) of the particle j at place k — from the parameter
                block where every input it reads is a literal (one value for all), else
                snapshotted per place each iteration (gather)."""
                if all(self.literal(n) is not None for n in names):
                    @ti.func
                    def same(k):
                        return value(0)
                    return same, None
                field = snap(kind)

                @ti.func
                def placed(k):
                    return field[k]
                return placed, (field, value)

            @ti.func
            def gain_of(j):  # a contact's correction is scaled by its spheres' mean gain
                return omega(j) / relax(j)

            @ti.func
            def simulates(j):
                return ti.cast(simulate(j), ti.i32)

            gain, gain_s = per_place(("sor_omega", "relaxation_amount"), FLOAT, gain_of)
            gpct, gpct_s = per_place(("unyielding_mass_percentage",), FLOAT, upct)
            gks, gks_s = per_place(("stack_mass_scaling",), FLOAT, kstack)
            gsim, gsim_s = per_place(("simulate",), INT, simulates)
            snapped = [x for x in (gain_s, gpct_s, gks_s, gsim_s) if x is not None]
            gcount = snap(INT)  # contacts this iteration, and the deepest (if an output)
            gworst = snap(FLOAT) if deepest else None
            # Previous.Position moves only with the depenetration cap or stack scaling
            shifts = capped_speed or (general and self.literal("stack_mass_scaling") != 0.0)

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
                    if iteration[None] == 0:
                        xb[j] = P[j]
                    elif g.cell[base + j] >= 0:
                        moved = (P[j] - xb[j]).norm()
                        if moved >= 0.5 * LIST_MARGIN * lskin[None]:
                            # a far mover: it and the particles of the 27 cells around it
                            # (those that can touch it) scan this iteration
                            ti.atomic_add(lfar[None], 1)
                            cc = g.unlinear(g.cell[base + j])
                            for n in range(27):
                                c = cc + ti.Vector([n % 3 - 1, (n // 3) % 3 - 1, n // 9 - 1])
                                if g.inside(c):
                                    dirty[g.linear(c)] = lstamp[None]
                        if moved >= 0.25 * lskin[None]:
                            lquarter[None] = 1  # every writer writes 1: race-free

        @ti.func
        def decide(_):
            """List at a step's first iteration, and again where a particle has moved half
            the skin since: a pair not listed is then still apart (each of the two moved
            less than half). The skin grows 1.5x after a step in which more than 1/256 of
            the particles moved far, shrinks 0.7x after one in which none moved a quarter
            of it, within 4-50% of a cell."""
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

        @ti.func
        def weight(mi, mj, ui, k, pct):
            """w of DESIGN: mi / (mi + mj), moved toward 0 or 1 for unyielding spheres."""
            w = mi / (mi + mj)
            if any_unyielding[None] != 0:  # else no neighbour is: skip the reads
                uj = su[k] != 0
                if uj and not ui:
                    w += (0.0 - w) * pct
                elif ui and not uj:
                    w += (1.0 - w) * pct
            return w

        @ti.func
        def rolling_contact(roll, n, dt_, o, w, ri, mi, ui, k, pct, smu, kmu, offset, spin):
            """Friction on the slip of the contact points, its impulse shared between the
            pair's positions and spins, and rolling resistance (module docstring). roll:
            i's spin (3), 1/I (0: does not turn), dt and mu_r."""
            wi = ti.Vector([roll[0], roll[1], roll[2]])
            inv_i, h, rj, wj = roll[3], roll[4], sr[k], sw[k]
            fi, fj = 1.0, 1.0  # an unyielding sphere turns as little as it moves
            uj = su[k] != 0
            if uj and not ui:
                fj = 1.0 - pct
            elif ui and not uj:
                fi = 1.0 - pct
            a = 1.0 / mi + 1.0 / sm[k]
            total = a + fi * ri * ri * inv_i + fj * rj * rj * sinv[k]
            pn = o / a  # the normal correction's impulse, kg cm
            slip = dt_ - h * (ri * wi + rj * wj).cross(n)
            ls = slip.norm()
            if ls > 0.0:
                p = -slip / total  # sticks: the slip cancelled
                if ls >= smu * pn * total:
                    p = -slip * ti.min(kmu * pn / ls, 1.0 / total)
                offset += (1.0 - w) * a * p  # = p / mi for yielding spheres
                spin += fi * inv_i * (-ri) * n.cross(p) / h
            rmu = fcombine(roll[5], smur[k])
            if rmu > 0.0:
                relw = wi - wj  # rolling and twisting alike
                sr_ = relw.norm()
                ci, cj = fi * inv_i, fj * sinv[k]
                if sr_ > 0.0 and ci + cj > 0.0:
                    most = rmu * (ri * rj / (ri + rj)) * pn / h  # torque mu_r r* N, impulse
                    spin -= ci * ti.min(sr_ / (ci + cj), most) * relw / sr_
            return offset, spin

        @ti.func
        def part(f, x):
            """x, times this contact's share under pair averaging (else as it is)."""
            r = x
            if ti.static(pairwise):
                r = x * f
            return r

        def make_contact(general: bool):
            """One neighbour's contribution. `general` compiles friction, stack mass scaling
            and the depenetration cap in; the fast copy, used while friction and scaling
            are 0 everywhere, leaves them out (with them 0 they change nothing)."""
            branch_free = BRANCH_FREE and not general and not capped_speed and not pairwise

            @ti.func
            def contact(xi, di, ri, mi, ui, k, pct, s_mu, k_mu, ks, cap, ci, roll, offset, shift,
                        spin, count, worst):
                xj = sx[k]
                delta = xi - xj
                d = delta.norm()
                o = ri + sr[k] - d
                hit = d > 1e-5 and o > 1e-5
                if ti.static(branch_free):
                    # the same sums without a branch on the contact test (docs/benchmarks.md)
                    w = weight(mi, sm[k], ui, k, pct)
                    share = ti.select(hit, (1.0 - w) * o, 0.0)
                    offset += share * (delta / ti.max(d, 1e-5))
                    count += ti.select(hit, 1, 0)
                    depth = ti.select(hit, o, 0.0)
                    worst = ti.Vector([ti.max(worst[0], depth), worst[1] + depth])
                elif hit:
                    w = weight(mi, sm[k], ui, k, pct)
                    n = delta / d
                    f = 1.0  # pair averaging: this contact's share, 1 / the larger count
                    if ti.static(pairwise):
                        f = 1.0 / ti.max(ci, ti.cast(scount[g.sorted[k]], ti.f32))
                    oc = o
                    if ti.static(capped_speed):
                        # of the overlap the pair had before this step at most `cap` per
                        # iteration makes velocity (what this step's motion adds: all of
                        # it); the rest is resolved too, moving x and Prev together
                        before = ri + sr[k] - ((xi - di) - sprev[k]).norm()
                        oc = ti.min(o, ti.max(o - ti.max(before, 0.0), 0.0) + ti.min(cap, scap[k]))
                        shift += part(f, (1.0 - w) * (o - oc) * n)
                    offset += part(f, (1.0 - w) * oc * n)
                    if ti.static(general):
                        if ks != 0.0:  # the scaled split's excess moves x and Prev together
                            ws = weight(mi, sm[k] * ti.exp(-ks * (xj[2] - xi[2])), ui, k, pct)
                            shift += part(f, (w - ws) * o * n)
                        if ti.static(rolling) or any_friction[None] != 0:
                            smu = fcombine(s_mu, smus[k])
                            kmu = fcombine(k_mu, smuk[k])
                            rel = di - (xj - sprev[k])
                            dt_ = rel - rel.dot(n) * n
                            if ti.static(rolling):
                                o0, s0 = offset, spin
                                offset, spin = rolling_contact(roll, n, dt_, o, w, ri, mi, ui, k,
                                                               pct, smu, kmu, offset, spin)
                                if ti.static(pairwise):
                                    offset, spin = o0 + f * (offset - o0), s0 + f * (spin - s0)
                            else:
                                lt = dt_.norm()
                                if lt > 0.0:
                                    if lt < smu * o:
                                        offset -= part(f, (1.0 - w) * dt_)
                                    else:
                                        offset -= part(f, (1.0 - w) * dt_ * ti.min(kmu * o / lt, 1.0))
                    count += 1
                    worst = ti.Vector([ti.max(worst[0], o), worst[1] + o])  # deepest, sum
                return offset, shift, spin, count, worst, o
            return contact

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

        def make_scan(contact, unrolled, builds=False):
            """Sum `contact` (the fast one) over the 27 cells around cell coordinates cc,
            row by row (9 rows of 3 cells in x). `unrolled`: the 9 rows as 9 copies of the
            code — on large grids, where a run-time loop cost ~4% of the 10k frame, ~5% of
            the 100k one and ~15% at 1M; the general contact (friction, rolling) loops at
            run time, one copy, in general_sum (docs/benchmarks.md). `builds`: where
            `building` is set at run time, the places within ri + rj + skin are listed
            at nlist[at ..] in scan order, as many as there are (the count returned)."""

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

        @ti.func
        def list_sum(at, n_listed, xi, di, ri, mi, ui, pct, s_mu, k_mu, ks, cap, ci, roll):
            """The fast contact over the places listed at nlist[at ..] (the scan's order)."""
            offset = ti.Vector([0.0, 0.0, 0.0])
            shift = ti.Vector([0.0, 0.0, 0.0])
            spin = ti.Vector([0.0, 0.0, 0.0])
            count = 0
            worst = ti.Vector([0.0, 0.0])
            for q in range(at, at + n_listed):
                offset, shift, spin, count, worst, _ = contact_fast(
                    xi, di, ri, mi, ui, nlist[q], pct, s_mu, k_mu, ks, cap, ci, roll, offset,
                    shift, spin, count, worst)
            return offset, shift, spin, count, worst

        contact_general = make_contact(True)

        @ti.func
        def general_sum(i, cc, xi, di, ri, mi, ui, pct, s_mu, k_mu, ks, cap, ci, roll):
            """The general contact's sums for particle i, over its list or the 27-cell scan
            (listing it where this iteration lists), with one copy of the contact code:
            the list's places and the scan's runs are segments of one loop (a segment a
            listed place, a row of 3 cells, or a cell of a capped grid), so both read the
            neighbours through the same instructions and their sums agree bitwise."""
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
                    offset, shift, spin, count, worst, o = contact_general(
                        xi, di, ri, mi, ui, k, pct, s_mu, k_mu, ks, cap, ci, roll, offset,
                        shift, spin, count, worst)
                    if ti.static(listed):
                        if building != 0:
                            listed_n = list_place(at, listed_n, k, o, skin)
            if ti.static(listed):
                if building != 0:
                    close_list(i, xi, listed_n)
            return offset, shift, spin, count, worst
        contact_fast = make_contact(False)
        scan_fast = make_scan(contact_fast, unrolled_scan(g, ctx), builds=listed)

        out = self.inputs.outputs
        o_hit = ctx.attr(out.collided) if out.collided else None
        o_count = ctx.attr(out.contacts) if out.contacts else None
        o_worst = ctx.attr(out.max_overlap) if out.max_overlap else None
        hit, counts = o_hit is not None, o_count is not None  # deepest: o_worst is not None

        @ti.func
        def record(i, count, worst):
            """The per-particle outputs the graph asked for."""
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

        @ti.func
        def fast_sum(i, cc, xi, di, ri, mi, ui, pct, s_mu, k_mu, ks, cap, ci, roll):
            """The fast contact's sums for particle i: over its list where it has one, by
            the 27-cell scan where not (and listing it where this iteration lists)."""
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

        @ti.func
        def solve(i):
            c = g.cell[base + i]
            count = 0
            worst = ti.Vector([0.0, 0.0])
            if c >= 0:
                xi, previ = P[i], Prev[i]
                ri, mi, ui = radius(i), mass(i), unyielding(i) != 0
                pct, s_mu, k_mu, ks = upct(i), mus(i), muk(i), kstack(i)
                cap = 0.0
                ci = 1.0  # pair averaging: its count from the counting pass
                if ti.static(pairwise):
                    ci = ti.cast(scount[base + i], ti.f32)
                if ti.static(capped_speed):
                    cap = cap_speed(i) * dt(i) * per_iteration
                di = xi - previ
                cc = g.unlinear(c)
                offset = ti.Vector([0.0, 0.0, 0.0])
                shift = ti.Vector([0.0, 0.0, 0.0])
                spin = ti.Vector([0.0, 0.0, 0.0])
                roll = ti.Vector([0.0] * 6)
                if ti.static(rolling):
                    wi, ii = W[i], inertia(i)
                    roll = ti.Vector([wi[0], wi[1], wi[2], 1.0 / ii if ii > 0.0 else 0.0, dt(i),
                                      mur(i)])
                args = (i, cc, xi, di, ri, mi, ui, pct, s_mu, k_mu, ks, cap, ci, roll)
                if ti.static(rolling):  # one copy: turning spheres take the general one
                    offset, shift, spin, count, worst = general_sum(*args)
                elif ti.static(not general):
                    offset, shift, spin, count, worst = fast_sum(*args)
                elif ti.static(not fast):
                    offset, shift, spin, count, worst = general_sum(*args)
                else:  # the two contacts list alike: either reads the other's list
                    if any_friction[None] != 0 or ks != 0.0:
                        offset, shift, spin, count, worst = general_sum(*args)
                    else:
                        offset, shift, spin, count, worst = fast_sum(*args)
                if count > 0:
                    ti.atomic_add(contacts[None], count)
                    ti.atomic_max(max_overlap[None], worst[0])
                    ti.atomic_add(overlap_sum[None], ti.cast(worst[1] * 1e7, ti.i64))
                    if simulate(i):
                        share = count * relax(i)  # the seed's xi += offset / (count * relax)
                        if ti.static(pairwise):  # each contact already divided by its count
                            share = relax(i)
                        if ti.static(capped_speed) or ks != 0.0:  # a shift moves where it
                            xi += omega(i) * shift / share           # came from too
                            previ += omega(i) * shift / share
                            Prev[i] = previ
                        xi += omega(i) * offset / share
                        asleep = False
                        if ti.static(sleeps):  # particle sleeping, after the last iteration
                            asleep = iteration[None] == last and \
                                (xi - previ).norm() < sleep_speed(i) * dt(i)
                            if asleep:
                                xi = previ  # at rest where the step began, without spin
                        P[i] = xi
                        if ti.static(rolling):
                            if asleep:
                                W[i] = ti.Vector([0.0, 0.0, 0.0])
                            else:
                                W[i] += omega(i) * spin / share
                        V[i] = (xi - previ) / dt(i)
                        if ui:  # the seed: ConstraintCount > 0 && IsMobile
                            V[i] = ti.Vector([0.0, 0.0, 0.0])
            record(i, count, worst)

        def around(visit):
            """A ti.func(k, cc, dv, c): `visit(k, q, dv, c)` for every place q in the 27
            cells around cell coordinates cc (9 rows of 3 cells, as the scan), summing a
            vector and a count — the passes outside the solve's scan."""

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

        @ti.func
        def touching(k, q, dv, c):
            """The solve's contact test in the snapshot, counted."""
            d = (sx[k] - sx[q]).norm()
            if d > 1e-5 and sr[k] + sr[q] - d > 1e-5:
                c += 1
            return dv, c

        count_around = around(touching)

        @ti.func
        def count_contacts(k):
            """Pair averaging: each particle's contacts in the snapshot (the solve's test),
            before any particle divides by them."""
            i = g.own(k)
            if i >= 0:
                _, c = count_around(k, g.unlinear(g.cell[base + i]), ti.Vector([0.0, 0.0, 0.0]), 0)
                scount[base + i] = c

        @ti.func
        def gather_velocity(k):
            if iteration[None] == last and any_restitution[None] != 0:
                j = g.own(k)
                if j >= 0:
                    sx[k], sv[k] = P[j], V[j]  # where the iterations left them

        @ti.func
        def rebounding(k, q, dv, c):
            """Neighbour q's share of the restitution of the particle at place k, if the
            iterations left them touching (within TOUCH of contact)."""
            delta = sx[k] - sx[q]
            d = delta.norm()
            if d > 1e-5 and d < (sr[k] + sr[q]) * TOUCH:
                n = delta / d
                before = (svpre[k] - svpre[q]).dot(n)
                if before < 0.0:  # they were approaching
                    e = ecombine(se[k], se[q])
                    vn = (sv[k] - sv[q]).dot(n)
                    w = weight(sm[k], sm[q], su[k] != 0, q, upct(g.own(k)))
                    dv += (-e * before - vn) * (1.0 - w) * n
                c += 1
            return dv, c

        rebound_around = around(rebounding) if rebounds else None

        @ti.func
        def rebound(k):
            """Restitution after the last iteration, over the pairs the iterations left
            touching, from a snapshot in cell order (k is the particle's place in it)."""
            i = g.own(k)
            if iteration[None] == last and any_restitution[None] != 0 and i >= 0:
                if simulate(i) and su[k] == 0:
                    dv, count = rebound_around(k, g.unlinear(g.cell[base + i]),
                                               ti.Vector([0.0, 0.0, 0.0]), 0)
                    if count > 0:
                        V[i] = sv[k] + dv / count

        @ti.func
        def average(_):
            mean_overlap[None] = ti.cast(overlap_sum[None], ti.f32) * 1e-7 / ti.max(
                ti.cast(contacts[None], ti.f32), 1.0)

        if seidel:  # the Gauss-Seidel solve (module docstring): its own blocks, no body
            @ti.func
            def gs_pair(ka, kb, xi, previ, wi, h, tally):
                """Contact (ka, kb), resolved whole on both spheres: xi, previ, wi are
                ka's (kept in registers by its cell's walk), kb's are updated in place.
                tally: its slab's touching pairs, deepest overlap and summed overlap."""
                xj = sx[kb]
                delta = xi - xj
                ri, rj = sr[ka], sr[kb]
                d, o = 0.0, -1.0  # the sqrt for candidates within reach only: one past
                if delta.norm_sqr() < (ri + rj) * (ri + rj) * 1.001:  # it (d > ri + rj by
                    d = delta.norm()  # far more than rounding) fails the test anyway
                    o = ri + rj - d
                if d > 1e-5 and o > 1e-5:
                    n = delta / d
                    mi, mj, ui, uj = sm[ka], sm[kb], su[ka] != 0, su[kb] != 0
                    pct = 0.5 * (gpct(ka) + gpct(kb))
                    w = weight(mi, mj, ui, kb, pct)
                    f = 0.5 * (gain(ka) + gain(kb))
                    fa, fb = f * ti.cast(gsim(ka), ti.f32), f * ti.cast(gsim(kb), ti.f32)
                    oc = o
                    shift = ti.Vector([0.0, 0.0, 0.0])  # moves x and Prev of both alike
                    if ti.static(capped_speed):  # as the Jacobi contact's cap; the rest
                        before = ri + rj - (previ - sprev[kb]).norm()  # moves x and Prev
                        oc = ti.min(o, ti.max(o - ti.max(before, 0.0), 0.0)
                                    + ti.min(scap[ka], scap[kb]))
                        previ += fa * (1.0 - w) * (o - oc) * n
                        sprev[kb] = sprev[kb] - fb * w * (o - oc) * n
                        xi += fa * (1.0 - w) * (o - oc) * n
                        xj -= fb * w * (o - oc) * n
                    dxi, dxj = (1.0 - w) * oc * n, -w * oc * n
                    if ti.static(general):
                        ks = 0.5 * (gks(ka) + gks(kb))
                        if ks != 0.0:  # the scaled split's excess: the pair shifted
                            ws = weight(mi, mj * ti.exp(-ks * (xj[2] - xi[2])), ui, kb, pct)
                            shift = (w - ws) * o * n
                        if ti.static(rolling) or any_friction[None] != 0:
                            smu, kmu = fcombine(smus[ka], smus[kb]), fcombine(smuk[ka], smuk[kb])
                            rel = (xi - previ) - (xj - sprev[kb])
                            dt_ = rel - rel.dot(n) * n
                            if ti.static(rolling):
                                wj = sw[kb]
                                fi, fj = 1.0, 1.0  # an unyielding sphere turns as little
                                if uj and not ui:
                                    fj = 1.0 - pct
                                elif ui and not uj:
                                    fi = 1.0 - pct
                                a = 1.0 / mi + 1.0 / mj
                                ci, cj = fi * sinv[ka], fj * sinv[kb]
                                pn = o / a
                                slip = dt_ - h * (ri * wi + rj * wj).cross(n)
                                ls = slip.norm()
                                if ls > 0.0:
                                    total = a + ri * ri * ci + rj * rj * cj
                                    pimp = -slip / total
                                    if ls >= smu * pn * total:
                                        pimp = -slip * ti.min(kmu * pn / ls, 1.0 / total)
                                    dxi += (1.0 - w) * a * pimp
                                    dxj -= w * a * pimp
                                    wi += fa * ci * (-ri) * n.cross(pimp) / h
                                    wj += fb * cj * (-rj) * n.cross(pimp) / h
                                rmu = fcombine(smur[ka], smur[kb])
                                if rmu > 0.0:
                                    relw = wi - wj
                                    sr_ = relw.norm()
                                    if sr_ > 0.0 and ci + cj > 0.0:
                                        most = rmu * (ri * rj / (ri + rj)) * pn / h
                                        turn = ti.min(sr_ / (ci + cj), most) * relw / sr_
                                        wi -= fa * ci * turn
                                        wj += fb * cj * turn
                                sw[kb] = wj
                            else:
                                lt = dt_.norm()
                                if lt > 0.0:
                                    slide = dt_
                                    if lt >= smu * o:
                                        slide = dt_ * ti.min(kmu * o / lt, 1.0)
                                    dxi -= (1.0 - w) * slide
                                    dxj += w * slide
                    xi += fa * (dxi + shift)
                    sx[kb] = xj + fb * (dxj + shift)
                    if ti.static(shifts):
                        previ += fa * shift
                        sprev[kb] = sprev[kb] + fb * shift
                    # plain read-modify-writes, not atomics: no other thread writes these
                    # places (the slabs' colours), and Mesa's lavapipe miscompiles an
                    # atomic inside a loop of a task (docs/NOTES.md)
                    gcount[ka] = gcount[ka] + 1
                    gcount[kb] = gcount[kb] + 1
                    if ti.static(deepest):
                        gworst[ka] = ti.max(gworst[ka], o)
                        gworst[kb] = ti.max(gworst[kb], o)
                    tally = ti.Vector([tally[0] + 1.0, ti.max(tally[1], o), tally[2] + o])
                return xi, previ, wi, tally

            @ti.func
            def cell_range(c):
                """The places of cell c (a capped grid's cell keeps its first count)."""
                lo = g.start[c]
                hi = g.start[c + 1]
                if ti.static(capped):
                    hi = lo + g.count[c]
                return lo, hi

            runs = g.columns and not capped  # a capped cell's places are not a run

            @ti.func
            def cell_walk(cx, cy, cz, tally):
                """Cell (cx, cy, cz): the contacts of each of its particles with the later
                ones of its cell and of 13 cells around it (a half shell: the cell above,
                and at z - 1 .. z + 1 the cells (x + 1, y), (x, y + 1), (x + 1, y + 1),
                (x + 1, y - 1)), each resolved once. Writes the columns x .. x + 1,
                y - 1 .. y + 1."""
                lo, hi = cell_range(g.linear(ti.Vector([cx, cy, cz])))
                for ka in range(lo, hi):
                    xi, previ = sx[ka], sprev[ka]
                    wi = ti.Vector([0.0, 0.0, 0.0])
                    if ti.static(rolling):
                        wi = sw[ka]
                    h = dt(g.own(ka))
                    for seg in range(ti.static(5 if runs else 14)):
                        s0, s1 = ka + 1, hi  # seg 0: the later places of its cell
                        if ti.static(runs):  # and of the cell above; then a run
                            if seg == 0:  # of 3 cells (z - 1 .. z + 1) each
                                if cz + 1 < nz:  # (a cell ends where the next starts)
                                    s1 = g.start[g.linear(ti.Vector([cx, cy, cz + 1])) + 1]
                            else:
                                x, y = cx + 1, cy  # (x + 1, y), (x, y + 1),
                                if seg == 2:  # (x + 1, y + 1), (x + 1, y - 1)
                                    x, y = cx, cy + 1
                                elif seg == 3:
                                    y = cy + 1
                                elif seg == 4:
                                    y = cy - 1
                                s0, s1 = 0, 0
                                if x < nx and 0 <= y and y < ny:
                                    s0 = g.start[g.linear(ti.Vector([x, y, ti.max(cz - 1, 0)]))]
                                    s1 = g.start[g.linear(
                                        ti.Vector([x, y, ti.min(cz + 1, nz - 1)])) + 1]
                        elif seg > 0:
                            dx, dy, dz = 0, 0, 1  # seg 1: the cell above
                            if seg > 1:  # then 4 cells at z - 1, z and z + 1 each
                                grp = (seg - 2) // 3
                                dz = (seg - 2) % 3 - 1
                                dx, dy = 1, 0
                                if grp == 1:
                                    dx, dy = 0, 1
                                elif grp == 2:
                                    dx, dy = 1, 1
                                elif grp == 3:
                                    dx, dy = 1, -1
                            x, y, z = cx + dx, cy + dy, cz + dz
                            s0, s1 = 0, 0
                            if x < nx and 0 <= y and y < ny and 0 <= z and z < nz:
                                s0, s1 = cell_range(g.linear(ti.Vector([x, y, z])))
                        for kb in range(s0, s1):
                            xi, previ, wi, tally = gs_pair(ka, kb, xi, previ, wi, h, tally)
                    sx[ka], sprev[ka] = xi, previ
                    if ti.static(rolling):
                        sw[ka] = wi
                return tally

            @ti.func
            def count_tally(tally):
                if tally[0] > 0.0:  # a touching pair counts twice, as the Jacobi's
                    ti.atomic_add(contacts[None], 2 * ti.cast(tally[0], ti.i32))
                    ti.atomic_max(max_overlap[None], tally[1])
                    ti.atomic_add(overlap_sum[None], 2 * ti.cast(tally[2] * 1e7, ti.i64))

            def slab_walk(a):
                """ti.func(q), the CPU's sweep: a slab of cells of one x = a mod 2 (task q
                takes the (q hop mod n)-th), column by column (y), each bottom to top, its
                cells walked in turn (cell_walk): a stack's contacts from its foot up. A
                slab writes slabs x and x + 1; those of one colour (x mod 2) are 2 apart,
                so no two threads write one particle, whatever the thread count."""

                # task q takes slab q * hop mod n: Taichi hands a thread its tasks in one
                # run, and a bed fills a run of neighbouring slabs (docs/NOTES.md)
                n = slabs_of(a)
                hop = next(h for h in range(max(1, round(0.618 * n)), n + 1)
                           if math.gcd(h, n) == 1)

                @ti.func
                def walk(q):
                    cx = a + 2 * ((q * hop) % n)
                    tally = ti.Vector([0.0, 0.0, 0.0])
                    for cy, cz in ti.ndrange(ny, nz):
                        tally = cell_walk(cx, cy, cz, tally)
                    count_tally(tally)
                return walk

            def column_walk(a, b):
                """ti.func(q), a GPU backend's sweep: a column of cells (x, y), x = a mod 2
                and y = b mod 3 (task q the q-th), bottom to top. A column writes columns
                x .. x + 1, y - 1 .. y + 1; those of one colour are 2 apart in x or 3 in y,
                so no two threads write one particle. Six colours, one launch each: a
                thread's loops stay short (a GPU thread walks one column, not a slab,
                and a software driver caps a thread's loop iterations: docs/NOTES.md)."""
                n_y = columns_of(b, ny, 3)

                @ti.func
                def walk(q):
                    cx, cy = a + 2 * (q // n_y), b + 3 * (q % n_y)
                    tally = ti.Vector([0.0, 0.0, 0.0])
                    for cz in range(nz):
                        tally = cell_walk(cx, cy, cz, tally)
                    count_tally(tally)
                return walk

            def columns_of(a, n, stride):
                return (n - a + stride - 1) // stride

            def slabs_of(a):
                return columns_of(a, nx, 2)

            @ti.func
            def gs_write(k):
                """The solved snapshot back to the particles (those with a contact this
                iteration), their velocities, sleep and the outputs."""
                if k < g.start[g.n_cells]:
                    j = g.own(k)
                    count = gcount[k]
                    if count > 0 and gsim(k) != 0:
                        xi, previ = sx[k], sprev[k]
                        asleep = False
                        if ti.static(sleeps):  # particle sleeping, after the last iteration
                            asleep = iteration[None] == last and \
                                (xi - previ).norm() < sleep_speed(j) * dt(j)
                            if asleep:
                                xi = previ
                        P[j], Prev[j] = xi, previ
                        V[j] = (xi - previ) / dt(j)
                        if su[k] != 0:  # the seed: ConstraintCount > 0 && IsMobile
                            V[j] = ti.Vector([0.0, 0.0, 0.0])
                        if ti.static(rolling):
                            W[j] = sw[k]
                            if asleep:
                                W[j] = ti.Vector([0.0, 0.0, 0.0])
                    worst = 0.0
                    if ti.static(deepest):
                        worst = gworst[k]
                    record(j, count, ti.Vector([worst, 0.0]))
                else:  # in no cell (outside the grid, or dead): no contact
                    record(g.sorted[k] - base, 0, ti.Vector([0.0, 0.0]))

            if ctx.on_gpu:
                phases = [Block(column_walk(a, b), slabs_of(a) * columns_of(b, ny, 3))
                          for a in range(2) for b in range(3)
                          if slabs_of(a) * columns_of(b, ny, 3) > 0]
            else:
                phases = [Block(slab_walk(a), slabs_of(a), spread=True) for a in range(2)
                          if slabs_of(a) > 0]
            pre = [Block(reset, 1)] + ([Block(find_flags)] if flags else []) + \
                [Block(gather, every)] + phases + [Block(gs_write, every)]
            return Piece(pre=pre, post=([Block(gather_velocity, every), Block(rebound, every)]
                                        if rebounds else []) + [Block(average, 1)])
        pre = [Block(reset, 1)] + ([Block(find_flags)] if flags else []) + [Block(gather, every)] \
            + ([Block(decide, 1)] if listed else []) \
            + ([Block(count_contacts, every)] if pairwise else [])
        return Piece(body=solve, pre=pre,
                     post=([Block(gather_velocity, every), Block(rebound, every)] if rebounds
                           else []) + [Block(average, 1)],
                     order=None if g.shared else g.sorted)
