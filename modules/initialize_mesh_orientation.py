"""Initialize Mesh Orientation: MeshOrientation (a quaternion [x, y, z, w]) at spawn,
`orientation` normalised, or with `randomize` a uniformly random rotation (Shoemake
1992: u1, u2, u3 uniform give (sqrt(1-u1) sin 2πu2, sqrt(1-u1) cos 2πu2,
sqrt(u1) sin 2πu3, sqrt(u1) cos 2πu3))."""

import math

from .api import PARTICLE_SPAWN, VEC4, Bool, Lit, Module, ModuleInputs, Piece, Vec4, ti


class InitializeMeshOrientation(Module):
    name = "initialize_mesh_orientation"
    stages = frozenset({PARTICLE_SPAWN})
    summary = "MeshOrientation at spawn: a given or a uniformly random rotation"
    writes = {"Particles.MeshOrientation": VEC4}

    class Inputs(ModuleInputs):
        orientation: Vec4 = Lit((0.0, 0.0, 0.0, 1.0))
        """quaternion [x, y, z, w] (normalised; all zero gives the identity)"""
        randomize: Bool = Lit(False)
        """a uniformly random rotation instead"""

    def build(self, ctx) -> Piece:
        given, rand = ctx.input("orientation"), ctx.input("randomize")
        u1, u2, u3 = (ctx.uniform(ctx.next_draw()) for _ in range(3))
        Q = ctx.attr("Particles.MeshOrientation")

        @ti.func
        def body(i):
            q = given(i)
            n = q.norm()
            q = q / n if n > 1e-12 else ti.Vector([0.0, 0.0, 0.0, 1.0])
            if rand(i):
                a, b = ti.sqrt(1.0 - u1(i)), ti.sqrt(u1(i))
                s, t = 2.0 * math.pi * u2(i), 2.0 * math.pi * u3(i)
                q = ti.Vector([a * ti.sin(s), a * ti.cos(s), b * ti.sin(t), b * ti.cos(t)])
            Q[i] = q
        return Piece(body)
