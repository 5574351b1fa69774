"""Align to Velocity: MeshOrientation turns the mesh's `mesh_axis` onto the direction of
Velocity (the shortest arc: q = normalise((a × v̂, 1 + a·v̂)); a half turn about an axis
perpendicular to a when v̂ = -a). Below `min_speed` the orientation is left as it was."""

from typing import Annotated

from .api import PARTICLE_UPDATE, VEC3, VEC4, Float, Lit, Module, ModuleInputs, Piece, Range, Vec3, ti


class AlignToVelocity(Module):
    name = "align_to_velocity"
    stages = frozenset({PARTICLE_UPDATE})
    summary = "MeshOrientation pointing a mesh axis along Velocity (sparks, arrows)"
    reads = {"Particles.Velocity": VEC3}
    optional_reads = {"Particles.MeshOrientation": VEC4}
    writes = {"Particles.MeshOrientation": VEC4}

    class Inputs(ModuleInputs):
        mesh_axis: Vec3 = Lit((1.0, 0.0, 0.0))
        """the mesh's forward axis (normalised)"""
        min_speed: Annotated[Float, Range(ge=0)] = Lit(1e-3)
        """cm/s; slower particles keep their orientation"""

    def build(self, ctx) -> Piece:
        axis, slow = ctx.input("mesh_axis"), ctx.input("min_speed")
        V, Q = ctx.attr("Particles.Velocity"), ctx.attr("Particles.MeshOrientation")

        @ti.func
        def body(i):
            v, a = V[i], axis(i)
            speed, la = v.norm(), a.norm()
            if speed > slow(i) and la > 1e-12:
                d, a = v / speed, a / la
                c = a.cross(d)
                w = 1.0 + a.dot(d)
                if w < 1e-6:  # opposite: a half turn about any axis perpendicular to a
                    c = a.cross(ti.Vector([1.0, 0.0, 0.0]))
                    if c.norm() < 1e-3:
                        c = a.cross(ti.Vector([0.0, 1.0, 0.0]))
                    w = 0.0
                q = ti.Vector([c[0], c[1], c[2], w])
                Q[i] = q / q.norm()
        return Piece(body)
