"""collision's collider shapes on their own: each built-in's `contact`, driven by a
kernel with a recording `respond`, against a numpy reference of its depth and normal;
and a shape added as one new file (the example of docs/modules.md) in a graph."""

import importlib.util
import re
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import reference as ref
from conftest import system

import takifx
from takifx.modules.api import REGISTRY, ti, vec_from
from takifx.modules.collision import SHAPES, Kit, forget, shapes

ROOT = Path(__file__).resolve().parents[2]
R = 2.0  # the particles' radius
TURN = np.array([np.sin(0.3), 0.2, 0.1, np.cos(0.3)]) / np.linalg.norm([np.sin(0.3), 0.2, 0.1, np.cos(0.3)])


def contacts(collider, points, table=None):
    """Each point's first contact with `collider` (depth, world normal; depth 0 where it
    has none) and how many it reports, from the shape's own `contact` (the particle is
    not moved: a container reports every face it reaches)."""
    from takifx.runtime import backend

    backend.init("cpu")
    n, values = len(points), collider.values()
    block = SimpleNamespace(field=ti.field(ti.f32, len(values)))
    block.field.from_numpy(np.asarray(values, np.float32))
    P = ti.Vector.field(3, ti.f32, n)
    P.from_numpy(np.asarray(points, np.float32))
    depth, normal, count = ti.field(ti.f32, n), ti.Vector.field(3, ti.f32, n), ti.field(ti.i32, n)

    @ti.func
    def record(i, d, nrm, r, h):
        if count[i] == 0:
            depth[i], normal[i] = d, nrm
        count[i] += 1

    def make_table(v):
        f = ti.field(ti.f32, len(v))
        f.from_numpy(np.asarray(v, np.float32))
        return f

    kit = Kit(lambda offset, k: vec_from(block, offset, k), P, record, SimpleNamespace(table=make_table))
    contact = collider.contact(kit)

    @ti.kernel
    def run():
        for i in range(n):
            contact(i, R, 1.0 / 60.0)
    run()
    return depth.to_numpy().astype(np.float64), normal.to_numpy().astype(np.float64), count.to_numpy()


def check(collider, points, want, touched=(0.1, 0.95)):
    """The shape's contacts against want(x) -> [(depth, normal), ...] (its contacts in
    order, numpy) at each point."""
    depth, normal, count = contacts(collider, points)
    expected = [[(d, n) for d, n in want(np.asarray(x, np.float64)) if d > 0] for x in points]
    assert [len(e) for e in expected] == count.tolist()
    hit = count > 0
    assert touched[0] * len(points) < hit.sum() < touched[1] * len(points)
    first_d = np.array([e[0][0] for e in expected if e])
    first_n = np.array([e[0][1] for e in expected if e])
    assert np.abs(depth[hit] - first_d).max() < 2e-4
    assert np.abs(normal[hit] - first_n).max() < 2e-4
    assert (depth[~hit] == 0).all()


def around(center, extent, n=200, seed=0):
    rng = np.random.default_rng(seed)
    return np.asarray(center) + rng.uniform(-1, 1, (n, 3)) * extent


def framed(c, q, sdf):
    """A world sdf(x) of a shape whose frame is at c turned by q, from its local one."""
    inv = q * [-1, -1, -1, 1]

    def at(x):
        s, g = sdf(ref.rotate(inv, x - c))
        return s, ref.rotate(q, g)
    return at


def obstacle_or_container(sdf, inside):
    """The contact of a solid by its sdf: an obstacle r - s along g, a container s + r along -g."""
    def want(x):
        s, g = sdf(x)
        return [(s + R, -g)] if inside else [(R - s, g)]
    return want


def test_plane_contact():
    from takifx.modules.collision.plane import Plane

    normal, point = np.array([0.0, 0.6, 0.8]), np.array([1.0, 2.0, 3.0])
    check(Plane(normal=tuple(normal * 5), point=tuple(point)), around(point, 6.0),
          lambda x: [(R - (x - point) @ normal, normal)])


@pytest.mark.parametrize("inside", [False, True])
def test_sphere_contact(inside):
    from takifx.modules.collision.sphere import Sphere

    c, big = np.array([2.0, -1.0, 3.0]), 10.0
    check(Sphere(center=tuple(c), radius=big, inside=inside), around(c, 14.0),
          obstacle_or_container(lambda x: (np.linalg.norm(x - c) - big, (x - c) / np.linalg.norm(x - c)),
                                inside))


