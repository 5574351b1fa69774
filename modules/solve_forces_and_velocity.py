"""Solve Forces and Velocity: semi-implicit Euler, then clear the force accumulators.

Previous.Position = Position; Velocity += PhysicsForce / Mass * dt; Velocity *=
max(1 - PhysicsDrag * dt, 0); |Velocity| clamped to speed_limit when set;
Position += Velocity * dt; PhysicsForce = 0, PhysicsDrag = 0.
"""

from typing import Annotated

from .api import FLOAT, PARTICLE_UPDATE, VEC3, Float, Module, ModuleInputs, Piece, Range, ti


class SolveForcesAndVelocity(Module):
    name = "solve_forces_and_velocity"
    stages = frozenset({PARTICLE_UPDATE})
    summary = "integrate forces and drag into Velocity and Position"
    reads = {"Particles.Position": VEC3}
    optional_reads = {"Particles.Mass": FLOAT, "Particles.PhysicsForce": VEC3,
                      "Particles.PhysicsDrag": FLOAT, "Particles.Velocity": VEC3}
    writes = {"Particles.Previous.Position": VEC3, "Particles.Velocity": VEC3,
              "Particles.Position": VEC3}

    class Inputs(ModuleInputs):
        speed_limit: Annotated[Float, Range(ge=0)] | None = None
        """maximum speed, cm/s (none: unlimited)"""

    def build(self, ctx) -> Piece:
        P, V, Prev = (ctx.attr(n) for n in ("Particles.Position", "Particles.Velocity",
                                             "Particles.Previous.Position"))
        mass, dt = ctx.reader("Particles.Mass"), ctx.reader("Engine.DeltaTime")
        force, drag = ctx.reader("Particles.PhysicsForce"), ctx.reader("Particles.PhysicsDrag")
        clear_force = ctx.has("Particles.PhysicsForce")
        clear_drag = ctx.has("Particles.PhysicsDrag")
        F = ctx.attr("Particles.PhysicsForce") if clear_force else None
        D = ctx.attr("Particles.PhysicsDrag") if clear_drag else None
        limited = self.inputs.speed_limit is not None
        limit = ctx.input("speed_limit") if limited else None

        @ti.func
        def body(i):
            h = dt(i)
            Prev[i] = P[i]
            v = V[i] + force(i) / mass(i) * h
            v *= ti.max(1.0 - drag(i) * h, 0.0)
            if ti.static(limited):
                s, cap = v.norm(), limit(i)
                if s > cap:
                    v *= cap / s
            V[i] = v
            P[i] += v * h
            if ti.static(clear_force):
                F[i] = ti.Vector([0.0, 0.0, 0.0])
            if ti.static(clear_drag):
                D[i] = 0.0
        return Piece(body)
