"""Helper input `random_cone`: a random vector in a cone, for sprays and fountains.

    {"random_cone": {"axis": [0, 0, 1], "angle": 15, "speed": [400, 600]}}

Directions are uniform over the spherical cap of half-angle `angle` degrees about
`axis`; the length is uniform in `speed` ([lo, hi], or one number).
"""

import math
from dataclasses import dataclass

from pydantic import BaseModel, ConfigDict, Field
from pydantic_core import PydanticCustomError

from .._base import VEC3
from .._ti import ti
from . import Helper, vec_from


class _Args(BaseModel):
    model_config = ConfigDict(extra="forbid")
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    angle: float = Field(15.0, ge=0.0, le=180.0)
    speed: tuple[float, float] | float = 100.0


@dataclass(frozen=True)
class RandomCone(Helper):
    args: dict

    key = "random_cone"
    gives = frozenset({VEC3})
    summary = "a random vector in a cone (sprays, fountains)"

    Args = _Args

    @classmethod
    def normalize(cls, a) -> dict:
        n = math.sqrt(sum(x * x for x in a.axis))
        if n < 1e-9:
            raise PydanticCustomError("takifx", "random_cone.axis: must not be zero")
        speed = a.speed if isinstance(a.speed, tuple) else (a.speed, a.speed)
        return {"axis": tuple(x / n for x in a.axis), "angle": float(a.angle),
                "speed": tuple(map(float, speed))}

    def params(self, path):
        a = self.args
        return [(path, [*a["axis"], a["angle"], *a["speed"]])]

    def compile(self, kind, ctx, path):
        args = self.args
        base = ctx.param([*args["axis"], args["angle"], *args["speed"]], path)
        axis, block = vec_from(ctx.params, base, 3), ctx.params
        u0, u1, u2 = (ctx.uniform(f"{path}#{k}") for k in range(3))

        @ti.func
        def cone(i):
            a = axis()
            cos_max = ti.cos(block.field[base + 3] * (math.pi / 180.0))
            z = 1.0 - u0(i) * (1.0 - cos_max)
            phi = 2.0 * math.pi * u1(i)
            s = ti.sqrt(ti.max(1.0 - z * z, 0.0))
            # An orthonormal frame around the axis (Duff et al. 2017, branchless ONB).
            sign = 1.0 if a[2] >= 0.0 else -1.0
            b0 = -1.0 / (sign + a[2])
            b1 = a[0] * a[1] * b0
            t = ti.Vector([1.0 + sign * a[0] * a[0] * b0, sign * b1, -sign * a[0]], dt=ti.f32)
            bt = ti.Vector([b1, sign + a[1] * a[1] * b0, -a[1]], dt=ti.f32)
            speed = block.field[base + 4] + (block.field[base + 5] - block.field[base + 4]) * u2(i)
            return speed * (s * ti.cos(phi) * t + s * ti.sin(phi) * bt + z * a)
        return cone
