"""static_mesh_location: on a cube's faces uniform by area and within each face, inside a
torus mesh (its implicit equation and Pappus' mean distance from the axis), and its file
checked at load."""

import json

import numpy as np
import pytest
from conftest import ASSETS, system

import takifx
from takifx.graph.errors import GraphError

trimesh = pytest.importorskip("trimesh")


def spawn(folder, file, mode, count=4000, **extra):
    g = system({"capacity": count, "emitter_update": [
        {"module": "spawn_burst_instantaneous", "count": count}],
        "particle_spawn": [{"module": "static_mesh_location", "file": file, "mode": mode,
                            "scale": 10.0, "offset": [0, 0, 5], **extra}]})
    (folder / "g.json").write_text(json.dumps(g))
    sim = takifx.Simulation.from_file(folder / "g.json")
    sim.step(1)
    return sim, (sim.particles("E")["Position"] - [0, 0, 5]) / 10.0


def test_surface_points_are_uniform_over_a_cubes_faces(tmp_path):
    (tmp_path / "cube.obj").write_bytes((ASSETS / "meshes" / "cube.obj").read_bytes())
    _, p = spawn(tmp_path, "cube.obj", "surface")
    on = np.abs(np.abs(p) - 1.0) < 1e-4  # on a face: one coordinate at +-1
    assert on.any(axis=1).all() and (np.abs(p) <= 1 + 1e-4).all()
    face = np.argmax(np.abs(p), axis=1) * 2 + (p[np.arange(len(p)), np.argmax(np.abs(p), 1)] > 0)
    counts = np.bincount(face, minlength=6)
    expect = len(p) / 6  # equal areas: chi-square with 5 dof, p = 0.001 at 20.5
    assert ((counts - expect) ** 2 / expect).sum() < 20.5, counts
    top = p[face == 5][:, :2]  # +z face: uniform in [-1, 1]^2 (4 x 4 cells, 15 dof)
    h, _, _ = np.histogram2d(top[:, 0], top[:, 1], bins=4, range=[[-1, 1], [-1, 1]])
    assert ((h - h.mean()) ** 2 / h.mean()).sum() < 37.7, h


def test_volume_points_are_uniform_inside_a_closed_torus(tmp_path):
    trimesh.creation.torus(3.0, 1.0, major_sections=48, minor_sections=24).export(
        tmp_path / "torus.stl")
    sim, p = spawn(tmp_path, "torus.stl", "volume")
    rho = np.hypot(p[:, 0], p[:, 1])
    # inside the true torus, but for the flat facets of the hole's side (its sagitta)
    assert ((rho - 3) ** 2 + p[:, 2] ** 2 <= 1.01).all()
    assert abs(rho.mean() - (3 + 1 / 12)) < 0.03  # Pappus: R + r^2 / (4 R) for a solid torus
    assert abs(np.mean(p[:, 2] > 0) - 0.5) < 0.03 and abs(np.mean(p[:, 0] > 0) - 0.5) < 0.03
    assert sim.stats("E")["mesh_location_misses"] == 0
    # deterministic: the same draws give the same points
    _, again = spawn(tmp_path, "torus.stl", "volume")
    assert np.array_equal(p, again)


def test_tries_bound_the_box_draws_and_misses_are_counted_at_the_centroid(tmp_path):
    """With one try a particle lands inside with the chance volume / box volume; the
    rest sit at the centroid and are counted (a loss, warned)."""
    mesh = trimesh.creation.torus(3.0, 1.0, major_sections=48, minor_sections=24)
    mesh.export(tmp_path / "torus.stl")
    sim, p = spawn(tmp_path, "torus.stl", "volume", tries=1)
    at_centroid = np.linalg.norm(p - mesh.centroid, axis=1) < 1e-5
    misses = sim.stats("E")["mesh_location_misses"]
    assert misses == at_centroid.sum()
    fill = mesh.volume / np.prod(mesh.bounds[1] - mesh.bounds[0])
    sigma = np.sqrt(len(p) * fill * (1 - fill))
    assert abs(misses - len(p) * (1 - fill)) < 4 * sigma, (misses, fill)
    assert any("mesh_location_misses" in m for m in sim.messages)


@pytest.mark.parametrize("make,mode,message", [
    (lambda d: (d / "open.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"), "volume",
     "volume sampling needs a closed mesh"),
    (lambda d: (d / "open.obj").write_text("not a mesh"), "surface", "open.obj"),
    (lambda d: None, "surface", "no file 'open.obj'"),
])
def test_a_bad_mesh_is_a_load_problem_at_its_input(tmp_path, make, mode, message):
    make(tmp_path)
    with pytest.raises(GraphError) as e:
        spawn(tmp_path, "open.obj", mode)
    got = {p.path: p.message for p in e.value.problems}
    assert message in got.get("emitters[0].particle_spawn[0].file", ""), got
