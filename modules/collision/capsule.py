"""Capsules (the segment a-b swept by `radius`): the sphere about the segment's point
closest to the particle, an obstacle or (`inside`) a container."""

from pydantic import Field

from ..api import func, ti
from ._shape import Kit, Shape, ball_contact, side_of


class Capsule(Shape):
    key, order = "capsules", 40
    doc = "capsules [{a, b, radius, inside}]"

    a: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """one end of the axis segment, cm"""
    b: tuple[float, float, float] = (0.0, 0.0, 100.0)
    """the other end, cm"""
    radius: float = Field(20.0, gt=0)
    """cm"""
    inside: bool = False
    """false: an obstacle particles stay out of; true: a container they stay in"""

    def values(self) -> list[float]:
        """a, b, radius: 7 numbers."""
        return [*self.a, *self.b, self.radius]

    def contact(self, kit: Kit):
        a_, b_, big_, P = kit.param(0, 3), kit.param(3, 3), kit.param(6, 1), kit.position
        ball = ball_contact(kit.respond, side_of(self))

        @ti.func
        def contact(i, r, h):
            ball(i, P[i] - segment_point(P[i], a_(), b_()), big_(), r, h)
        return contact

@func
def segment_point(x, a, b):
    """The point of the segment a-b closest to x."""
    ab = b - a
    t = ti.math.clamp((x - a).dot(ab) / ti.max(ab.dot(ab), 1e-12), 0.0, 1.0)
    return a + t * ab
