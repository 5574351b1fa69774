"""Collision: spheres of CollisionRadius against infinite planes, analytic shapes and
closed meshes (an obstacle, or with `inside` a bowl or silo that holds particles in),
with restitution and friction.

For each plane (unit normal n through `point`), a particle whose centre is closer than
its radius r (0 where the emitter has no CollisionRadius) is projected out along n. A
sphere of `radius` R about `center` is, at the particle, the plane tangent to it: for
an obstacle depth = R + r - d with n = (x - c)/d, inside it depth = d - (R - r) with
n = -(x - c)/d (d = |x - c| > 1e-6). A box (half extents h about `center`, turned by the
quaternion `orientation`) likewise, by its signed distance s (negative inside) and its
gradient g in the box's frame (q = |p| - h; outside: g = sign(p) max(q, 0)/|max(q, 0)|,
inside: the axis of the largest q): an obstacle has depth = r - s along g. A container
(`inside`; an open-topped bin is a box container with a plane) is the six planes of its
faces: each face the particle reaches (depth = |p_a| - h_a + r along -sign(p_a) on axis
a) is a plane contact of its own, x, then y, then z, so a grain in a corner or on an
edge meets every wall it presses on in one pass. (With only the nearest face, as
before, the other wall never took the grain's velocity into it: grains wedged on a
bed's edges reported up to 11 cm/s, standing still.)
A capsule (the segment a–b swept by `radius`) is the sphere about the segment's point
closest to the particle. A cylinder (`radius`, `height` along its axis z turned by
`orientation`, about `center`; closed caps) has, in its frame, q = (|p.xy| - R,
|p.z| - H/2): outside s = |max(q, 0)| with the gradient of the rim, side or cap; inside
s = max(q) with the nearer of the side and the cap. An obstacle as a box's; a container
is its side (depth = rho - R + r, radially in) and then its cap (|z| - H/2 + r), each a
plane contact as a box container's faces (a silo is a cylinder container taller than
its fill).
Thin sheets, collided from both sides, each in its local xy plane turned by
`orientation`: a rectangle (`size` w x h about `center`), a disc (`radius`, with an
orifice of `hole_radius`) and a funnel (the open lateral surface of a cone frustum:
`bottom_radius` at z = -height/2, `top_radius` at +height/2; equal radii make an open
tube). For each, q is the sheet's point closest to the particle (for the funnel, the
closest point of its meridian segment, turned to the particle's azimuth): with
d = |x - q|, depth = r - d along (x - q)/d — the rims (an orifice's edge) are rounded
contacts. A centre exactly on the sheet is pushed along its normal (local +z; a
funnel's outward). A particle that crosses a sheet within one step passes through:
keep speed * dt / substeps below the particle radius. A silo is a tube over a disc
with an orifice; a hopper a funnel.
A mesh (`file`: a closed OBJ, PLY, STL or glTF, read with trimesh at load, relative to
the graph's file and confined to its folder) is placed at offset + orientation *
(scale * p). Its signed distance field is baked once per process (`_sdf.py`: exact
within two voxels of the surface, `resolution` voxels along the longest side, the sign
by ray parity) and s is trilinear in it with the gradient of that interpolation
(beyond the field's box, 3 voxels past the mesh: the edge value plus the distance out);
then as a box obstacle (depth = r - s along g), or (`inside`) a container by its nearest
surface only (depth = s + r along -g: a field has no faces, so in a mesh's sharp inner
corners a grain meets one wall per pass). Features finer than a voxel are
rounded; a mesh with holes is a load problem (it has no inside).
If it moves into the plane (v.n < 0) the normal velocity becomes -restitution * v.n
(0 when it approaches slower than `bounce_threshold`, 20 cm/s by default as PhysX's
bounce threshold: without it a resting particle left every frame at restitution * g dt
upward, and a settled heap never read as at rest; at frame rates under ~50 fps raise
it to 2 g dt),
and Coulomb friction acts on the tangential velocity vt with the normal velocity
change dvn = (1 + restitution) |v.n| (the plane is an infinite mass): it sticks
(vt = 0) when |vt| < static_friction * dvn, else |vt| loses kinetic_friction * dvn.
The position takes the same tangential change times dt, so a sliding particle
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

In a simulation stage after pbd_particle_collision (same stage), the planes join the
PBD iterations: the ground holds a stack instead of being pushed through between frames.
"""

