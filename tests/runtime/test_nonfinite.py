"""A non-finite value written by a simulation stage before the grid is populated
(issue 41, class 7): the populate leaves that particle out of every cell, so its
infinite radius or mass reaches no neighbour, and the end of the frame removes it."""

import copy
import json
from pathlib import Path

import pytest

import takifx

BASIC = json.loads((Path(__file__).resolve().parents[2] / "assets" / "pbd_basic.json").read_text())


@pytest.mark.parametrize("attribute", ["CollisionRadius", "Mass"])
def test_one_particles_nonfinite_value_before_the_populate_is_isolated(attribute):
    g = copy.deepcopy(BASIC)
    g["user"]["Big"] = 3e38  # a user parameter: it overflows when the kernel runs
    g["emitters"][0]["simulation_stages"].insert(0, {"name": "Break", "iterations": 1, "modules": [
        {"module": "set_parameters", "values": {f"Particles.{attribute}": {
            "expr": f"Particles.{attribute} * select(Particles.UniqueID == 3, "
                    "User.Big * User.Big, 1.0)"}}}]})
    sim = takifx.Simulation.from_dict(g)
    sim.step(1)
    s = sim.stats("Spheres")
    assert s["alive"] == 9 and s["end_of_frame/finite_guard/nan_count"] == 1, s
    assert 3 not in sim.particles("Spheres")["UniqueID"]
    sim.step(5)
    assert sim.stats("Spheres")["alive"] == 9
