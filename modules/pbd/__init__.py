"""PBD Particle Collision: Niagara's position-based sphere contacts, with working friction.

One iteration of a solve over the particles of a neighbour grid (run it `iterations`
times in its simulation stage); the package reads as the solver:

- snapshot.py: the inputs and flags one build decides (Setup) and the snapshot, in the
  grid's cell order, that an iteration reads (radii, masses and unyielding flags
  gathered at a step's first iteration only where no call of the stage writes them),
  with the passes around every iteration;
- laws.py: the contact laws (mass weight and unyielding lerp, position correction,
  depenetration cap, Coulomb friction, rolling friction and resistance, restitution);
- neighbours.py: where neighbours come from (the 27-cell scan, looped or unrolled, and
  the Jacobi solve's neighbour lists);
- jacobi.py (solver "jacobi", Niagara's) and gauss_seidel.py (each contact once, whole,
  in a fixed sweep): the two solves, sharing the laws;
- followups.py: particle sleeping and the restitution velocity pass.

A contact has one coefficient for both of its spheres, so it conserves momentum: mu_s,
mu_k and e combine the two particles' inputs by `friction_combine` (`restitution_combine`).
Inputs beyond Niagara are off by default (the seed's result is unchanged); their
formulas are in the files above and docs/physics.md:
- sor_omega: successive over-relaxation of the averaged correction (Macklin et al. 2014,
  sec. 4.2.2); 1 = off, 1..2 converges faster, above 2 diverges.
- max_depenetration_speed (cm/s): of the overlap a contact had before this step at most
  speed * dt / iterations per iteration (the smaller cap of the pair) turns into velocity;
  the rest moves Position and Previous.Position together (laws.capped_overlap). Both
  spheres of a pair see the same cap: momentum is kept.
- stack_mass_scaling k: the correction is split as if masses were scaled by
  exp(-k * height) (z up, cm; Macklin 2014 sec. 5.1): w' = mi / (mi + mj exp(-k (zj - zi))).
  Only the true-mass share (w) makes velocity; the rest, (w - w') o n, moves Position and
  Previous.Position together (Macklin 2014 sec. 5.2), so the scaling adds no momentum.
- sleep_speed, restitution: followups.py.
- averaging "pair" (Jacobi only): each contact's correction (its friction, shifts and
  spin included) is divided by max(count_i, count_j), the larger contact count of its two
  particles (a counting pass over the snapshot before the solve), and a particle adds the
  sum over relaxation_amount: both spheres get the same impulse, so a dense bed keeps its
  linear momentum; it converges more slowly. Restitution keeps its own averaging.
- rolling: friction acts on the slip of the contact points and spins
  Particles.AngularVelocity through RotationalInertia (laws.rolling_friction);
  rolling_resistance mu_r, combined as friction, lets piles of turning spheres stand.
- solver "gauss_seidel": gauss_seidel.py; the emitter's own grid only (its contacts write
  both spheres) and not averaging "pair".

On a grid shared by emitters (a system-level data interface) the snapshot holds every
emitter's particles, each emitter gathering its own, and each particle collides with all
of them: iteration k of every emitter reads the same snapshot, so the result is the
one-emitter result of the union of their particles, bitwise. The calls on one shared grid
must agree on whether restitution and the depenetration cap are compiled in, and on the
combine modes. With `simulate` false contacts are found and counted, nothing moves.
`outputs` names attributes for per-particle results (the seed's CollidesOut and
NumberOfNeighbors, and the deepest overlap): collided (a contact in any iteration of this
step), contacts (in the last iteration) and max_overlap (cm, over the step's iterations);
a particle outside the grid gets false, 0 and 0. With substeps they describe the last
substep. Stats: contacts (touching pairs), max_overlap and mean_overlap (cm, over the
touching pairs), all from the stage's last iteration.
"""

import re
from typing import Annotated, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, model_validator
from pydantic_core import PydanticCustomError

from ..api import (
    BOOL,
    FLOAT,
    INT,
    SIMULATION_STAGE,
    VEC3,
    Bool,
    Float,
    Lit,
    ModuleInputs,
    Piece,
    Range,
    Stat,
)
from ..collision import TurningSpheres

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
        columns (14 cells otherwise: gauss_seidel.py); the Jacobi scan reads rows in x."""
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
        from . import gauss_seidel, jacobi  # the kernels' code: not for authoring (no taichi)
        from .snapshot import Setup

        s = Setup(self, ctx)
        return gauss_seidel.piece(s) if s.seidel else jacobi.piece(s)