from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator
from pydantic_core import PydanticCustomError

from .api import (
    FLOAT,
    PARTICLE_UPDATE,
    SIMULATION_STAGE,
    VEC3,
    Float,
    Lit,
    Module,
    ModuleInputs,
    Piece,
    Range,
    func,
    ti,
    vec_from,
)


class Plane(BaseModel):
    model_config = ConfigDict(extra="forbid")
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    """points out of the solid side"""
    point: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """any point on the plane, cm"""


class Sphere(BaseModel):
    model_config = ConfigDict(extra="forbid")
    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """cm"""
    radius: float = Field(100.0, gt=0)
    """cm"""
    inside: bool = False
    """false: an obstacle particles stay out of; true: a container they stay in"""


class Box(BaseModel):
    model_config = ConfigDict(extra="forbid")
    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """cm"""
    size: tuple[float, float, float] = (100.0, 100.0, 100.0)
    """edge lengths, cm"""
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    """quaternion [x, y, z, w] turning the box (normalised)"""
    inside: bool = False
    """false: an obstacle particles stay out of; true: a container they stay in"""


class Capsule(BaseModel):
    model_config = ConfigDict(extra="forbid")
    a: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """one end of the axis segment, cm"""
    b: tuple[float, float, float] = (0.0, 0.0, 100.0)
    """the other end, cm"""
    radius: float = Field(20.0, gt=0)
    """cm"""
    inside: bool = False
    """false: an obstacle particles stay out of; true: a container they stay in"""


class Cylinder(BaseModel):
    model_config = ConfigDict(extra="forbid")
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


Quat = tuple[float, float, float, float]


class Rectangle(BaseModel):
    model_config = ConfigDict(extra="forbid")
    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """cm"""
    size: tuple[Annotated[float, Field(gt=0)], Annotated[float, Field(gt=0)]] = (100.0, 100.0)
    """edge lengths along its local x and y, cm"""
    orientation: Quat = (0.0, 0.0, 0.0, 1.0)
    """quaternion [x, y, z, w] turning it (its normal is local z)"""


class Disc(BaseModel):
    model_config = ConfigDict(extra="forbid")
    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """cm"""
    radius: float = Field(50.0, gt=0)
    """cm"""
    hole_radius: float = Field(0.0, ge=0)
    """an orifice about the centre, cm (0: none); less than radius"""
    orientation: Quat = (0.0, 0.0, 0.0, 1.0)
    """quaternion [x, y, z, w] turning it (its normal is local z)"""

    @model_validator(mode="after")
    def _hole_inside(self):
        if self.hole_radius >= self.radius:
            raise PydanticCustomError("takifx", "hole_radius {h} must be less than radius {r}",
                                      {"h": self.hole_radius, "r": self.radius})
        return self


class Funnel(BaseModel):
    model_config = ConfigDict(extra="forbid")
    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """cm"""
    top_radius: float = Field(50.0, ge=0)
    """at local z = +height/2, cm"""
    bottom_radius: float = Field(10.0, ge=0)
    """at local z = -height/2 (a hopper's orifice), cm"""
    height: float = Field(50.0, gt=0)
    """along its axis (local z), cm"""
    orientation: Quat = (0.0, 0.0, 0.0, 1.0)
    """quaternion [x, y, z, w] turning the axis"""


class MeshCollider(BaseModel):
    model_config = ConfigDict(extra="forbid")
    file: str
    """a closed mesh: OBJ, PLY, STL or glTF, relative to the graph file"""
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """where the mesh's origin goes, cm"""
    scale: float = Field(1.0, gt=0)
    """mesh units to cm"""
    orientation: Quat = (0.0, 0.0, 0.0, 1.0)
    """quaternion [x, y, z, w] turning the mesh about its origin"""
    inside: bool = False
    """false: an obstacle particles stay out of; true: a container they stay in"""
    resolution: int = Field(48, ge=8, le=192)
    """voxels of the baked distance field along the mesh's longest side"""


