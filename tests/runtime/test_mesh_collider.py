"""collision's mesh colliders: the baked distance field against a brute-force numpy one
(distances to every triangle, the sign from the generalised winding number), the
response against the collision reference at the field's trilinear value, a turned and
scaled mesh as its analytic shape, and the file checked at load."""

import json

import numpy as np
import pytest
import reference as ref
from conftest import system

import takifx
from takifx.graph.errors import GraphError
from takifx.modules._sdf import bake, grid_for

trimesh = pytest.importorskip("trimesh")


def f64(a):
    return np.asarray(a, dtype=np.float64)


@pytest.mark.parametrize("shape", ["sphere", "torus", "box"])
def test_baked_field_matches_brute_force(shape):
    """Exact (to float32) within two voxels of the surface, within 5% of a voxel
    elsewhere, the sign right at every voxel not on the surface."""
    mesh = {"sphere": lambda: trimesh.creation.icosphere(subdivisions=2, radius=10.0),
            "torus": lambda: trimesh.creation.torus(8.0, 3.0, major_sections=16, minor_sections=8),
            "box": lambda: trimesh.creation.box((10.0, 6.0, 4.0))}[shape]()
    tris = np.asarray(mesh.triangles)
    values, origin, h = bake(tris, 20)
    again, _, _ = bake(tris, 20)
    assert np.array_equal(values, again)
    at = np.indices(values.shape).reshape(3, -1).T
    pick = np.random.default_rng(3).choice(len(at), 700, replace=False)
    want = ref.mesh_sdf(origin + (at[pick] + 0.5) * h, tris)
    got = values.reshape(-1)[pick].astype(np.float64)
    near = np.abs(want) < 2 * h
    assert near.sum() > 50 and (~near).sum() > 50
    assert np.abs(np.abs(got) - np.abs(want))[near].max() < 1e-5 * (1 + np.abs(origin).max())
    assert np.abs(np.abs(got) - np.abs(want)).max() < 0.05 * h
    sure = np.abs(want) > 0.01 * h
    assert ((got < 0) == (want < 0))[sure].all()
    if shape == "sphere":  # and it is the sphere, but for the facets' sagitta
        assert np.abs(got - (np.linalg.norm(origin + (at[pick] + 0.5) * h, axis=1) - 10)).max() < 0.4


def mesh_graph(folder, collider, n=64):
    g = system({"capacity": n, "particle_spawn": [{"module": "set_parameters", "values": {
        "Particles.Position": [0, 0, 0], "Particles.Velocity": [0, 0, 0],
        "Particles.CollisionRadius": 1.0}}],
        "particle_update": [{"module": "collision", "planes": [], "meshes": [collider],
                             "restitution": 0.4, "static_friction": 0.3,
                             "kinetic_friction": 0.2}]})
    (folder / "g.json").write_text(json.dumps(g))
    return folder / "g.json"


