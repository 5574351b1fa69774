"""The collider-shape protocol of `collision`, its registry, and the geometry the shapes
share (quaternion frames, polar coordinates, the ball and thin-sheet contacts).

A shape is a pydantic model of one collider's JSON (an item of its list input, `key`)
that also builds its contact: defining a subclass that sets `key` registers it, and
`collision` gains the input. A plugin adds one the same way, from a file imported by an
entry point in the group `takifx.colliders` (docs/modules.md, "Adding a collider shape").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, ClassVar

from pydantic import BaseModel, ConfigDict

from .._registry import registering
from ..api import func, ti

SHAPES: dict[str, type["Shape"]] = {}
_LISTENERS: list[Callable[[], None]] = []  # called after every (un)registration


@dataclass(frozen=True)
class Kit:
    """What a shape's `contact` builds with, for one collider."""

    param: Callable[[int, int], Callable]
    """param(offset, n): a kernel-side read of n of the collider's `values()` from offset
    (live-editable; a scalar when n == 1)"""
    position: Any
    """the Particles.Position field: read it at every contact, since each one moves it"""
    respond: Callable
    """ti.func(i, depth, n, r, h): particle i out along the unit normal n by depth, then
    restitution and friction (the collision module's response; h = dt)"""
    ctx: Any
    """the module's context, for data read at load (`ctx.table`)"""

    def frame(self, dims: int) -> tuple[Callable, Callable, Callable]:
        """The reads of a collider whose values are a center, `dims` shape numbers and a
        unit quaternion."""
        return self.param(0, 3), self.param(3, dims), self.param(3 + dims, 4)


class Shape(BaseModel):
    """Base of every collider shape. A subclass sets `key` (the input of `collision` that
    lists colliders of this shape: a public name, as a module's), `order` and `doc`, its
    fields (one collider's JSON), `values` and `contact`."""

    model_config = ConfigDict(extra="forbid")

    key: ClassVar[str]
    order: ClassVar[int] = 100
    """where its colliders meet a particle in the pass, and its input in the schema (the
    built-ins 10..90, in tens)"""
    doc: ClassVar[str] = ""
    """the input's tooltip"""
    source: ClassVar[str] = "built-in"

    @classmethod
    def __pydantic_init_subclass__(cls, **kw: Any) -> None:
        super().__pydantic_init_subclass__(**kw)
        if "key" in cls.__dict__:
            with registering(SHAPES, cls.key, cls, "collider shape") as source:
                cls.source = source
            for listener in _LISTENERS:
                listener()

    @classmethod
    def first(cls) -> list["Shape"]:
        """The input's value where a call does not give it."""
        return []

    def values(self) -> list[float]:
        """The collider's numbers in the emitter's parameter block (live-editable)."""
        return []

    def structure(self) -> Any:
        """What else of the collider its compiled code depends on (a file's digest; by
        default its side, where it has an `inside`): an edit of it recompiles."""
        return getattr(self, "inside", ())

    def files(self) -> list[str]:
        """Paths of the files it reads, relative to the graph file (as a module's)."""
        return []

    def read_files(self, paths: dict[str, Any]) -> str | None:
        """Read `files()` at load ({path as written: resolved Path}); a problem, or None."""
        return None

    def contact(self, kit: Kit) -> Callable:
        """The ti.func(i, r, h) meeting particle i (radius r; h = dt) with this collider:
        kit.respond at each contact it finds."""
        raise NotImplementedError


def shapes() -> list[type[Shape]]:
    """The registered shapes in the order their colliders meet a particle."""
    return sorted(SHAPES.values(), key=lambda s: (s.order, s.key))


def on_register(listener: Callable[[], None]) -> None:
    _LISTENERS.append(listener)


def forget(key: str) -> None:
    """Unregister shape `key` (tests that register one of their own)."""
    SHAPES.pop(key, None)
    for listener in _LISTENERS:
        listener()


def unit_quaternion(q) -> list[float]:
    norm = sum(x * x for x in q) ** 0.5 or 1.0
    return [x / norm for x in q]


def side_of(shape: Any) -> float:
    """+1 for a container (`inside`), -1 for an obstacle: compiled in."""
    return 1.0 if shape.inside else -1.0


@func
def conjugate(q):
    return ti.Vector([-q[0], -q[1], -q[2], q[3]])


@func
def rotate(q, x):
    """x turned by the unit quaternion q [x, y, z, w]."""
    u = ti.Vector([q[0], q[1], q[2]])
    t = 2.0 * u.cross(x)
    return x + q[3] * t + u.cross(t)


@func
def polar(p):
    """The distance of p from the z axis and the unit radial direction to it (x on the
    axis)."""
    rho = ti.sqrt(p[0] * p[0] + p[1] * p[1])
    radial = ti.Vector([1.0, 0.0, 0.0])
    if rho > 1e-9:
        radial = ti.Vector([p[0] / rho, p[1] / rho, 0.0])
    return rho, radial


def ball_contact(respond: Callable, side: float) -> Callable:
    """ti.func(i, delta, big, r, h): particle i, a sphere of radius r at `delta` from the
    centre of a ball of radius `big`, against the ball's surface, at the plane tangent to
    it. side -1 (an obstacle): depth = big + r - d; +1 (a container): d - big + r; along
    -side delta / d (d = |delta| > 1e-6: the centre has no normal)."""

    @ti.func
    def contact(i, delta, big, r, h):
        d = delta.norm()
        if d > 1e-6:
            depth = side * (d - big) + r
            if depth > 0.0:
                respond(i, depth, -side * delta / d, r, h)
    return contact


def sheet_contact(kit: Kit, nearest: Callable) -> Callable:
    """The contact of a thin sheet in its frame (center, 3 shape numbers, quaternion at
    values 0, 3, 6), given nearest(p, shape) -> (its point closest to p, the normal for
    a centre on it): depth r - |p - near| along p - near, from either side, so its rims
    are rounded."""
    c_, shape_, q_ = kit.frame(3)
    P, respond = kit.position, kit.respond

    @ti.func
    def contact(i, r, h):
        q = q_()
        local = rotate(conjugate(q), P[i] - c_())
        near, on = nearest(local, shape_())
        delta = local - near
        d = delta.norm()
        if d < r:
            n = on
            if d > 1e-6:
                n = delta / d
            respond(i, r - d, rotate(q, n), r, h)
    return contact


def solid_contact(kit: Kit, distance: Callable, dims: int) -> Callable:
    """The contact of an oriented solid obstacle (center, `dims` shape numbers,
    quaternion at values 0, 3, 3 + dims), given distance(p, shape) -> (signed distance,
    unit gradient) in its frame: depth r - s along the gradient."""
    c_, shape_, q_ = kit.frame(dims)
    P, respond = kit.position, kit.respond

    @ti.func
    def contact(i, r, h):
        q = q_()
        s, g = distance(rotate(conjugate(q), P[i] - c_()), shape_())
        if r - s > 0.0:
            respond(i, r - s, rotate(q, g), r, h)
    return contact
