"""Same graph + seed -> bitwise identical particles across processes and CPU thread counts."""

import hashlib
import subprocess
import sys

import numpy as np
from conftest import ASSETS

import takifx

SCRIPT = """
import hashlib, sys, numpy as np, takifx, takifx.runtime.backend
for threads in sys.argv[3:]:  # each thread count in a fresh Taichi program (a re-init)
    sim = takifx.Simulation.from_file(sys.argv[1], cpu_threads=int(threads))
    assert takifx.runtime.backend.ti.lang.impl.current_cfg().cpu_max_num_threads == int(threads)
    sim.step(int(sys.argv[2]))
    h = hashlib.sha256()
    for name in sim.emitter_names:
        for k, v in sorted(sim.particles(name).items()):
            h.update(k.encode()); h.update(np.ascontiguousarray(v).tobytes())
        stats = {k: v for k, v in sim.stats(name).items() if k != "ms"}  # the counters too
        h.update(repr(sorted(stats.items())).encode())
    del sim
    print(h.hexdigest())
"""


def digests(asset, frames, *threads):
    """The particles' and counters' digest after `frames`, for each thread count."""
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(ASSETS / asset), str(frames),
                          *map(str, threads)], capture_output=True, text=True, check=True)
    return out.stdout.strip().splitlines()[-len(threads):]


def digest(asset, threads, frames):
    return digests(asset, frames, threads)[0]


def same_on_1_and_2_threads(asset, frames) -> bool:
    """One process, a Taichi program on 1 thread and then one on 2 (the process start is
    a third of a small scene's test; test_bitwise_across_processes covers processes)."""
    one, two = digests(asset, frames, 1, 2)
    return one == two


def test_bitwise_across_processes_and_thread_counts():
    a = digest("pbd_10k.json", 2, 40)
    b = digest("pbd_10k.json", 2, 40)
    c = digest("pbd_10k.json", 1, 40)
    assert a == b == c


def test_fountain_with_deaths_bitwise_across_thread_counts():
    assert same_on_1_and_2_threads("fountain.json", 150)


def test_emitters_sharing_a_grid_bitwise_across_thread_counts():
    assert same_on_1_and_2_threads("pbd_pile.json", 100)


def test_events_bitwise_across_thread_counts():
    assert same_on_1_and_2_threads("sparks_on_impact.json", 150)


def test_grid_reads_of_another_emitter_bitwise_across_thread_counts():
    assert same_on_1_and_2_threads("swarm_on_rocks.json", 120)


def test_turning_grains_moving_emitters_and_granular_stats_bitwise_across_thread_counts():
    """Rolling contacts (debris), a circling emitter with interpolated spawning
    (sparks_trail), and the silo's sleeping grains with its flux and packing stats."""
    for asset, frames in (("debris.json", 90), ("sparks_trail.json", 90), ("silo.json", 30)):
        assert same_on_1_and_2_threads(asset, frames), asset


def test_mesh_collider_bitwise_across_thread_counts():
    """The rock's distance field is baked on the thread count given (min and integer
    atomics only), and pebbles land on it."""
    assert same_on_1_and_2_threads("rockfall.json", 24)


def test_seed_changes_the_result():
    sims = [takifx.Simulation.from_file(ASSETS / "pbd_basic.json", seed=s) for s in (1, 1, 2)]
    for s in sims:
        s.step(5)
    pos = [s.particles("Spheres")["Position"] for s in sims]
    assert np.array_equal(pos[0], pos[1])
    assert not np.array_equal(pos[0], pos[2])
    assert hashlib.sha256(pos[0].tobytes()).hexdigest()


def test_gauss_seidel_turning_grains_bitwise_across_thread_counts():
    """The Gauss-Seidel solve (slabs of cells swept in parallel, each contact writing
    both spheres) with rolling friction: sand_column's falling column of 2750 grains."""
    assert same_on_1_and_2_threads("sand_column.json", 40)


def test_an_emitter_past_the_serial_thresholds_bitwise_across_thread_counts(tmp_path):
    """Past bind.SERIAL_PARTICLES an emitter's blocks run in parallel on 2 threads, and
    on the launching thread in a program of one (bind.SERIAL_ONE_THREAD): the same
    particles and counters either way (pbd_10k at 20,000 spheres, with friction)."""
    import json

    from takifx.runtime.bind import SERIAL_PARTICLES

    g = json.loads((ASSETS / "pbd_10k.json").read_text())
    em = g["emitters"][0]
    em["capacity"] = em["emitter_update"][0]["count"] = 20_000
    assert em["capacity"] > SERIAL_PARTICLES
    em["simulation_stages"][1]["modules"][0].update(static_friction=0.3, kinetic_friction=0.2)
    path = tmp_path / "pbd_20k.json"
    path.write_text(json.dumps(g))
    one, two = digests(path, 12, 1, 2)
    assert one == two