@pytest.mark.parametrize("inside", [False, True])
def test_response_follows_the_trilinear_field(tmp_path, inside):
    """Each particle is moved as by the plane through its contact along the field's
    gradient: the collision reference at the numpy trilinear of the brute-force field,
    for a torus turned, scaled and moved."""
    mesh = trimesh.creation.torus(3.0, 1.2, major_sections=16, minor_sections=8)
    mesh.export(tmp_path / "torus.stl")
    tris = np.asarray(mesh.triangles)
    angle = np.radians(35)
    quat = np.array([np.sin(angle / 2), 0, 0, np.cos(angle / 2)])
    offset, scale = np.array([4.0, -2.0, 10.0]), 5.0
    resolution = 24
    origin, h, dims = grid_for(tris.reshape(-1, 3).min(0), tris.reshape(-1, 3).max(0), resolution)
    rng = np.random.default_rng(21)
    n = 64
    # near the tube's surface, inside and out
    phi, theta = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, 2 * np.pi, n)
    rr = 1.2 + rng.uniform(-0.5, 0.5, n)
    local = np.stack([(3 + rr * np.cos(theta)) * np.cos(phi), (3 + rr * np.cos(theta)) * np.sin(phi),
                      rr * np.sin(theta)], 1)
    st = {"Position": offset + np.array([ref.rotate(quat, x) for x in local * scale]),
          "Velocity": rng.uniform(-200, 200, (n, 3)), "CollisionRadius": rng.uniform(1, 3, n)}
    path = mesh_graph(tmp_path, {"file": "torus.stl", "offset": list(offset), "scale": scale,
                                 "orientation": list(quat), "inside": inside,
                                 "resolution": resolution})
    sim = takifx.Simulation.from_file(path)
    sim.set_particles("E", st)
    sim.step(1)
    p = sim.particles("E")
    # the brute-force field on the same voxel centres
    at = np.indices(dims).reshape(3, -1).T
    values = ref.mesh_sdf(origin + (at + 0.5) * h, tris).reshape(dims)
    inv = quat * [-1, -1, -1, 1]
    x0, v0, r = f64(st["Position"]), f64(st["Velocity"]), f64(st["CollisionRadius"])

    def sdf(x):
        s, g = ref.trilinear(values, origin, h, ref.rotate(inv, x - offset) / scale)
        return s * scale, ref.rotate(quat, g)
    xs, vs = ref.collision_at_sdf(x0, v0, r, sdf, inside, 0.4, 0.3, 0.2)
    touched = np.abs(xs - x0).max(axis=1) > 1e-6
    assert 5 < touched.sum() < n
    assert np.abs(p["Position"] - xs).max() < 2e-3
    assert np.abs(p["Velocity"] - vs).max() < 2e-2


def test_a_mesh_bowl_holds_particles_as_the_sphere_does(tmp_path):
    """Particles dropped into a closed icosphere (inside) settle within it: every centre
    at least its radius inside the true sphere, less the facets' sagitta and a voxel's
    interpolation."""
    trimesh.creation.icosphere(subdivisions=3, radius=1.0).export(tmp_path / "ball.obj")
    n = 200
    g = system({"capacity": n, "emitter_update": [
        {"module": "spawn_burst_instantaneous", "count": n}],
        "particle_spawn": [{"module": "initialize_particle"},
                           {"module": "set_parameters", "values": {"Particles.CollisionRadius": 2.0}},
                           {"module": "sphere_location", "radius": 20.0}],
        "particle_update": [{"module": "gravity_force"},
                            {"module": "solve_forces_and_velocity"},
                            {"module": "collision", "planes": [], "meshes": [
                                {"file": "ball.obj", "scale": 40.0, "inside": True}],
                             "static_friction": 0.5, "kinetic_friction": 0.4}]})
    (tmp_path / "g.json").write_text(json.dumps(g))
    sim = takifx.Simulation.from_file(tmp_path / "g.json")
    sim.step(120)
    p = sim.particles("E")
    r = p["CollisionRadius"]
    dist = np.linalg.norm(p["Position"], axis=1)
    assert (dist <= 40.0 - r + 0.3).all(), (dist + r).max()
    assert p["Position"][:, 2].mean() < -25  # fallen to the bottom
    assert np.abs(p["Velocity"]).max() < 50


def test_mesh_file_problems_are_reported(tmp_path):
    (tmp_path / "open.stl").write_bytes(b"")
    mesh = trimesh.creation.box((1.0, 1.0, 1.0))
    mesh.update_faces(np.arange(len(mesh.faces)) != 0)  # a hole: not closed
    mesh.export(tmp_path / "open.stl")

    def collider(file):
        def edit(g):
            g["emitters"][0]["particle_update"] = [
                {"module": "collision", "meshes": [{"file": file}]}]
        return edit
    base = system({"particle_spawn": [{"module": "set_parameters", "values": {
        "Particles.Position": [0, 0, 0], "Particles.Velocity": [0, 0, 0]}}]})

    def problems(file):
        g = json.loads(json.dumps(base))
        collider(file)(g)
        (tmp_path / "g.json").write_text(json.dumps(g))
        with pytest.raises(GraphError) as e:
            takifx.Simulation.from_file(tmp_path / "g.json")
        return {p.path: p.message for p in e.value.problems}
    got = problems("open.stl")
    assert list(got) == ["emitters[0].particle_update[0].meshes[0].file"], got
    assert "closed mesh" in next(iter(got.values()))
    got = problems("../outside.obj")
    assert list(got) == ["emitters[0].particle_update[0].meshes[0].file"], got