class TurningSpheres(Module):
    """The inputs `rolling` (bool) and `rolling_resistance` shared by the contact modules:
    with rolling they read RotationalInertia and write AngularVelocity; a resistance
    without rolling would be inert, so it is a load problem."""

    @classmethod
    def parse(cls, raw):
        inputs, errors = super().parse(raw)
        if inputs is not None and not inputs.rolling and not (
                isinstance(inputs.rolling_resistance, Lit) and inputs.rolling_resistance.value == 0.0):
            return None, [(("rolling_resistance",), "acts on turning spheres only: set "
                           "\"rolling\": true, or remove it", "takifx")]
        return inputs, errors

    def read_set(self) -> dict[str, str]:
        turning = {"Particles.RotationalInertia": FLOAT} if self.inputs.rolling else {}
        return {**self.reads, **turning}

    def write_set(self) -> dict[str, str]:
        turning = {"Particles.AngularVelocity": VEC3} if self.inputs.rolling else {}
        return {**self.writes, **turning}


class Collision(TurningSpheres):
    name = "collision"
    stages = frozenset({PARTICLE_UPDATE, SIMULATION_STAGE})
    summary = ("collide with planes, spheres, boxes, capsules, cylinders, closed meshes and "
               "thin rectangles, discs and funnels: projection, restitution, friction, rolling")
    reads = {"Particles.Position": VEC3, "Particles.Velocity": VEC3}
    optional_reads = {"Particles.CollisionRadius": FLOAT, "Particles.Mass": FLOAT,
                      "Particles.AngularVelocity": VEC3}
    writes = {"Particles.Position": VEC3, "Particles.Velocity": VEC3}

    class Inputs(ModuleInputs):
        planes: list[Plane] = Field(default_factory=lambda: [Plane()])
        """infinite planes [{normal, point}]"""
        spheres: list[Sphere] = []
        """spheres [{center, radius, inside}]: obstacles, or containers with inside"""
        boxes: list[Box] = []
        """oriented boxes [{center, size, orientation, inside}]"""
        capsules: list[Capsule] = []
        """capsules [{a, b, radius, inside}]"""
        cylinders: list[Cylinder] = []
        """closed cylinders [{center, radius, height, orientation, inside}]"""
        rectangles: list[Rectangle] = []
        """finite planes, thin and two-sided [{center, size, orientation}]"""
        discs: list[Disc] = []
        """thin discs, with an orifice of hole_radius [{center, radius, hole_radius, orientation}]"""
        funnels: list[Funnel] = []
        """open cone frustums or tubes, thin [{center, top_radius, bottom_radius, height, orientation}]"""
        meshes: list[MeshCollider] = []
        """closed meshes by a baked distance field [{file, offset, scale, orientation, inside, resolution}]"""
        restitution: Annotated[Float, Range(ge=0, le=1)] = Lit(0.0)
        """0: no bounce, 1: elastic"""
        bounce_threshold: Annotated[Float, Range(ge=0)] = Lit(20.0)
        """cm/s: slower approaches do not bounce (PhysX's 0.2 m/s; resting particles rest)"""
        static_friction: Annotated[Float, Range(ge=0)] = Lit(0.0)
        """Coulomb static coefficient"""
        kinetic_friction: Annotated[Float, Range(ge=0)] = Lit(0.0)
        """Coulomb kinetic coefficient"""
        rolling: bool = False
        """spheres turn: friction spins Particles.AngularVelocity through RotationalInertia"""
        rolling_resistance: Annotated[Float, Range(ge=0)] = Lit(0.0)
        """mu_r of the torque mu_r r N against rolling and spin (needs rolling; 0.001 steel..0.3 sand)"""

    _meshes: list = []  # per mesh collider: its triangles and their digest, read at load

    def files(self) -> list[tuple[tuple, str]]:
        return [(("meshes", k, "file"), m.file) for k, m in enumerate(self.inputs.meshes)]

    def read_files(self, paths) -> str | None:
        from .static_mesh_location import mesh_triangles, read_mesh

        self._meshes = []
        for m in self.inputs.meshes:
            try:
                mesh = read_mesh(paths[m.file])
            except ValueError as e:
                return f"{m.file!r}: {e}"
            if not mesh.is_watertight:
                return (f"{m.file!r}: a mesh collider needs a closed mesh (this one has holes or "
                        "open edges, so it has no inside)")
            self._meshes.append(mesh_triangles(mesh))
        return None

    def mesh_fields(self) -> list[tuple[np.ndarray, np.ndarray, float]]:
        """Each mesh collider's baked distance field (values, origin, voxel size), in mesh
        units; baked once per process for a mesh and resolution."""
        if len(self._meshes) != len(self.inputs.meshes):
            raise RuntimeError("collision: its mesh files were not read (the graph was not checked)")
        return [baked_field(tris, digest, m.resolution)
                for (tris, digest), m in zip(self._meshes, self.inputs.meshes)]

    def planes(self) -> list[list[float]]:
        """Unit normal and point of each plane: 6 numbers each."""
        out = []
        for pl in self.inputs.planes:
            norm = sum(x * x for x in pl.normal) ** 0.5 or 1.0
            out.append([x / norm for x in pl.normal] + list(pl.point))
        return out

    def params(self):
        return super().params() + [(f"{self.path}.planes[{k}]", v)
                                   for k, v in enumerate(self.planes())] + [
            (f"{self.path}.spheres[{k}]", [*sp.center, sp.radius])
            for k, sp in enumerate(self.inputs.spheres)] + [
            (f"{self.path}.boxes[{k}]", box_values(b)) for k, b in enumerate(self.inputs.boxes)] + [
            (f"{self.path}.capsules[{k}]", [*c.a, *c.b, c.radius])
            for k, c in enumerate(self.inputs.capsules)] + [
            (f"{self.path}.cylinders[{k}]", cylinder_values(c))
            for k, c in enumerate(self.inputs.cylinders)] + [
            (f"{self.path}.{kind}[{k}]", sheet_values(kind, x))
            for kind in SHEETS for k, x in enumerate(getattr(self.inputs, kind))] + [
            (f"{self.path}.meshes[{k}]", mesh_values(m)) for k, m in enumerate(self.inputs.meshes)]

    def structure(self):  # which side of each shape: compiled in
        return tuple(tuple(x.inside for x in getattr(self.inputs, kind))
                     for kind in ("spheres", "boxes", "capsules", "cylinders")) + (
            self.inputs.rolling, tuple(len(getattr(self.inputs, kind)) for kind in SHEETS),
            tuple((m.inside, m.resolution, digest)
                  for m, (_, digest) in zip(self.inputs.meshes, self._meshes)))

    def build(self, ctx) -> Piece:
        e, mus, muk = (ctx.input(n) for n in ("restitution", "static_friction", "kinetic_friction"))
        threshold = ctx.input("bounce_threshold")
        planes = []
        for k, values in enumerate(self.planes()):
            base = ctx.param(values, f"{self.path}.planes[{k}]")
            planes.append((vec_from(ctx.params, base, 3), vec_from(ctx.params, base + 3, 3)))
        spheres = []
        for k, sp in enumerate(self.inputs.spheres):
            base = ctx.param([*sp.center, sp.radius], f"{self.path}.spheres[{k}]")
            spheres.append((vec_from(ctx.params, base, 3), vec_from(ctx.params, base + 3, 1),
                            1.0 if sp.inside else -1.0))
        boxes = []
        for k, b in enumerate(self.inputs.boxes):
            base = ctx.param(box_values(b), f"{self.path}.boxes[{k}]")
            boxes.append((vec_from(ctx.params, base, 3), vec_from(ctx.params, base + 3, 3),
                          vec_from(ctx.params, base + 6, 4), 1.0 if b.inside else -1.0))
        capsules = []
        for k, c in enumerate(self.inputs.capsules):
            base = ctx.param([*c.a, *c.b, c.radius], f"{self.path}.capsules[{k}]")
            capsules.append((vec_from(ctx.params, base, 3), vec_from(ctx.params, base + 3, 3),
                             vec_from(ctx.params, base + 6, 1), 1.0 if c.inside else -1.0))
        cylinders = []
        for k, c in enumerate(self.inputs.cylinders):
            base = ctx.param(cylinder_values(c), f"{self.path}.cylinders[{k}]")
            cylinders.append((vec_from(ctx.params, base, 3), vec_from(ctx.params, base + 3, 2),
                              vec_from(ctx.params, base + 5, 4), 1.0 if c.inside else -1.0))
        sheets = []  # (kind, center, shape numbers, quaternion)
        for index, kind in enumerate(SHEETS):
            for k, x in enumerate(getattr(self.inputs, kind)):
                base = ctx.param(sheet_values(kind, x), f"{self.path}.{kind}[{k}]")
                sheets.append((index, vec_from(ctx.params, base, 3),
                               vec_from(ctx.params, base + 3, 3), vec_from(ctx.params, base + 6, 4)))
        meshes = []  # (offset, scale, quaternion, side, values, origin, h, dims)
        for k, (m, (values, origin, h)) in enumerate(zip(self.inputs.meshes, self.mesh_fields())):
            base = ctx.param(mesh_values(m), f"{self.path}.meshes[{k}]")
            meshes.append((vec_from(ctx.params, base, 3), vec_from(ctx.params, base + 3, 1),
                           vec_from(ctx.params, base + 4, 4), 1.0 if m.inside else -1.0,
                           ctx.table(values.reshape(-1)), [float(x) for x in origin], h,
                           values.shape))
        P, V = ctx.attr("Particles.Position"), ctx.attr("Particles.Velocity")
        radius, dt = ctx.reader("Particles.CollisionRadius"), ctx.reader("Engine.DeltaTime")
        rolling = self.inputs.rolling
        W = mass = inertia = mur = None
        if rolling:
            W, mass = ctx.attr("Particles.AngularVelocity"), ctx.reader("Particles.Mass")
            inertia, mur = ctx.reader("Particles.RotationalInertia"), ctx.input("rolling_resistance")

        @ti.func
        def cylinder_distance(p, rh):
            """Signed distance and unit gradient of a z-axis cylinder at the origin:
            rh = (radius, half height)."""
            rho = ti.sqrt(p[0] * p[0] + p[1] * p[1])
            radial = ti.Vector([1.0, 0.0, 0.0])
            if rho > 1e-9:
                radial = ti.Vector([p[0] / rho, p[1] / rho, 0.0])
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

        @ti.func
        def box_distance(p, half):
            """Signed distance and unit gradient of a box at the origin (box frame)."""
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

        @ti.func
        def field_distance(k: ti.template(), p):
            """Mesh k's signed distance and unit gradient at p (mesh units): trilinear
            between voxel centres; past them, the edge value plus the distance beyond,
            along the way out."""
            values = ti.static(meshes[k][4])
            origin = ti.Vector(meshes[k][5])
            h, dims = ti.static(meshes[k][6]), ti.static(meshes[k][7])
            top = ti.Vector([dims[0] - 1, dims[1] - 1, dims[2] - 1], dt=ti.f32)
            u = (p - origin) / h - 0.5
            uc = ti.min(ti.max(u, 0.0), top)
            base = ti.min(ti.cast(ti.floor(uc), ti.i32),
                          ti.Vector([dims[0] - 2, dims[1] - 2, dims[2] - 2]))
            f = uc - ti.cast(base, ti.f32)
            s = 0.0
            g = ti.Vector([0.0, 0.0, 0.0])
            for dx, dy, dz in ti.static(ti.ndrange(2, 2, 2)):
                v = values[((base[0] + dx) * dims[1] + base[1] + dy) * dims[2] + base[2] + dz]
                w = ti.Vector([f[0] if dx else 1.0 - f[0], f[1] if dy else 1.0 - f[1],
                               f[2] if dz else 1.0 - f[2]])
                dw = ti.Vector([1.0 if dx else -1.0, 1.0 if dy else -1.0, 1.0 if dz else -1.0])
                s += w[0] * w[1] * w[2] * v
                g += v * ti.Vector([dw[0] * w[1] * w[2], w[0] * dw[1] * w[2], w[0] * w[1] * dw[2]])
            out = (u - uc) * h
            beyond = out.norm()
            if beyond > 0.0:
                s += beyond
                g = out / beyond
            else:
                g = g / ti.max(g.norm(), 1e-30)
            return s, g

        @ti.func
        def respond(i, depth, n, r, h):
            """Out along n by depth; restitution and Coulomb friction, on the contact
            point's slip when rolling (module docstring)."""
            P[i] += depth * n
            v = V[i]
            vn = v.dot(n)
            if vn < 0.0:
                vt = v - vn * n
                bounce = e(i)
                if -vn < threshold(i):  # a resting contact: no bounce, no jitter
                    bounce = 0.0
                dvn = -(1.0 + bounce) * vn
                slip = vt
                k = 1.0  # slip change per unit velocity change
                lever = -r * n  # the contact point, from the centre
                m_over_i = 0.0
                if ti.static(rolling):
                    if inertia(i) > 0.0 and r > 0.0:
                        m_over_i = mass(i) / inertia(i)
                        k += m_over_i * r * r
                        slip = vt + W[i].cross(lever)
                sl = slip.norm()
                u = ti.Vector([0.0, 0.0, 0.0])
                if sl < mus(i) * dvn * k:
                    u = -slip / k  # sticks: the slip stops
                elif sl > 0.0:
                    u = -slip * ti.min(muk(i) * dvn / sl, 1.0 / k)
                V[i] = vt + u - bounce * vn * n
                P[i] += u * h
                if ti.static(rolling):
                    if m_over_i > 0.0:
                        w = W[i] + m_over_i * lever.cross(u)
                        s = w.norm()  # against rolling and spinning alike
                        if s > 0.0:
                            w -= w * ti.min(mur(i) * r * m_over_i * dvn / s, 1.0)
                        W[i] = w

        @ti.func
        def sheet_point(kind: ti.template(), p, shape):
            """The point of a sheet closest to p and the push for a centre on it (its
            frame): a rectangle (shape: half sizes), a disc (radius, hole), a funnel
            (bottom radius, top radius, half height)."""
            q = ti.Vector([0.0, 0.0, 0.0])
            on = ti.Vector([0.0, 0.0, 1.0])
            if ti.static(kind == 0):
                q = ti.Vector([ti.math.clamp(p[0], -shape[0], shape[0]),
                               ti.math.clamp(p[1], -shape[1], shape[1]), 0.0])
            else:
                rho = ti.sqrt(p[0] * p[0] + p[1] * p[1])
                radial = ti.Vector([1.0, 0.0, 0.0])
                if rho > 1e-9:
                    radial = ti.Vector([p[0] / rho, p[1] / rho, 0.0])
                if ti.static(kind == 1):
                    q = ti.math.clamp(rho, shape[1], shape[0]) * radial
                else:  # the meridian segment (rb, -h) .. (rt, +h) in (rho, z)
                    a = ti.Vector([shape[0], -shape[2]])
                    ab = ti.Vector([shape[1] - shape[0], 2.0 * shape[2]])
                    t = ti.math.clamp((ti.Vector([rho, p[2]]) - a).dot(ab) / ab.dot(ab), 0.0, 1.0)
                    m = a + t * ab
                    q = m[0] * radial + ti.Vector([0.0, 0.0, m[1]])
                    on = (ab[1] * radial - ti.Vector([0.0, 0.0, ab[0]])).normalized()
            return q, on

        @ti.func
        def body(i):
            r, h = radius(i), dt(i)
            for k in ti.static(range(len(planes))):
                n, q = planes[k][0](), planes[k][1]()
                depth = r - (P[i] - q).dot(n)
                if depth > 0.0:
                    respond(i, depth, n, r, h)
            for k in ti.static(range(len(spheres))):
                c, big, side = spheres[k][0](), spheres[k][1](), spheres[k][2]
                delta = P[i] - c
                d = delta.norm()
                if d > 1e-6:
                    # side -1 (obstacle): depth = R + r - d, n out; +1 (inside): d - R + r, n in
                    depth = side * (d - big) + r
                    if depth > 0.0:
                        respond(i, depth, -side * delta / d, r, h)
            for k in ti.static(range(len(boxes))):
                c, half, q = boxes[k][0](), boxes[k][1](), boxes[k][2]()
                if ti.static(boxes[k][3] > 0.0):  # a container: each face it reaches, x, y, z
                    for a in ti.static(range(3)):
                        local = rotate(conjugate(q), P[i] - c)
                        depth = ti.abs(local[a]) - half[a] + r
                        if depth > 0.0:
                            g = ti.Vector([0.0, 0.0, 0.0])
                            g[a] = 1.0 if local[a] >= 0.0 else -1.0
                            respond(i, depth, -rotate(q, g), r, h)
                else:  # an obstacle: depth r - s along the gradient
                    s, g = box_distance(rotate(conjugate(q), P[i] - c), half)
                    if r - s > 0.0:
                        respond(i, r - s, rotate(q, g), r, h)
            for k in ti.static(range(len(capsules))):
                a, b = capsules[k][0](), capsules[k][1]()
                big, side = capsules[k][2](), capsules[k][3]
                ab = b - a
                t = ti.math.clamp((P[i] - a).dot(ab) / ti.max(ab.dot(ab), 1e-12), 0.0, 1.0)
                delta = P[i] - (a + t * ab)
                d = delta.norm()
                if d > 1e-6:
                    depth = side * (d - big) + r
                    if depth > 0.0:
                        respond(i, depth, -side * delta / d, r, h)
            for k in ti.static(range(len(cylinders))):
                c, rh = cylinders[k][0](), cylinders[k][1]()
                q = cylinders[k][2]()
                if ti.static(cylinders[k][3] > 0.0):  # a container: its side, then its cap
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
                else:
                    s, g = cylinder_distance(rotate(conjugate(q), P[i] - c), rh)
                    if r - s > 0.0:
                        respond(i, r - s, rotate(q, g), r, h)
            for k in ti.static(range(len(sheets))):
                c, shape, q = sheets[k][1](), sheets[k][2](), sheets[k][3]()
                local = rotate(conjugate(q), P[i] - c)
                near, on = sheet_point(ti.static(sheets[k][0]), local, shape)
                delta = local - near
                d = delta.norm()
                if d < r:
                    n = on
                    if d > 1e-6:
                        n = delta / d
                    respond(i, r - d, rotate(q, n), r, h)
            for k in ti.static(range(len(meshes))):
                offset, scale, q, side = meshes[k][0](), meshes[k][1](), meshes[k][2](), meshes[k][3]
                local = rotate(conjugate(q), P[i] - offset) / scale
                s, g = field_distance(k, local)
                depth = side * s * scale + r
                if depth > 0.0:
                    respond(i, depth, -side * rotate(q, g), r, h)
        return Piece(body)


