"""Discs: thin sheets of `radius` about `center` in their local xy plane turned by
`orientation`, with an orifice of `hole_radius`, collided from both sides as a
rectangle is (the rims, the orifice's edge included, are rounded contacts). A silo is a
tube (a funnel of equal radii) over a disc with an orifice."""

from pydantic import Field, model_validator
from pydantic_core import PydanticCustomError

from ..api import func, ti
from ._shape import Kit, Shape, polar, sheet_contact, unit_quaternion


class Disc(Shape):
    key, order = "discs", 70
    doc = "thin discs, with an orifice of hole_radius [{center, radius, hole_radius, orientation}]"

    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """cm"""
    radius: float = Field(50.0, gt=0)
    """cm"""
    hole_radius: float = Field(0.0, ge=0)
    """an orifice about the centre, cm (0: none); less than radius"""
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    """quaternion [x, y, z, w] turning it (its normal is local z)"""

    @model_validator(mode="after")
    def _hole_inside(self):
        if self.hole_radius >= self.radius:
            raise PydanticCustomError("takifx", "hole_radius {h} must be less than radius {r}",
                                      {"h": self.hole_radius, "r": self.radius})
        return self

    def values(self) -> list[float]:
        """center, radius, hole radius, 0, unit quaternion: 10 numbers."""
        return [*self.center, self.radius, self.hole_radius, 0.0, *unit_quaternion(self.orientation)]

    def contact(self, kit: Kit):
        return sheet_contact(kit, disc_point)


@func
def disc_point(p, shape):
    """The point of the disc of radius shape[0] with a hole of shape[1] (its frame)
    closest to p, and the push for a centre on it."""
    rho, radial = polar(p)
    return ti.math.clamp(rho, shape[1], shape[0]) * radial, ti.Vector([0.0, 0.0, 1.0])
