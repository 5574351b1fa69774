"""The expression language's constants (modules/_expr.check_constants): Taichi compiles
with fast math, so a constant that is not finite, or constant factors that LLVM may fold
into one, made a kernel skip its finite guard or never end (issue 41); they are load
errors with their place. A value that overflows at run time is counted and removed."""

import copy
import json
from pathlib import Path

import pytest

import takifx
from takifx.graph import GraphError
from takifx.modules import _expr

ASSETS = Path(__file__).resolve().parents[2] / "assets"
BASIC = json.loads((ASSETS / "pbd_basic.json").read_text())


def with_input(stage: str, k: int, name: str, value) -> dict:
    g = copy.deepcopy(BASIC)
    g["emitters"][0][stage][k][name] = value
    return g


@pytest.mark.parametrize("stage, k, name, src, said", [
    ("particle_spawn", 0, "mass", "1e38 * 10.0", "'1e38 * 10.0' is inf in float32 (column 1)"),
    ("particle_spawn", 2, "radius", "1.0 / 0.0", "'1.0 / 0.0' is inf in float32 (column 1)"),
    ("particle_spawn", 2, "radius", "Particles.Mass * (1e30 * 1e30)", "'1e30 * 1e30' is inf"),
    ("particle_spawn", 2, "radius", "Particles.Mass * 1e30 * 1e30",
     "'Particles.Mass * 1e30 * 1e30': its constant factors multiply to about 1e60"),
    ("particle_spawn", 2, "radius", "Particles.Mass / 1e-30 / 1e-30", "multiply to about 1e60"),
    ("particle_spawn", 2, "radius", "Particles.Mass + 3e38 + 3e38", "add up to 6e+38"),
    ("particle_spawn", 2, "radius", "Particles.Mass / 0.0", "division by the constant 0 (column 18)"),
    ("particle_spawn", 2, "radius", "sqrt(0.0 - 1.0)", "'sqrt(0.0 - 1.0)' is nan"),
    ("particle_spawn", 2, "radius", "log(0.0) * Particles.Mass", "'log(0.0)' is -inf"),
    ("particle_spawn", 2, "radius", "length(vec3(1e20, 1e20, 0.0))", "is inf"),
])
def test_a_constant_that_is_not_finite_is_a_load_error_with_its_place(stage, k, name, src, said):
    with pytest.raises(GraphError) as e:
        takifx.graph.compile_data(with_input(stage, k, name, {"expr": src}))
    (p,) = e.value.problems
    assert p.path == f"emitters[0].{stage}[{k}].{name}", p
    assert p.message.startswith("expr: ") and said in p.message, p.message


@pytest.mark.parametrize("src", ["Particles.Mass * 1e20", "1e38 * 2.0", "x * 1e19 * 1e19",
                                 "x / 1e-19", "normalize(vec3(0, 0, 0)).x",
                                 "x + 1e38 + 1e38", "(1e30 if x > 0 else 0.0) * 1e8"])
def test_finite_constants_parse(src):
    _expr.parse(src)


def test_a_value_that_overflows_at_run_time_is_counted_and_removed():
    """User parameters are read from fields, not compiled in: the product overflows when
    the kernel runs, and the finite guard sees it."""
    g = copy.deepcopy(BASIC)
    g["user"]["Big"] = 1e30
    g["emitters"][0]["particle_update"].append({"module": "set_parameters", "values": {
        "Particles.Velocity": {"expr": "vec3(Particles.Velocity.x * User.Big * User.Big + 1.0, 0, 0)"}}})
    sim = takifx.Simulation.from_dict(g)
    sim.step(1)
    s = sim.stats("Spheres")
    assert s["particle_update/finite_guard/nan_count"] == 10 and s["alive"] == 0
