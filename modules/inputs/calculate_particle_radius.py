"""Helper input `calculate_particle_radius`: a collision radius from Scale and the mesh.

    {"calculate_particle_radius": {"method": "minimum_axis", "mesh_dimensions": [2, 2, 2]}}

radius = 0.5 * reduce(Scale * mesh_dimensions), reduce = min, max or mean over the axes
(Niagara's "Calculate Particle Radius" dynamic input).
"""

from dataclasses import dataclass
from typing import Literal

from pydantic import BaseModel, ConfigDict

from .._base import FLOAT, VEC3
from .._ti import ti
from . import Helper, vec_from


class _Args(BaseModel):
    model_config = ConfigDict(extra="forbid")
    method: Literal["minimum_axis", "maximum_axis", "average_axis"] = "minimum_axis"
    mesh_dimensions: tuple[float, float, float] = (2.0, 2.0, 2.0)


@dataclass(frozen=True)
class CalculateParticleRadius(Helper):
    args: dict

    key = "calculate_particle_radius"
    gives = frozenset({FLOAT})
    summary = "a collision radius from Scale and the mesh's dimensions"
    needs = {"Particles.Scale": VEC3}

    Args = _Args

    @classmethod
    def normalize(cls, a) -> dict:
        return {"method": a.method, "mesh_dimensions": tuple(a.mesh_dimensions)}

    def params(self, path):
        return [(path + ".mesh_dimensions", list(self.args["mesh_dimensions"]))]

    def compile(self, kind, ctx, path):
        args = self.args
        base = ctx.param(list(args["mesh_dimensions"]), path + ".mesh_dimensions")
        dims = vec_from(ctx.params, base, 3)
        S = ctx.reader("Particles.Scale")
        method = args["method"]

        @ti.func
        def radius(i):
            e = S(i) * dims()
            r = 0.0
            if ti.static(method == "minimum_axis"):
                r = ti.min(e[0], e[1], e[2])
            elif ti.static(method == "maximum_axis"):
                r = ti.max(e[0], e[1], e[2])
            else:
                r = (e[0] + e[1] + e[2]) / 3.0
            return 0.5 * r
        return radius
