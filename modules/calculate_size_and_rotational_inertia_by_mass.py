"""Calculate Size and Rotational Inertia by Mass, for a solid sphere of `density`.

r = cbrt(3 Mass / (4 pi density)); Scale = 2 r / mesh_dimensions; I = 0.4 Mass r^2.
"""

import math
from typing import Annotated

from .api import FLOAT, PARTICLE_SPAWN, VEC3, Float, Lit, Module, ModuleInputs, Piece, Range, Vec3, ti


class CalculateSizeAndRotationalInertiaByMass(Module):
    name = "calculate_size_and_rotational_inertia_by_mass"
    stages = frozenset({PARTICLE_SPAWN})
    summary = "Scale and RotationalInertia of a solid sphere from Mass and density"
    reads = {"Particles.Mass": FLOAT}
    writes = {"Particles.Scale": VEC3, "Particles.RotationalInertia": FLOAT}

    class Inputs(ModuleInputs):
        density: Annotated[Float, Range(gt=0)] = Lit(0.001)
        """kg/cm^3 (0.001: water)"""
        mesh_dimensions: Annotated[Vec3, Range(gt=0)] = Lit((2.0, 2.0, 2.0))
        """size of the rendered mesh at scale 1, cm"""

    def build(self, ctx) -> Piece:
        density, dims = ctx.input("density"), ctx.input("mesh_dimensions")
        M, S = ctx.attr("Particles.Mass"), ctx.attr("Particles.Scale")
        inertia = ctx.attr("Particles.RotationalInertia")

        @ti.func
        def body(i):
            m = M[i]
            r = ti.pow(3.0 * m / (4.0 * math.pi * density(i)), 1.0 / 3.0)
            S[i] = 2.0 * r / dims(i)
            inertia[i] = 0.4 * m * r * r
        return Piece(body)
