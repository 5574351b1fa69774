"""Rectangles: finite planes, thin and collided from both sides, `size` w x h about
`center` in their local xy plane turned by `orientation`. The rectangle's point q
closest to the particle is met as a ball of radius 0: depth = r - |x - q| along
(x - q)/|x - q|, so its edges are rounded; a centre exactly on it is pushed along local
+z. A particle that crosses a sheet within one step passes through: keep
speed * dt / substeps below the particle radius."""

from typing import Annotated

from pydantic import Field

from ..api import func, ti
from ._shape import Kit, Shape, sheet_contact, unit_quaternion


class Rectangle(Shape):
    key, order = "rectangles", 60
    doc = "finite planes, thin and two-sided [{center, size, orientation}]"

    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """cm"""
    size: tuple[Annotated[float, Field(gt=0)], Annotated[float, Field(gt=0)]] = (100.0, 100.0)
    """edge lengths along its local x and y, cm"""
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    """quaternion [x, y, z, w] turning it (its normal is local z)"""

    def values(self) -> list[float]:
        """center, half sizes, 0, unit quaternion: 10 numbers."""
        return [*self.center, self.size[0] / 2, self.size[1] / 2, 0.0,
                *unit_quaternion(self.orientation)]

    def contact(self, kit: Kit):
        return sheet_contact(kit, rectangle_point)


@func
def rectangle_point(p, shape):
    """The point of the rectangle of half sizes shape[0], shape[1] (its frame) closest to
    p, and the push for a centre on it."""
    q = ti.Vector([ti.math.clamp(p[0], -shape[0], shape[0]),
                   ti.math.clamp(p[1], -shape[1], shape[1]), 0.0])
    return q, ti.Vector([0.0, 0.0, 1.0])
