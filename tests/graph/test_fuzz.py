"""Fuzzing: malformed graphs from the shipped assets (tests/fuzzing.py). Validate raises
nothing but GraphError, each problem with a place; what it accepts steps 2 frames
without any other exception, its counts adding up within capacity and every particle
left finite. benchmarks/fuzz.py runs many more, in worker processes
that also catch hangs and crashes."""


import numpy as np
import pytest
from fuzzing import mutant, prepare
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import takifx
from takifx.graph import GraphError, compile_file

SEEDS = st.integers(min_value=0, max_value=2**32)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz")
    prepare(d)
    return d


def _validate(folder, seed):
    category, name, raw = mutant(seed)
    path = folder / "g.json"
    path.write_bytes(raw)
    try:
        return compile_file(path)
    except GraphError as e:
        assert e.problems, (seed, category, name)
        for p in e.problems:  # in the graph, or in a parent or script it names (with the chain)
            assert p.file == str(path) or (p.via and p.file.startswith(str(folder))), (seed, p)
            assert str(p).startswith(p.file), (seed, p)
            assert p.message, (seed, p)
        return None


@settings(max_examples=150, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(seed=SEEDS)
def test_validate_raises_only_graph_errors_with_places(folder, seed):
    _validate(folder, seed)


@settings(max_examples=6, deadline=None, derandomize=True,  # each accepted one compiles
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(seed=SEEDS)
def test_what_validate_accepts_steps(folder, seed):
    plan = _validate(folder, seed)
    if plan is not None:
        sim = takifx.Simulation(plan)
        sim.step(1)
        before = {name: sim.alive(name) for name in sim.emitter_names}
        sim.step(1)
        for name, e in sim.emitters.items():
            s, p = sim.stats(name), sim.particles(name)
            # the store's count adds up, within capacity, one row per particle
            assert s["alive"] == e.alive == before[name] + s["spawned"] - s["died"], (seed, name, s)
            assert 0 <= e.alive <= e.capacity and s["spawned"] <= e.capacity, (seed, name, s)
            ids = p["UniqueID"]
            assert len(ids) == e.alive and np.all(np.diff(ids) > 0), (seed, name)
            assert (ids.max() < e.next_unique_id) if len(ids) else True, (seed, name)
            for attr, v in p.items():  # the finite guard removed any particle gone NaN/inf
                assert v.dtype.kind != "f" or np.isfinite(v).all(), (seed, name, attr)


def test_every_category_is_generated():
    from fuzzing import CATEGORIES

    assert {mutant(s)[0] for s in range(len(CATEGORIES))} == set(CATEGORIES)
