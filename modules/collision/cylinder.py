"""Closed cylinders (`radius` R, `height` H along their axis z turned by
`orientation`, about `center`). In its frame q = (|p.xy| - R, |p.z| - H/2): outside
s = |max(q, 0)| with the gradient of the rim, side or cap; inside s = max(q) with the
nearer of the side and the cap. An obstacle is met as a box's (depth = r - s along the
gradient); a container is its side (depth = rho - R + r, radially in) and then its cap
(|z| - H/2 + r), each a plane contact as a box container's faces (a silo is a cylinder
container taller than its fill)."""

from pydantic import Field

from ..api import func, ti
from ._shape import Kit, Shape, conjugate, polar, rotate, solid_contact, unit_quaternion


class Cylinder(Shape):
    key, order = "cylinders", 50
    doc = "closed cylinders [{center, radius, height, orientation, inside}]"

    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """cm"""
    radius: float = Field(50.0, gt=0)
    """cm"""
    height: float = Field(100.0, gt=0)
    """along its axis (z, turned by orientation), cm"""
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    """quaternion [x, y, z, w] turning the axis (normalised)"""
    inside: bool = False
    """false: an obstacle particles stay out of; true: a closed can that holds them in"""

    def values(self) -> list[float]:
        """center, radius, half height, unit quaternion: 9 numbers."""
        return [*self.center, self.radius, self.height / 2, *unit_quaternion(self.orientation)]

    def contact(self, kit: Kit):
        if not self.inside:
            return solid_contact(kit, cylinder_distance, 2)
        c_, rh_, q_ = kit.frame(2)
        P, respond = kit.position, kit.respond

        @ti.func
        def contact(i, r, h):  # its side, then its cap: a plane contact each
            c, rh, q = c_(), rh_(), q_()
            local = rotate(conjugate(q), P[i] - c)
            rho = ti.sqrt(local[0] * local[0] + local[1] * local[1])
            depth = rho - rh[0] + r
            if depth > 0.0 and rho > 1e-9:
                out = ti.Vector([local[0] / rho, local[1] / rho, 0.0])
                respond(i, depth, -rotate(q, out), r, h)
            local = rotate(conjugate(q), P[i] - c)
            depth = ti.abs(local[2]) - rh[1] + r
            if depth > 0.0:
                out = ti.Vector([0.0, 0.0, 1.0 if local[2] >= 0.0 else -1.0])
                respond(i, depth, -rotate(q, out), r, h)
        return contact


@func
def cylinder_distance(p, rh):
    """Signed distance and unit gradient of a z-axis cylinder at the origin: rh = (radius,
    half height)."""
    rho, radial = polar(p)
    axial = ti.Vector([0.0, 0.0, 1.0 if p[2] >= 0.0 else -1.0])
    q0, q1 = rho - rh[0], ti.abs(p[2]) - rh[1]
    s = 0.0
    g = radial
    if q0 > 0.0 and q1 > 0.0:  # beyond the rim: the distance to the edge circle
        s = ti.sqrt(q0 * q0 + q1 * q1)
        g = (q0 * radial + q1 * axial) / s
    else:  # beside the side or above a cap, or inside: the larger of q0, q1
        s = ti.max(q0, q1)
        if q1 > q0:
            g = axial
    return s, g