@pytest.mark.parametrize("inside", [False, True])
def test_capsule_contact(inside):
    from takifx.modules.collision.capsule import Capsule

    a, b, big = np.array([-5.0, 0.0, 1.0]), np.array([6.0, 3.0, -2.0]), 4.0
    check(Capsule(a=tuple(a), b=tuple(b), radius=big, inside=inside),
          around([0.5, 1.5, -0.5], [7, 4, 4] if inside else [11, 7, 7]),
          obstacle_or_container(lambda x: ref.capsule_sdf(x, a, b, big), inside))


def test_box_obstacle_contact():
    from takifx.modules.collision.box import Box

    c, size = np.array([1.0, 2.0, -1.0]), np.array([8.0, 5.0, 6.0])
    check(Box(center=tuple(c), size=tuple(size), orientation=tuple(TURN)), around(c, size / 2 + 3),
          obstacle_or_container(framed(c, TURN, lambda p: ref.box_sdf(p, size / 2)), False))


def test_box_container_meets_each_face_it_reaches():
    from takifx.modules.collision.box import Box

    c, size = np.array([1.0, 2.0, -1.0]), np.array([12.0, 10.0, 9.0])
    inv = TURN * [-1, -1, -1, 1]

    def faces(x):
        p = ref.rotate(inv, x - c)
        return [(abs(p[a]) - size[a] / 2 + R, -ref.rotate(TURN, np.eye(3)[a] * (1.0 if p[a] >= 0 else -1.0)))
                for a in range(3)]
    points = around(c, size / 2)
    check(Box(center=tuple(c), size=tuple(size), orientation=tuple(TURN), inside=True), points, faces)
    assert (contacts(Box(center=tuple(c), size=tuple(size), orientation=tuple(TURN), inside=True),
                     points)[2] > 1).sum() > 10  # corners and edges: several walls at once


@pytest.mark.parametrize("inside", [False, True])
def test_cylinder_contact(inside):
    from takifx.modules.collision.cylinder import Cylinder

    c, big, height = np.array([0.0, 1.0, 2.0]), 5.0, 12.0
    inv = TURN * [-1, -1, -1, 1]
    shape = Cylinder(center=tuple(c), radius=big, height=height, orientation=tuple(TURN), inside=inside)
    if not inside:
        check(shape, around(c, [8, 8, 9]),
              obstacle_or_container(framed(c, TURN, lambda p: ref.cylinder_sdf(p, big, height / 2)), False))
        return

    def side_then_cap(x):
        p = ref.rotate(inv, x - c)
        rho = np.hypot(p[0], p[1])
        return [(rho - big + R, -ref.rotate(TURN, np.array([p[0] / rho, p[1] / rho, 0.0]))),
                (abs(p[2]) - height / 2 + R, -ref.rotate(TURN, np.array([0, 0, 1.0 if p[2] >= 0 else -1.0])))]
    check(shape, around(c, [5, 5, 7]), side_then_cap)


SHEETS = {"rectangles": ({"size": (10.0, 6.0)}, (5.0, 3.0, 0.0), [7, 5, 3]),
          "discs": ({"radius": 6.0, "hole_radius": 2.0}, (6.0, 2.0, 0.0), [8, 8, 3]),
          "funnels": ({"bottom_radius": 2.0, "top_radius": 6.0, "height": 8.0}, (2.0, 6.0, 4.0), [8, 8, 6])}


@pytest.mark.parametrize("kind", list(SHEETS))
def test_sheet_contact(kind):
    inputs, shape, extent = SHEETS[kind]
    c = np.array([1.0, -2.0, 0.5])
    inv = TURN * [-1, -1, -1, 1]

    def want(x):
        p = ref.rotate(inv, x - c)
        delta = p - ref.sheet_point(kind, p, shape)
        d = np.linalg.norm(delta)
        return [(R - d, ref.rotate(TURN, delta / d))]
    check(SHAPES[kind](center=tuple(c), orientation=tuple(TURN), **inputs), around(c, extent), want)