SHEETS = ("rectangles", "discs", "funnels")


def unit_quaternion(q) -> list[float]:
    norm = sum(x * x for x in q) ** 0.5 or 1.0
    return [x / norm for x in q]


def sheet_values(kind: str, x) -> list[float]:
    """center, three shape numbers (rectangle: half sizes, 0; disc: radius, hole, 0;
    funnel: bottom radius, top radius, half height), unit quaternion: 10 numbers."""
    shape = {"rectangles": lambda: [x.size[0] / 2, x.size[1] / 2, 0.0],
             "discs": lambda: [x.radius, x.hole_radius, 0.0],
             "funnels": lambda: [x.bottom_radius, x.top_radius, x.height / 2]}[kind]()
    return [*x.center, *shape, *unit_quaternion(x.orientation)]


def mesh_values(m: MeshCollider) -> list[float]:
    """offset, scale, unit quaternion: 8 numbers."""
    return [*m.offset, m.scale, *unit_quaternion(m.orientation)]


_BAKED: dict[tuple[str, int], tuple] = {}


def baked_field(tris: np.ndarray, digest: str, resolution: int) -> tuple:
    """The mesh's distance field at `resolution` (values, origin, h), baked in Taichi the
    first time this process asks (`_sdf`; a preview's rebuilds reuse it)."""
    key = (digest, resolution)
    if key not in _BAKED:
        from ._sdf import bake

        _BAKED[key] = bake(tris, resolution)
    return _BAKED[key]


def box_values(b: Box) -> list[float]:
    """center, half extents, unit quaternion: 10 numbers."""
    return [*b.center, *(x / 2 for x in b.size), *unit_quaternion(b.orientation)]


def cylinder_values(c: Cylinder) -> list[float]:
    """center, radius, half height, unit quaternion: 9 numbers."""
    return [*c.center, c.radius, c.height / 2, *unit_quaternion(c.orientation)]


@func
def conjugate(q):
    return ti.Vector([-q[0], -q[1], -q[2], q[3]])


@func
def rotate(q, x):
    """x turned by the unit quaternion q [x, y, z, w]."""
    u = ti.Vector([q[0], q[1], q[2]])
    t = 2.0 * u.cross(x)
    return x + q[3] * t + u.cross(t)
