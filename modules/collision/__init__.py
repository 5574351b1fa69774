"""Collision: spheres of CollisionRadius against colliders of registered shapes (planes,
spheres, boxes, capsules, cylinders, thin rectangles, discs and funnels, closed meshes:
one file each, which says how its shape is met), with restitution and friction.

Each collider input is a list (`planes`, `spheres`, ...). A particle of radius r (0
where the emitter has no CollisionRadius) meets every collider of every shape in turn,
in the shapes' `order` (as listed above), each contact against the position the one
before left: at the particle a collider is a plane, with unit normal n out of the solid,
which the particle reaches into by `depth`. It is projected out along n by depth.

If it moves into the plane (v.n < 0) the normal velocity becomes -restitution * v.n
(0 when it approaches slower than `bounce_threshold`, 20 cm/s by default as PhysX's
bounce threshold: without it a resting particle left every frame at restitution * g dt
upward, and a settled heap never read as at rest; at frame rates under ~50 fps raise
it to 2 g dt), and Coulomb friction acts on the tangential velocity vt with the normal
velocity change dvn = (1 + restitution) |v.n| (the collider is an infinite mass): it
sticks (vt = 0) when |vt| < static_friction * dvn, else |vt| loses kinetic_friction *
dvn. The position takes the same tangential change times dt, so a sliding particle
decelerates at kinetic_friction * g and stops where the textbook says.

With `rolling` the particles are spheres that turn: friction acts on the slip of the
contact point, u = vt + w x (-r n) (w: Particles.AngularVelocity, rad/s), and its
impulse is shared between the linear and the angular velocity of a sphere of Mass m and
RotationalInertia I. A change u of the velocity changes the slip by k u, k = 1 + m r^2 /
I, so the contact sticks (slip 0) when |u| / k < static_friction * dvn; otherwise the
velocity changes by kinetic_friction * dvn against the slip (at most |u| / k), and w by
m (-r n) x du / I. A solid sphere (I = 0.4 m r^2) then rolls down a slope at
5/7 g sin(theta), and one launched sliding ends rolling at 5/7 of its speed.
rolling_resistance mu_r (needs rolling) is a torque mu_r r N against w, its rolling and
its spin about n alike (a chunk spinning in place on the ground stops too): w loses up
to mu_r r m dvn / I, so a ball rolling on flat ground decelerates at 5/7 mu_r g. A
particle with I = 0 or r = 0 slides as without rolling.

In a simulation stage after pbd_particle_collision (same stage), the colliders join the
PBD iterations: the ground holds a stack instead of being pushed through between frames.

A new shape is one file: a `Shape` subclass (`_shape.py`; docs/modules.md, "Adding a
collider shape"), here or in a plugin.
"""

import importlib
import pkgutil

from pydantic import Field, create_model

from ..api import FLOAT, PARTICLE_UPDATE, SIMULATION_STAGE, VEC3, ModuleInputs, Piece, ti, vec_from
from ._response import Response, TurningSpheres, responder
from ._shape import (
    SHAPES,
    Kit,
    Shape,
    ball_contact,
    conjugate,
    forget,
    on_register,
    polar,
    rotate,
    shapes,
    sheet_contact,
    solid_contact,
    unit_quaternion,
)

for _info in pkgutil.iter_modules(__path__):
    if not _info.name.startswith("_"):
        importlib.import_module(f"{__name__}.{_info.name}")


def inputs_model() -> type[ModuleInputs]:
    """collision's inputs: a list of colliders for each registered shape, in their order,
    then the response's."""
    colliders = {s.key: (list[s], Field(default_factory=s.first, description=s.doc)) for s in shapes()}
    response = {name: (Response.__annotations__[name], Field(f.default, description=f.description))
                for name, f in Response.model_fields.items()}
    return create_model("Inputs", __base__=ModuleInputs, __module__=__name__, **colliders, **response)


class Collision(TurningSpheres):
    name = "collision"
    stages = frozenset({PARTICLE_UPDATE, SIMULATION_STAGE})
    summary = ("collide with planes, spheres, boxes, capsules, cylinders, closed meshes and "
               "thin rectangles, discs and funnels: projection, restitution, friction, rolling")
    reads = {"Particles.Position": VEC3, "Particles.Velocity": VEC3}
    optional_reads = {"Particles.CollisionRadius": FLOAT, "Particles.Mass": FLOAT,
                      "Particles.AngularVelocity": VEC3}
    writes = {"Particles.Position": VEC3, "Particles.Velocity": VEC3}
    Inputs = inputs_model()

    def colliders(self) -> list[tuple[str, Shape]]:
        """(parameter slot, collider) of each collider, in the order they meet a particle."""
        return [(f"{self.path}.{s.key}[{k}]", c) for s in shapes()
                for k, c in enumerate(getattr(self.inputs, s.key))]

    def files(self) -> list[tuple[tuple, str]]:
        return [((s.key, k, name), path) for s in shapes()
                for k, c in enumerate(getattr(self.inputs, s.key)) for name, path in c.files()]

    def read_files(self, paths) -> str | None:
        for _, c in self.colliders():
            problem = c.read_files(paths)
            if problem:
                return problem
        return None

    def params(self):
        return super().params() + [(path, c.values()) for path, c in self.colliders() if c.values()]

    def structure(self):  # which side of each collider, its file: compiled in
        return self.inputs.rolling, tuple(
            (s.key, tuple(c.structure() for c in getattr(self.inputs, s.key))) for s in shapes())

    def build(self, ctx) -> Piece:
        respond = responder(ctx, self.inputs.rolling)
        P = ctx.attr("Particles.Position")
        contacts = []
        for path, c in self.colliders():
            values = c.values()
            kit = Kit(reader(ctx, ctx.param(values, path) if values else 0), P, respond, ctx)
            contacts.append(c.contact(kit))
        radius, dt = ctx.reader("Particles.CollisionRadius"), ctx.reader("Engine.DeltaTime")

        @ti.func
        def body(i):
            r, h = radius(i), dt(i)
            for k in ti.static(range(len(contacts))):
                contacts[k](i, r, h)
        return Piece(body)


def reader(ctx, base: int):
    """Kit.param of the collider whose numbers start at `base`."""
    return lambda offset, n: vec_from(ctx.params, base + offset, n)


on_register(lambda: setattr(Collision, "Inputs", inputs_model()))

__all__ = ["Collision", "Kit", "SHAPES", "Shape", "TurningSpheres", "ball_contact", "conjugate",
           "forget", "polar", "rotate", "shapes", "sheet_contact", "solid_contact",
           "unit_quaternion"]