@pytest.mark.parametrize("inside", [False, True])
def test_mesh_contact_is_the_trilinear_field(tmp_path, inside):
    trimesh = pytest.importorskip("trimesh")
    from takifx.modules.collision.mesh import MeshCollider

    trimesh.creation.box((6.0, 5.0, 4.0)).export(tmp_path / "brick.stl")
    offset, scale = np.array([1.0, 0.0, -2.0]), 2.0
    m = MeshCollider(file="brick.stl", offset=tuple(offset), scale=scale, orientation=tuple(TURN),
                     inside=inside, resolution=16)
    assert m.read_files({"brick.stl": tmp_path / "brick.stl"}) is None
    values, origin, h = m.field()
    inv = TURN * [-1, -1, -1, 1]

    def sdf(x):
        s, g = ref.trilinear(values.astype(np.float64), origin, h, ref.rotate(inv, x - offset) / scale)
        return s * scale, ref.rotate(TURN, g)
    check(m, around(offset, [5.5, 4.5, 3.5] if inside else [10, 9, 8]), obstacle_or_container(sdf, inside))


def test_shapes_meet_a_particle_in_the_order_of_the_inputs():
    assert [s.key for s in shapes()] == ["planes", "spheres", "boxes", "capsules", "cylinders",
                                         "rectangles", "discs", "funnels", "meshes"]
    inputs = list(REGISTRY["collision"].Inputs.model_fields)
    assert inputs[:9] == [s.key for s in shapes()] and inputs[9] == "restitution"


def pole_source() -> str:
    """The collider shape of docs/modules.md's "Adding a collider shape", as printed."""
    text = (ROOT / "docs" / "modules.md").read_text()
    section = text[text.index("## Adding a collider shape"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


@pytest.fixture
def poles(tmp_path):
    """The docs' pole shape, registered from a file of its own, for one test."""
    (tmp_path / "poles.py").write_text(pole_source())
    spec = importlib.util.spec_from_file_location("takifx_test_poles", tmp_path / "poles.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    try:
        spec.loader.exec_module(module)
        yield module.Pole
    finally:
        forget("poles")
        sys.modules.pop(spec.name, None)
    assert "poles" not in REGISTRY["collision"].Inputs.model_fields


def test_a_new_collider_is_one_new_file(poles):
    """A pole shape in a file of its own works in a graph: each particle is moved as by
    the plane tangent to the pole (the plane reference), and a bad pole is reported."""
    assert SHAPES["poles"] is poles and "poles" in REGISTRY["collision"].Inputs.model_fields
    rng = np.random.default_rng(5)
    n, axis, big = 60, np.array([5.0, -3.0]), 20.0
    phi = rng.uniform(0, 2 * np.pi, n)
    rho = rng.uniform(big - 3, big + 5, n)
    st = {"Position": np.stack([axis[0] + rho * np.cos(phi), axis[1] + rho * np.sin(phi),
                                rng.uniform(-50, 50, n)], 1),
          "Velocity": rng.uniform(-200, 200, (n, 3)), "CollisionRadius": rng.uniform(1, 3, n)}
    g = system({"particle_spawn": [{"module": "set_parameters", "values": {
        "Particles.Position": [0, 0, 0], "Particles.Velocity": [0, 0, 0],
        "Particles.CollisionRadius": 1.0}}],
        "particle_update": [{"module": "collision", "planes": [],
                             "poles": [{"x": axis[0], "y": axis[1], "radius": big}],
                             "restitution": 0.4, "static_friction": 0.3, "kinetic_friction": 0.2}]})
    sim = takifx.Simulation.from_dict(g)
    sim.set_particles("E", st)
    sim.step(1)
    p = sim.particles("E")
    x0, v0, r = (np.asarray(st[k], np.float64) for k in ("Position", "Velocity", "CollisionRadius"))
    xs, vs = x0.copy(), v0.copy()
    for i in range(n):
        out = np.array([*(x0[i, :2] - axis), 0.0])
        normal = out / np.linalg.norm(out)
        point = np.array([*axis, x0[i, 2]]) + normal * big
        xi, vi = ref.collision_reference(x0[i:i + 1], v0[i:i + 1], r[i:i + 1], normal, point, 0.4, 0.3, 0.2)
        xs[i], vs[i] = xi[0], vi[0]
    touched = np.abs(xs - x0).max(axis=1) > 1e-6
    assert 10 < touched.sum() < n
    assert np.abs(p["Position"] - xs).max() < 1e-3
    assert np.abs(p["Velocity"] - vs).max() < 1e-2
    g["emitters"][0]["particle_update"][0]["poles"] = [{"radius": -1}]
    with pytest.raises(takifx.GraphError) as e:
        takifx.Simulation.from_dict(g)
    assert [q.path for q in e.value.problems] == ["emitters[0].particle_update[0].poles[0].radius"]
