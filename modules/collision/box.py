"""Oriented boxes (half extents h about `center`, turned by the quaternion
`orientation`).

An obstacle is met by its signed distance s (negative inside) and gradient g in the
box's frame (q = |p| - h; outside: g = sign(p) max(q, 0)/|max(q, 0)|, inside: the axis
of the largest q): depth = r - s along g. A container (`inside`; an open-topped bin is a
box container with a plane) is the six planes of its faces: each face the particle
reaches (depth = |p_a| - h_a + r along -sign(p_a) on axis a) is a contact of its own, x,
then y, then z, so a grain in a corner or on an edge meets every wall it presses on in
one pass (with only the nearest face, grains wedged on a bed's edges kept their
velocity into the other wall, and never read as at rest).
"""

from ..api import func, ti
from ._shape import Kit, Shape, conjugate, rotate, solid_contact, unit_quaternion


class Box(Shape):
    key, order = "boxes", 30
    doc = "oriented boxes [{center, size, orientation, inside}]"

    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """cm"""
    size: tuple[float, float, float] = (100.0, 100.0, 100.0)
    """edge lengths, cm"""
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    """quaternion [x, y, z, w] turning the box (normalised)"""
    inside: bool = False
    """false: an obstacle particles stay out of; true: a container they stay in"""

    def values(self) -> list[float]:
        """center, half extents, unit quaternion: 10 numbers."""
        return [*self.center, *(x / 2 for x in self.size), *unit_quaternion(self.orientation)]

    def contact(self, kit: Kit):
        if not self.inside:
            return solid_contact(kit, box_distance, 3)
        c_, half_, q_ = kit.frame(3)
        P, respond = kit.position, kit.respond

        @ti.func
        def contact(i, r, h):  # each face it reaches, x, y, z: a plane contact each
            c, half, q = c_(), half_(), q_()
            for a in ti.static(range(3)):
                local = rotate(conjugate(q), P[i] - c)
                depth = ti.abs(local[a]) - half[a] + r
                if depth > 0.0:
                    g = ti.Vector([0.0, 0.0, 0.0])
                    g[a] = 1.0 if local[a] >= 0.0 else -1.0
                    respond(i, depth, -rotate(q, g), r, h)
        return contact


@func
def box_distance(p, half):
    """Signed distance and unit gradient of a box of half extents `half` at the origin
    (the box's frame)."""
    q = ti.abs(p) - half
    out = ti.max(q, 0.0)
    lo = out.norm()
    s = 0.0
    g = ti.Vector([0.0, 0.0, 0.0])
    sign = ti.Vector([1.0 if p[a] >= 0.0 else -1.0 for a in ti.static(range(3))])
    if lo > 0.0:
        s = lo
        g = sign * out / lo
    else:
        a = 0
        if q[1] > q[a]:
            a = 1
        if q[2] > q[a]:
            a = 2
        s = q[a]
        g[a] = sign[a]
    return s, g

