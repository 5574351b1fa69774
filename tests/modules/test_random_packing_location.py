"""random_packing_location: every pair at least 2 radius apart and inside the box's
walls, uniform in the box (a chi-square over slabs of each axis), deterministic, placed
by UniqueID, and its limits checked at load."""

import numpy as np
import pytest
from conftest import problems_after, system

import takifx
from takifx.modules.random_packing_location import pack


def _min_distance(p):
    d = np.sqrt(((p[:, None] - p[None]) ** 2).sum(-1))
    np.fill_diagonal(d, np.inf)
    return d.min()


def test_points_do_not_overlap_and_fill_the_box_uniformly():
    size, r = np.array([30.0, 20.0, 40.0]), 1.0
    p = pack(size, r, 1500, 5).astype(np.float64)  # volume fraction 0.26 of the box's
    assert len(p) == 1500
    assert _min_distance(p) >= 2 * r * (1 - 1e-6)
    assert (np.abs(p) <= size / 2 - r + 1e-5).all()
    for a in range(3):  # 8 equal slabs of the centres' range: chi-square, 7 dof, p = 0.001
        h, _ = np.histogram(p[:, a], bins=8, range=(-size[a] / 2 + r, size[a] / 2 - r))
        assert ((h - h.mean()) ** 2 / h.mean()).sum() < 24.3, (a, h)
    assert np.array_equal(pack(size, r, 1500, 5), pack(size, r, 1500, 5))
    assert not np.array_equal(pack(size, r, 1500, 5), pack(size, r, 1500, 6))


def graph(**inputs):
    loc = {"module": "random_packing_location", "size": [20.0, 20.0, 20.0], "radius": 1.0,
           "count": 300, "center": [5.0, 0.0, 10.0], **inputs}
    return system({"capacity": 400, "emitter_update": [
        {"module": "spawn_burst_instantaneous", "count": 300}],
        "particle_spawn": [{"module": "initialize_particle"}, loc]})


def test_particles_take_the_points_by_unique_id():
    sim = takifx.Simulation.from_dict(graph())
    sim.step(1)
    p = sim.particles("E")
    want = pack((20.0, 20.0, 20.0), 1.0, 300,
                __import__("takifx.modules._rng", fromlist=["fnv1a32"]).fnv1a32(
                    "random_packing_location#0"))
    got = p["Position"][np.argsort(p["UniqueID"])] - [5.0, 0.0, 10.0]
    assert np.abs(got - want).max() < 1e-5
    assert _min_distance(got.astype(np.float64)) >= 2.0 - 1e-4


def test_limits_are_load_problems():
    got = problems_after(graph(count=2000), lambda g: None)  # 0.42 of the box
    assert list(got) == ["emitters[0].particle_spawn[1].count"], got
    assert "at most 0.3" in next(iter(got.values()))
    got = problems_after(graph(radius=11.0, count=1), lambda g: None)
    assert list(got) == ["emitters[0].particle_spawn[1].radius"], got
    got = problems_after(graph(size=[2.2, 30.0, 30.0], count=140), lambda g: None)
    assert list(got) == ["emitters[0].particle_spawn[1].count"], got  # a jammed monolayer
    assert "jammed" in next(iter(got.values()))


@pytest.mark.parametrize("seed", [0, 1])
def test_the_poured_bed_asset_row_inputs_hold(seed):
    """The packing the poured bed starts from is free of overlaps for any seed."""
    p = pack((21.0, 13.0, 108.0), 1.0, 1600, seed).astype(np.float64)
    assert len(p) == 1600 and _min_distance(p) >= 2.0 * (1 - 1e-6)


def test_the_points_are_those_the_calibrated_scenes_were_tuned_on():
    """The granular rows of benchmarks/physics.py (column collapses, silo fills, the poured
    bed) are calibrated on these exact packings: a faster pack must place the same points
    in the same order, bitwise (digests of the points of the version before the cells were
    tested nearest first: sand_column's fill, and a small jammed-near box)."""
    import hashlib

    from takifx.modules._rng import fnv1a32

    def digest(*args):
        return hashlib.sha256(pack(*args).tobytes()).hexdigest()

    assert digest([40.0, 12.0, 86.8], 1.0, 2750, fnv1a32("random_packing_location#5")) == \
        "2b688575e52f124086dd996452bc2e2db51eba4896922753f42577c1b2fddd6b"
    assert digest((20.0, 12.0, 30.0), 1.0, 400, 7) == \
        "03649fa36621aeeb3a2c51711544d4ed3bd0c62db4d0c2e087c988005b9bd052"
