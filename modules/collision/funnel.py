"""Funnels: the open lateral surface of a cone frustum, thin and collided from both
sides as a rectangle is, `bottom_radius` at local z = -height/2 and `top_radius` at
+height/2 about `center`, its axis turned by `orientation` (equal radii make an open
tube). The closest point is that of its meridian segment, turned to the particle's
azimuth; a centre on the wall is pushed outward. A hopper is a funnel."""

from pydantic import Field

from ..api import func, ti
from ._shape import Kit, Shape, polar, sheet_contact, unit_quaternion


class Funnel(Shape):
    key, order = "funnels", 80
    doc = "open cone frustums or tubes, thin [{center, top_radius, bottom_radius, height, orientation}]"

    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """cm"""
    top_radius: float = Field(50.0, ge=0)
    """at local z = +height/2, cm"""
    bottom_radius: float = Field(10.0, ge=0)
    """at local z = -height/2 (a hopper's orifice), cm"""
    height: float = Field(50.0, gt=0)
    """along its axis (local z), cm"""
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    """quaternion [x, y, z, w] turning the axis"""

    def values(self) -> list[float]:
        """center, bottom radius, top radius, half height, unit quaternion: 10 numbers."""
        return [*self.center, self.bottom_radius, self.top_radius, self.height / 2,
                *unit_quaternion(self.orientation)]

    def contact(self, kit: Kit):
        return sheet_contact(kit, funnel_point)


@func
def funnel_point(p, shape):
    """The point of the funnel (its frame; shape: bottom radius, top radius, half
    height) closest to p, on the meridian segment (rb, -h)..(rt, +h) in (rho, z), and
    its outward normal there for a centre on it."""
    rho, radial = polar(p)
    a = ti.Vector([shape[0], -shape[2]])
    ab = ti.Vector([shape[1] - shape[0], 2.0 * shape[2]])
    t = ti.math.clamp((ti.Vector([rho, p[2]]) - a).dot(ab) / ab.dot(ab), 0.0, 1.0)
    m = a + t * ab
    q = m[0] * radial + ti.Vector([0.0, 0.0, m[1]])
    return q, (ab[1] * radial - ti.Vector([0.0, 0.0, ab[0]])).normalized()
