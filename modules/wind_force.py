"""Wind Force: particles take up the air's velocity, as Niagara's Wind Force does.

a = k (wind − v), applied as PhysicsForce += Mass · a, so that every mass follows the
wind at the same rate: the velocity relaxes toward `wind_velocity` with time constant
1 / `air_resistance`. The rate is capped at 1 / Engine.DeltaTime, so one step never
carries a particle past the wind's velocity (k · dt ≤ 1 is exact explicit Euler; above
it the step lands on the wind velocity instead of overshooting).
"""

from typing import Annotated

from .api import FLOAT, PARTICLE_UPDATE, VEC3, Float, Lit, Module, ModuleInputs, Piece, Range, Vec3, ti


class WindForce(Module):
    name = "wind_force"
    stages = frozenset({PARTICLE_UPDATE})
    summary = "relax velocity toward the air's velocity (a = air_resistance · (wind − v))"
    optional_reads = {"Particles.Mass": FLOAT, "Particles.Velocity": VEC3,
                      "Particles.PhysicsForce": VEC3}
    writes = {"Particles.PhysicsForce": VEC3}

    class Inputs(ModuleInputs):
        wind_velocity: Vec3 = Lit((300.0, 0.0, 0.0))
        """velocity of the air, cm/s"""
        air_resistance: Annotated[Float, Range(ge=0)] = Lit(1.0)
        """1/s: how fast a particle takes up the wind's velocity (capped at 1/dt)"""

    def build(self, ctx) -> Piece:
        wind, k = ctx.input("wind_velocity"), ctx.input("air_resistance")
        v, mass = ctx.reader("Particles.Velocity"), ctx.reader("Particles.Mass")
        dt = ctx.reader("Engine.DeltaTime")
        F = ctx.attr("Particles.PhysicsForce")

        @ti.func
        def body(i):
            rate = ti.min(k(i), 1.0 / ti.max(dt(i), 1e-9))
            F[i] += mass(i) * rate * (wind(i) - v(i))
        return Piece(body)
