"""Point Attraction Force: pulls toward `position` inside `radius`.

F += strength * (position - x)/d * (1 - d/radius)^falloff_exponent, for 1e-4 < d < radius.
"""

from typing import Annotated

from .api import PARTICLE_UPDATE, VEC3, Float, Lit, Module, ModuleInputs, Piece, Range, Vec3, ti


class PointAttractionForce(Module):
    name = "point_attraction_force"
    stages = frozenset({PARTICLE_UPDATE})
    summary = "force toward a point, with radius and falloff"
    reads = {"Particles.Position": VEC3}
    optional_reads = {"Particles.PhysicsForce": VEC3}
    writes = {"Particles.PhysicsForce": VEC3}

    class Inputs(ModuleInputs):
        strength: Float = Lit(100.0)
        """force magnitude (kg cm/s^2)"""
        position: Vec3 = Lit((0.0, 0.0, 0.0))
        """attractor, cm"""
        radius: Annotated[Float, Range(gt=0)] = Lit(100.0)
        """no force beyond this distance, cm"""
        falloff_exponent: Annotated[Float, Range(ge=0)] = Lit(0.0)
        """0: constant inside the radius"""

    def build(self, ctx) -> Piece:
        strength, pos = ctx.input("strength"), ctx.input("position")
        radius, falloff = ctx.input("radius"), ctx.input("falloff_exponent")
        P, F = ctx.attr("Particles.Position"), ctx.attr("Particles.PhysicsForce")

        @ti.func
        def body(i):
            delta = pos(i) - P[i]
            d = delta.norm()
            r = radius(i)
            if 1e-4 < d and d < r:
                F[i] += strength(i) * (delta / d) * ti.pow(1.0 - d / r, falloff(i))
        return Piece(body)
