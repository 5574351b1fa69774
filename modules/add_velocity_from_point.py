"""Add Velocity from Point: a radial burst away from `origin` (toward it with a negative
speed). For d = |x - origin| > 1e-4 cm:

    Velocity += speed * (x - origin) / d * falloff,
    falloff = (1 - d / radius) ^ falloff_exponent inside radius, 0 beyond it
              (no radius: 1 everywhere)
"""

from typing import Annotated, Optional

from .api import (
    PARTICLE_SPAWN,
    PARTICLE_UPDATE,
    VEC3,
    Float,
    Lit,
    Module,
    ModuleInputs,
    Piece,
    Range,
    Vec3,
    ti,
)


class AddVelocityFromPoint(Module):
    name = "add_velocity_from_point"
    stages = frozenset({PARTICLE_SPAWN, PARTICLE_UPDATE})
    summary = "radial velocity away from a point (cm/s), with a radius and falloff"
    reads = {"Particles.Position": VEC3}
    optional_reads = {"Particles.Velocity": VEC3}
    writes = {"Particles.Velocity": VEC3}

    class Inputs(ModuleInputs):
        speed: Float = Lit(100.0)
        """cm/s at the origin (negative: inward)"""
        origin: Vec3 = Lit((0.0, 0.0, 0.0))
        """cm"""
        radius: Optional[Annotated[Float, Range(gt=0)]] = None
        """no velocity beyond this distance, cm (none: no falloff)"""
        falloff_exponent: Annotated[Float, Range(ge=0)] = Lit(1.0)
        """inside the radius: (1 - d/radius)^exponent; 0 gives a constant speed"""

    def structure(self):
        return self.inputs.radius is None  # with or without a radius: other code

    def build(self, ctx) -> Piece:
        speed, origin, exponent = ctx.input("speed"), ctx.input("origin"), ctx.input(
            "falloff_exponent")
        bounded = self.inputs.radius is not None
        radius = ctx.input("radius") if bounded else None
        P, V = ctx.attr("Particles.Position"), ctx.attr("Particles.Velocity")

        @ti.func
        def body(i):
            delta = P[i] - origin(i)
            d = delta.norm()
            if d > 1e-4:
                f = 1.0
                if ti.static(bounded):
                    r = radius(i)
                    f = ti.pow(ti.max(1.0 - d / r, 0.0), exponent(i)) if d < r else 0.0
                V[i] += speed(i) * (delta / d) * f
        return Piece(body)
