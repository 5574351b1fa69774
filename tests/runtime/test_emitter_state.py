"""emitter_state: loops, delays and completion, against a reference built from the loop
windows (bursts at each loop's start and inside it, rates over the active part of each
frame), and the kill on completion."""

import math

import pytest
from conftest import problems_after, system

import takifx

DT = 1.0 / 60.0


def windows(duration, delay, loops, first_only, until):
    """The [start, end) emitter ages of every loop that starts before `until`."""
    out, k = [], 0
    while (loops is None or k < loops):
        start = delay + k * duration if first_only else k * (delay + duration) + delay
        if start >= until:
            break
        out.append((start, start + duration))
        k += 1
    return out


def expected(frames, duration, delay, loops, first_only, burst=None, rate=0.0):
    """Newborns per frame: a burst `burst` = (count, time in the loop) in every loop, and
    `rate` per second over the part of each frame inside a loop (fractions carried)."""
    wins = windows(duration, delay, loops, first_only, (frames + 1) * DT)
    out, carry, t1 = [], 0.0, 0.0
    for _ in range(frames):
        t0, t1 = t1, t1 + DT  # the runtime's clock: a sum of frames
        n = 0
        if burst is not None:
            count, at = burst
            n += count * sum(1 for s, e in wins if at < duration and t0 <= s + at < t1)
        active = sum(max(0.0, min(t1, e) - max(t0, s)) for s, e in wins)
        total = carry + rate * active
        n += math.floor(total + 1e-6)  # as the runtime: a count within 1e-6 is reached
        carry = total - math.floor(total + 1e-6)
        out.append(n)
    return out


def graph(state: dict, burst=None, rate=0.0) -> dict:
    scripts = [{"module": "emitter_state", **state}]
    if burst is not None:
        scripts.append({"module": "spawn_burst_instantaneous", "count": burst[0],
                        "spawn_time": burst[1]})
    if rate:
        scripts.append({"module": "spawn_rate", "spawn_rate": rate})
    return system({"capacity": 5000, "emitter_update": scripts,
                   "particle_spawn": [{"module": "initialize_particle", "lifetime": 100.0}]})


CASES = [
    # infinite loops of 0.31 s after 0.2 s delays; a burst 0.05 s into each loop
    (dict(loop_duration=0.31, loop_delay=0.2), (7, 0.05), 0.0, None, False),
    # three loops, delayed once; a rate over the loops only
    (dict(loop_behavior="multiple", loop_count=3, loop_duration=0.37, loop_delay=0.11,
          delay_first_loop_only=True), None, 150.0, 3, True),
    # one loop: a burst at its start and a rate, then nothing more
    (dict(loop_behavior="once", loop_duration=0.5, loop_delay=0.3), (20, 0.0), 90.0, 1, False),
]


@pytest.mark.parametrize("state,burst,rate,loops,first_only", CASES)
def test_scripts_spawn_in_the_loop_windows_at_their_loop_age(state, burst, rate, loops,
                                                              first_only):
    sim = takifx.Simulation.from_dict(graph(state, burst, rate))
    frames = 150
    got = []
    for _ in range(frames):
        sim.step(1)
        got.append(sim.stats("E")["spawned"])
    want = expected(frames, state["loop_duration"], state["loop_delay"], loops, first_only,
                    burst, rate)
    assert got == want
    assert sum(want) > 0 and want.count(0) > 10  # delays and completion: frames without any


def test_a_burst_at_loop_start_fires_in_every_loop_even_inside_a_frame():
    """0.3 + 0.013 s loops start at ages that fall inside frames; each fires once."""
    sim = takifx.Simulation.from_dict(graph(dict(loop_duration=0.313), (5, 0.0)))
    sim.step(120)  # 2 s: loops start at 0, 0.313, ..., 1.878: 7 loops
    assert sim.alive("E") == 5 * 7


def test_kill_on_completion_removes_the_particles_in_the_frame_it_completes():
    sim = takifx.Simulation.from_dict(graph(dict(loop_behavior="once", loop_duration=0.25,
                                                 inactive_response="kill"), rate=120.0))
    alive = []
    for _ in range(30):
        sim.step(1)
        alive.append(sim.alive("E"))
        if sim.stats("E")["killed_on_completion"]:
            assert sim.stats("E")["died"] == sim.stats("E")["killed_on_completion"] == alive[-2]
    done = math.floor(0.25 / DT)  # the frame [15 dt, 16 dt) holds 0.25 s
    assert alive[done - 1] == 30 and alive[done:] == [0] * (30 - done)
    complete = takifx.Simulation.from_dict(graph(dict(loop_behavior="once", loop_duration=0.25),
                                                 rate=120.0))
    complete.step(30)
    assert complete.alive("E") == 30  # "complete": they live on; nothing more spawns


def test_emitter_state_must_come_first():
    got = problems_after(graph({}, rate=10.0), lambda g: g["emitters"][0]["emitter_update"].reverse())
    assert "make it the first call of emitter_update" in got["emitters[0].emitter_update[1].module"]


def test_a_spawn_rate_follows_a_curve_of_the_emitter_or_loop_age():
    """spawn_rate {"curve": ..., "of": "Emitter.Age"} ramps over the emitter's life;
    of Emitter.LoopedAge it ramps again in every loop (evaluated at each piece's start)."""
    ramp = [[0.0, 0.0], [1.0, 600.0]]
    for of, state in (("Emitter.Age", None), ("Emitter.LoopedAge", dict(loop_duration=0.5))):
        scripts = ([{"module": "emitter_state", **state}] if state else []) + [
            {"module": "spawn_rate", "spawn_rate": {"curve": ramp, "of": of}}]
        sim = takifx.Simulation.from_dict(system({"capacity": 5000, "emitter_update": scripts}))
        got, carry, t = [], 0.0, 0.0
        want = []
        for _ in range(90):
            sim.step(1)
            got.append(sim.stats("E")["spawned"])
            pieces = [(t, DT)]
            if state:  # a loop starts at every 0.5 s: a frame across one is two pieces
                cut = math.floor((t + DT) / 0.5) * 0.5
                pieces = [(t % 0.5, cut - t), (0.0, t + DT - cut)] if t < cut else [(t % 0.5, DT)]
            total = carry + sum(min(a, 1.0) * 600.0 * d for a, d in pieces)
            want.append(math.floor(total + 1e-6))
            carry = total - want[-1]
            t += DT
        assert got == want, of
        assert sum(got[:30]) < sum(got[30:60])


def test_emitter_ages_are_not_known_in_particle_stages():
    g = system({"particle_spawn": [{"module": "initialize_particle", "mass": {
        "curve": [[0, 1], [1, 2]], "of": "Emitter.Age"}}]})
    got = problems_after(g, lambda g: None)
    assert "Emitter.Age is known in emitter_update" in got["emitters[0].particle_spawn[0].mass"]
