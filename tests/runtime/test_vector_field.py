"""vector_field_force against a numpy trilinear reference (clamped and tiled, force and
acceleration), and its file: confined to the graph's folder, read and checked at load."""

import json

import numpy as np
import pytest
from conftest import system

import takifx
from takifx.graph.errors import GraphError

CENTER, SIZE = np.array([10.0, -5.0, 20.0]), np.array([80.0, 60.0, 40.0])


def reference(field, p, tiling):
    """Trilinear between voxel centres lo + (i + 0.5) size / n."""
    n = np.array(field.shape[:3])
    u = (p - CENTER) / SIZE * n + n * 0.5 - 0.5
    if tiling == "clamp":
        u = np.clip(u, 0, n - 1)
    b = np.floor(u).astype(int)
    f = u - b
    out = np.zeros_like(p)
    for corner in np.ndindex(2, 2, 2):
        c = b + corner
        c = np.clip(c, 0, n - 1) if tiling == "clamp" else c % n
        w = np.prod(np.where(corner, f, 1 - f), axis=1)
        out += w[:, None] * field[c[:, 0], c[:, 1], c[:, 2]]
    return out


def write(tmp_path, field_file="field.npy", apply="force", tiling="clamp", **extra):
    g = system({"capacity": 400,
                "emitter_update": [{"module": "spawn_burst_instantaneous", "count": 300}],
                "particle_spawn": [
                    {"module": "initialize_particle", "mass": {"random_range": [0.5, 2.0]}},
                    {"module": "box_location", "size": [160, 120, 90], "center": [10, -5, 20]}],
                "particle_update": [
                    {"module": "set_parameters", "values": {"Particles.PhysicsForce": [0, 0, 0]}},
                    {"module": "vector_field_force", "file": field_file, "center": list(CENTER),
                     "size": list(SIZE), "strength": 2.5, "apply": apply, "tiling": tiling,
                     **extra}]})
    path = tmp_path / "graph.json"
    path.write_text(json.dumps(g))
    return path


@pytest.mark.parametrize("tiling,apply", [("clamp", "force"), ("wrap", "acceleration")])
def test_the_force_is_the_trilinear_sample_of_the_field(tmp_path, tiling, apply):
    rng = np.random.default_rng(4)
    field = rng.normal(size=(5, 4, 3, 3)).astype(np.float32)
    np.save(tmp_path / "field.npy", field)
    sim = takifx.Simulation.from_file(write(tmp_path, apply=apply, tiling=tiling))
    sim.step(1)
    p = sim.particles("E")
    want = 2.5 * reference(field.astype(np.float64), p["Position"].astype(np.float64), tiling)
    if apply == "acceleration":
        want *= p["Mass"][:, None]
    outside = (np.abs(p["Position"] - CENTER) > SIZE / 2).any(axis=1)
    assert outside.sum() > 50  # the clamp or the tiling is exercised
    np.testing.assert_allclose(p["PhysicsForce"], want, rtol=1e-4, atol=1e-4)


def test_an_npz_field_and_a_changed_file_recompile(tmp_path):
    np.savez(tmp_path / "f.npz", field=np.ones((2, 2, 2, 3), np.float32), other=np.zeros(3))
    path = write(tmp_path, "f.npz")
    sim = takifx.Simulation.from_file(path)
    sim.step(1)
    assert np.allclose(sim.particles("E")["PhysicsForce"], 2.5)
    np.savez(tmp_path / "f.npz", field=-np.ones((2, 2, 2, 3), np.float32))
    from takifx.graph import compile_file

    done = sim.reload(compile_file(path))
    assert done["kind"] == "structural"  # the field's contents are compiled in
    sim.step(1)
    assert np.allclose(sim.particles("E")["PhysicsForce"], -2.5)


@pytest.mark.parametrize("name,content,message", [
    ("../outside.npy", None, "is outside the graph's folder"),
    ("missing.npy", None, "no file 'missing.npy'"),
    ("flat.npy", np.zeros((4, 4, 3)), "shape (nx, ny, nz, 3), not (4, 4, 3)"),
    ("nan.npy", np.full((2, 2, 2, 3), np.nan), "NaN or infinite"),
    ("text.npy", b"not numpy", "cannot read it as .npy or .npz"),
])
def test_a_bad_field_file_is_a_load_problem_at_its_input(tmp_path, name, content, message):
    folder = tmp_path / "g"
    folder.mkdir()
    if isinstance(content, bytes):
        (folder / name).write_bytes(content)
    elif content is not None:
        np.save(folder / name, content)
    (tmp_path / "outside.npy").write_bytes(b"")
    with pytest.raises(GraphError) as e:
        takifx.Simulation.from_file(write(folder, name))
    got = {p.path: p.message for p in e.value.problems}
    assert message in got.get("emitters[0].particle_update[1].file", ""), got
