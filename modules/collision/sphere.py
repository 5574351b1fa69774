"""Spheres of `radius` R about `center`: at the particle, the plane tangent to it. For
an obstacle depth = R + r - d with n = (x - c)/d, inside it (a bowl) depth = d - (R - r)
with n = -(x - c)/d (d = |x - c| > 1e-6)."""

from pydantic import Field

from ..api import ti
from ._shape import Kit, Shape, ball_contact, side_of


class Sphere(Shape):
    key, order = "spheres", 20
    doc = "spheres [{center, radius, inside}]: obstacles, or containers with inside"

    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """cm"""
    radius: float = Field(100.0, gt=0)
    """cm"""
    inside: bool = False
    """false: an obstacle particles stay out of; true: a container they stay in"""

    def values(self) -> list[float]:
        """center, radius: 4 numbers."""
        return [*self.center, self.radius]

    def contact(self, kit: Kit):
        c_, big_, P = kit.param(0, 3), kit.param(3, 1), kit.position
        ball = ball_contact(kit.respond, side_of(self))

        @ti.func
        def contact(i, r, h):
            ball(i, P[i] - c_(), big_(), r, h)
        return contact
