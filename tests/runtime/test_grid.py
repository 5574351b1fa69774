"""populate_neighbor_grid: cell lists against brute-force binning; out-of-grid and caps."""

import numpy as np
import pytest
import reference as ref
from conftest import system

import takifx


def grid_graph(cap=None):
    grid = {"type": "neighbor_grid_3d", "num_cells": [5, 4, 3], "world_bbox_size": [100, 80, 60],
            "center": [10, 0, -5]}
    if cap:
        grid["max_neighbors_per_cell"] = cap
    return system({
        "capacity": 512,
        "particle_spawn": [{"module": "set_parameters", "values": {"Particles.Position": [0, 0, 0]}}],
        "simulation_stages": [{"name": "grid", "modules": [
            {"module": "populate_neighbor_grid", "grid": "G"}]}],
        "data_interfaces": {"G": grid},
    }), grid


def states(seed):
    rng = np.random.default_rng(seed)
    return rng.uniform([-50, -50, -40], [70, 50, 30], (400, 3)).astype(np.float32)


def populate(seed, cap=None):
    """(sim, its cell lists, the numpy reference cell of each particle, cells per axis)."""
    g, spec = grid_graph(cap)
    sim = takifx.Simulation.from_dict(g)
    x = states(seed)
    sim.set_particles("E", {"Position": x})
    sim.step(1)
    lin = ref.grid_cells(x.astype(np.float64), spec["num_cells"], spec["world_bbox_size"],
                         spec["center"])
    return sim, sim.grid_cells("E", "G"), lin, int(np.prod(spec["num_cells"]))


@pytest.fixture(params=["serial", "two-level"])
def prefix_sum(request, monkeypatch):
    """The grid's prefix sum as small grids run it (one serial pass) and as large ones do
    (runs summed in parallel, then offset): here runs of 7 cells, the last one short."""
    if request.param == "two-level":
        from takifx.modules import populate_neighbor_grid as png

        monkeypatch.setattr(png, "PREFIX_TWO_LEVEL_MIN", 0)
        monkeypatch.setattr(png, "PREFIX_RUN", 7)
    return request.param


def test_cell_lists_match_brute_force(prefix_sum):
    sim, cells, lin, n_cells = populate(1)
    assert np.array_equal(cells["cell"], lin)
    counts = np.bincount(lin[lin >= 0], minlength=n_cells)
    assert np.array_equal(cells["count"], counts)
    assert np.array_equal(cells["start"], np.concatenate([[0], np.cumsum(counts)[:-1]]))
    for c in range(n_cells):
        seg = cells["sorted"][cells["start"][c]: cells["start"][c] + counts[c]]
        assert np.array_equal(seg, np.flatnonzero(lin == c))  # sorted by particle index
    s = sim.stats("E")
    assert s["grid_out_of_grid"] == int((lin < 0).sum()) > 0
    assert s["grid_overflow"] == 0


def test_cap_keeps_lowest_ids_and_counts_the_rest(prefix_sum):
    sim, cells, lin, n_cells = populate(2, cap=3)
    counts = np.bincount(lin[lin >= 0], minlength=n_cells)
    assert np.array_equal(cells["count"], np.minimum(counts, 3))
    for c in np.flatnonzero(counts):
        kept = cells["sorted"][cells["start"][c]: cells["start"][c] + cells["count"][c]]
        assert np.array_equal(kept, np.flatnonzero(lin == c)[:3])
    assert sim.stats("E")["grid_overflow"] == int(np.maximum(counts - 3, 0).sum()) > 0
    assert any("grid_overflow" in m for m in sim.messages)
