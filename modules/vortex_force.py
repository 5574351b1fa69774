"""Vortex Force: a swirl about an axis through `origin`, and an optional pull toward it.

With a the unit axis and r = (x - origin) - ((x - origin).a) a the particle's offset
from the axis, for |r| > 1e-4 cm:

    PhysicsForce += strength * (a x r) / |r|  -  origin_pull * r / |r|

(Niagara's Vortex Force: "vortex force amount" and "origin pull amount"; a positive
strength turns counter-clockwise seen from the axis' tip.)
"""

from .api import PARTICLE_UPDATE, VEC3, Float, Lit, Module, ModuleInputs, Piece, Vec3, ti


class VortexForce(Module):
    name = "vortex_force"
    stages = frozenset({PARTICLE_UPDATE})
    summary = "swirl about an axis (kg cm/s^2), with a pull toward the axis"
    reads = {"Particles.Position": VEC3}
    optional_reads = {"Particles.PhysicsForce": VEC3}
    writes = {"Particles.PhysicsForce": VEC3}

    class Inputs(ModuleInputs):
        strength: Float = Lit(100.0)
        """tangential force, kg cm/s^2 (negative: clockwise)"""
        axis: Vec3 = Lit((0.0, 0.0, 1.0))
        """direction of the axis (normalised; a zero axis gives no force)"""
        origin: Vec3 = Lit((0.0, 0.0, 0.0))
        """a point on the axis, cm"""
        origin_pull: Float = Lit(0.0)
        """force toward the axis, kg cm/s^2 (negative: away)"""

    def build(self, ctx) -> Piece:
        strength, axis = ctx.input("strength"), ctx.input("axis")
        origin, pull = ctx.input("origin"), ctx.input("origin_pull")
        P, F = ctx.attr("Particles.Position"), ctx.attr("Particles.PhysicsForce")

        @ti.func
        def body(i):
            a = axis(i)
            la = a.norm()
            if la > 1e-12:
                a = a / la
                d = P[i] - origin(i)
                r = d - d.dot(a) * a
                lr = r.norm()
                if lr > 1e-4:
                    u = r / lr
                    F[i] += strength(i) * a.cross(u) - pull(i) * u
        return Piece(body)
