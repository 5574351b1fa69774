"""Physics validation (issue: PBD beyond Niagara): each row of benchmarks/physics.py
within its tolerance. These assert physical values, never times."""

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import physics  # noqa: E402


@pytest.mark.parametrize("scene", physics.SCENES_ALL, ids=lambda f: f.__name__)
def test_validation_scene(scene):
    rows = scene()
    assert rows
    for r in rows:
        assert r.ok, f"{r.scene}: {r.quantity} = {r.measured:.4g} (analytic {r.analytic}, {r.tolerance})"


@pytest.mark.skipif(os.environ.get("TAKIFX_SLOW") != "1",
                    reason="~1.5 minutes (the a ~ 4 column collapse): run with TAKIFX_SLOW=1")
@pytest.mark.parametrize("scene", physics.SCENES_SLOW, ids=lambda f: f.__name__)
def test_slow_validation_scene(scene):
    test_validation_scene(scene)


def test_stack_needs_the_stability_inputs():
    """Without substeps or mass scaling the column sinks: the inputs are not inert."""
    import copy

    import numpy as np

    g = copy.deepcopy(physics.scene("stack"))
    g["emitters"][0]["substeps"] = 1
    physics.modules_named(g, "pbd_particle_collision")[0]["stack_mass_scaling"] = 0.0
    sim = physics.sim_of(g)
    sim.step(1)
    top0 = sim.particles("P")["Position"][-1].copy()
    sim.step(120)
    assert np.linalg.norm(sim.particles("P")["Position"][-1] - top0) > 0.05 * 5.0


def test_overlaps_reference_on_a_known_pair():
    import numpy as np

    x = np.array([[0.0, 0, 0], [3.0, 0, 0], [10.0, 0, 0]])
    worst, mean = physics.overlaps(x, np.array([2.0, 2.0, 2.0]))
    assert worst == pytest.approx(1.0) and mean == pytest.approx(1.0)
