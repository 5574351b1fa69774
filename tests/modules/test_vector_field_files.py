"""A vector field's file is sized from its headers before numpy allocates anything
(issue 41, class 3): an .npz of a few kB may claim gigabytes."""

import io
import json
import zipfile

import numpy as np
import pytest

from takifx.graph import GraphError, compile_file


def graph_with_field(tmp_path, name: str):
    g = {"name": "g", "fixed_dt": 1 / 60, "emitters": [{
        "name": "E", "capacity": 8,
        "emitter_update": [{"module": "spawn_burst_instantaneous", "count": 4}],
        "particle_spawn": [{"module": "sphere_location", "radius": 10.0}],
        "particle_update": [{"module": "vector_field_force", "file": name,
                             "size": [50, 50, 50]},
                            {"module": "solve_forces_and_velocity"}]}]}
    path = tmp_path / "g.json"
    path.write_text(json.dumps(g))
    return path


def npy_header(shape) -> bytes:
    out = io.BytesIO()
    np.lib.format.write_array_header_1_0(out, {"descr": "<f4", "fortran_order": False,
                                              "shape": shape})
    return out.getvalue()


def test_an_npz_that_claims_gigabytes_is_refused_before_it_is_read(tmp_path):
    with zipfile.ZipFile(tmp_path / "bomb.npz", "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("field.npy", npy_header((1000, 1000, 220, 3)) + bytes(1 << 20))
    with pytest.raises(GraphError) as e:
        compile_file(graph_with_field(tmp_path, "bomb.npz"))
    (p,) = e.value.problems
    assert p.path.endswith("particle_update[0].file"), p
    assert ("its member 'field.npy' holds 2,640,000,000 bytes (shape (1000, 1000, 220, 3)); a "
            "vector field has at most 16,777,216 voxels (402,653,184 bytes)") in p.message, p


def test_an_npy_whose_header_claims_too_much_is_refused(tmp_path):
    (tmp_path / "big.npy").write_bytes(npy_header((10**6, 10**6, 1, 3)) + bytes(64))
    with pytest.raises(GraphError) as e:
        compile_file(graph_with_field(tmp_path, "big.npy"))
    assert "it holds 12,000,000,000,000 bytes" in e.value.problems[0].message


def test_a_field_within_the_limits_still_loads(tmp_path):
    np.savez(tmp_path / "f.npz", field=np.ones((4, 4, 4, 3), np.float32))
    compile_file(graph_with_field(tmp_path, "f.npz"))
