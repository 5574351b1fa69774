"""Infinite planes: a particle whose centre is closer than its radius r to the plane
through `point` of unit normal n is projected out along n (depth = r - (x - point).n)."""

from ..api import func, ti
from ._shape import Kit, Shape


class Plane(Shape):
    key, order = "planes", 10
    doc = "infinite planes [{normal, point}]"

    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    """points out of the solid side"""
    point: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """any point on the plane, cm"""

    @classmethod
    def first(cls) -> list[Shape]:
        return [cls()]  # the ground

    def values(self) -> list[float]:
        """unit normal, point: 6 numbers."""
        norm = sum(x * x for x in self.normal) ** 0.5 or 1.0
        return [x / norm for x in self.normal] + list(self.point)

    def contact(self, kit: Kit):
        n_, q_ = kit.param(0, 3), kit.param(3, 3)
        P, respond = kit.position, kit.respond

        @ti.func
        def contact(i, r, h):
            n = n_()
            depth = plane_depth(P[i], r, n, q_())
            if depth > 0.0:
                respond(i, depth, n, r, h)
        return contact


@func
def plane_depth(x, r, n, q):
    """How far a sphere of radius r at x reaches through the plane through q of unit
    normal n."""
    return r - (x - q).dot(n)
