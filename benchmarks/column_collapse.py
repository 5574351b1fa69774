"""Granular column collapse in a channel against Lube et al. 2005 (PRE 72, 041301).

    python benchmarks/column_collapse.py                       # a = 0.5, 1, 2, 4, L0 = 10 d
    python benchmarks/column_collapse.py --a 1 2 --l0 40 --mu 0.4 0.3 --floor-mu 0.8 0.7 \
        --substeps 24 --iterations 4 --solver gauss_seidel   # converged (docs/physics.md)
    python benchmarks/column_collapse.py --a 1 2 --l0 40 --cost   # ms/frame of the settings

It prints the measured normalised runout (L_inf - L0) / L0 beside Lube's 1.2 a
(a < 2.3) or 1.9 a^(2/3) and the ratio, for the settings given. benchmarks/physics.py's
column rows (asserted by the tests) are its a ~ 0.5, 1 and 2 at L0 = 20 d (a ~ 0.5:
40 d), solver gauss_seidel 24 x 4 (the Jacobi solve converges at 64 x 4, ~2.4x the
frame time: --cost); a ~ 4 (32 x 8) is its slow row. The scene
(built here from real modules): grains of d = 2 cm filled by
random_packing_location (phi 0.29) behind a gate at x = L0 in a channel W wide
(frictionless side walls: a 2D collapse), settled for 2 s under gravity, then the gate
is moved away (a value edit, no recompile) and the deposit left 2 s. H0 is the settled
column's top (99.5th percentile of z, plus a radius); the front is the end of the
continuous deposit: the farthest x, scanning from the back wall in 0.25 cm steps, up to
which every 2 cm slice of the channel holds at least 3 grain centres (half a monolayer
across 6 d). docs/physics.md has what it measured.
"""

import argparse
import copy
import math

import numpy as np

R = 1.0  # grain radius, cm
MASS = 0.004


def lube(a: float) -> float:
    return 1.2 * a if a < 2.3 else 1.9 * a ** (2 / 3)


def graph(a: float, L0: float, W: float, mu, floor_mu, rr: float, substeps: int,
          iterations: int, seed: int = 5, **solver) -> dict:
    """The column behind its gate (the gate is the collision box at x = L0)."""
    fill_h = a * L0 * 0.6 / 0.29 + 4 * R  # a random fill of phi 0.29 settles to ~0.6
    n = int(0.6 * L0 * W * a * L0 / (4 / 3 * math.pi * R ** 3))
    length = max(120.0, L0 * (2.5 + 1.5 * lube(a)))
    top = fill_h + 10
    nx, ny, nz = (int(math.ceil(v / (2 * R))) for v in (length, W, top))
    turning = {"rolling": True, "rolling_resistance": rr}
    return {"name": "column_collapse", "seed": seed, "fixed_dt": 1 / 60, "emitters": [{
        "name": "Grains", "capacity": n, "substeps": substeps,
        "emitter_update": [{"module": "spawn_burst_instantaneous", "count": n}],
        "particle_spawn": [
            {"module": "initialize_particle", "mass": MASS, "lifetime": 1e9,
             "color": [0.85, 0.7, 0.45, 1.0]},
            {"module": "set_parameters", "values": {
                "Particles.CollisionRadius": R, "Particles.RotationalInertia": 0.4 * MASS * R * R}},
            {"module": "random_packing_location", "size": [L0, W, fill_h],
             "center": [L0 / 2, 0, fill_h / 2], "radius": R, "count": n, "seed": seed}],
        "particle_update": [{"module": "gravity_force"}, {"module": "solve_forces_and_velocity"}],
        "simulation_stages": [
            {"name": "Populate Grid", "modules": [{"module": "populate_neighbor_grid", "grid": "Grid"}]},
            {"name": "Collide", "iterations": iterations, "modules": [
                {"module": "pbd_particle_collision", "grid": "Grid", "static_friction": mu[0],
                 "kinetic_friction": mu[1], "sleep_speed": 1.0, **turning, **solver},
                {"module": "collision",  # the floor, the back wall and the gate
                 "planes": [{"point": [0, 0, 0], "normal": [0, 0, 1]},
                            {"point": [0, 0, 0], "normal": [1, 0, 0]}],
                 "boxes": [{"center": [L0 + 1.0, 0, top / 2], "size": [2.0, W + 4, top + 20],
                            "inside": False}],
                 "static_friction": floor_mu[0], "kinetic_friction": floor_mu[1], **turning},
                {"module": "collision",  # the channel's side walls, frictionless
                 "planes": [{"point": [0, W / 2, 0], "normal": [0, -1, 0]},
                            {"point": [0, -W / 2, 0], "normal": [0, 1, 0]}],
                 "static_friction": 0.0, "kinetic_friction": 0.0}]}],
        "data_interfaces": {"Grid": {"type": "neighbor_grid_3d", "num_cells": [nx, ny, nz],
                                     "world_bbox_size": [2 * R * nx, 2 * R * ny, 2 * R * nz],
                                     "center": [R * nx - 2 * R, 0, R * nz - 2 * R]}},
        "renderers": [{"type": "sphere", "radius": "Particles.CollisionRadius"}]}]}


def front(x: np.ndarray, slice_w: float = 2 * R, need: int = 3, step: float = 0.25) -> float:
    """The end of the continuous deposit (the module docstring)."""
    xs = np.sort(x)
    end = slice_w  # the first slice, against the back wall
    while True:
        nxt = end + step
        if np.searchsorted(xs, nxt) - np.searchsorted(xs, nxt - slice_w) < need:
            return end
        end = nxt


def collapse(a: float, L0: float = 20.0, W: float = 12.0, mu=(0.5, 0.4), floor_mu=(0.5, 0.4),
             rr: float = 0.4, substeps: int = 16, iterations: int = 4, settle_s: float = 2.0,
             run_s: float = 2.0, seed: int = 5, **solver) -> dict:
    import takifx
    from takifx.graph import compile_data
    from takifx.graph.load import Locator

    g = graph(a, L0, W, mu, floor_mu, rr, substeps, iterations, seed, **solver)
    sim = takifx.Simulation(compile_data(g, Locator(None, {})))
    sim.step(round(settle_s * 60))
    p = sim.particles("Grains")
    x, z = p["Position"][:, 0], p["Position"][:, 2]
    H0 = float(np.percentile(z[x < L0], 99.5)) + R
    open_gate = copy.deepcopy(g)
    gate = open_gate["emitters"][0]["simulation_stages"][1]["modules"][1]["boxes"][0]
    gate["center"] = [gate["center"][0], 0, -1000.0]
    assert sim.reload(compile_data(open_gate, Locator(None, {})))["kind"] == "values"
    sim.step(round(run_s * 60))
    p = sim.particles("Grains")
    a0 = H0 / L0
    runout = (front(p["Position"][:, 0]) - L0) / L0
    return {"a": a0, "runout": runout, "lube": lube(a0), "ratio": runout / lube(a0),
            "grains": len(p["Position"]), "still": float(np.linalg.norm(p["Velocity"], axis=1).mean()),
            "lost": sim.stats("Grains").get("grid_out_of_grid", 0)}


SETTINGS = (("jacobi", 16, 4), ("jacobi", 64, 4), ("gauss_seidel", 16, 4),
            ("gauss_seidel", 24, 4), ("gauss_seidel", 24, 8))


def cost(a: float, L0: float, settings=SETTINGS, settle: int = 40, frames: int = 15,
         mu=(0.4, 0.3), floor_mu=(0.8, 0.7), rr: float = 0.4) -> dict:
    """ms per frame of each (solver, substeps, iterations) on the column while it settles
    (after `settle` frames), the settings' frames interleaved in one process (this
    machine drifts by tens of percent over minutes), medians."""
    import time

    import takifx
    from takifx.graph import compile_data
    from takifx.graph.load import Locator

    sims = {}
    for solver, substeps, iterations in settings:
        g = graph(a, L0, 12.0, mu, floor_mu, rr, substeps, iterations, solver=solver)
        sim = takifx.Simulation(compile_data(g, Locator(None, {})))
        sim.step(settle)
        sims[(solver, substeps, iterations)] = sim
    times = {k: [] for k in sims}
    for _ in range(frames):
        for k, sim in sims.items():
            t = time.perf_counter()
            sim.step()
            times[k].append(time.perf_counter() - t)
    return {k: 1e3 * float(np.median(v)) for k, v in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--a", type=float, nargs="+", default=[0.5, 1.0, 2.0, 4.0])
    ap.add_argument("--l0", type=float, default=20.0, help="column length, cm (d = 2 cm)")
    ap.add_argument("--mu", type=float, nargs=2, default=[0.5, 0.4], help="grains: static, kinetic")
    ap.add_argument("--floor-mu", type=float, nargs=2, default=[0.5, 0.4])
    ap.add_argument("--rolling-resistance", type=float, default=0.4)
    ap.add_argument("--substeps", type=int, default=16)
    ap.add_argument("--iterations", type=int, default=4)
    ap.add_argument("--settle", type=float, default=2.0, help="s before the gate opens")
    ap.add_argument("--run", type=float, default=2.0, help="s after")
    ap.add_argument("--seed", type=int, default=5, help="the fill's")
    ap.add_argument("--sor", type=float, default=1.0, help="pbd sor_omega")
    ap.add_argument("--stack-scaling", type=float, default=0.0, help="pbd stack_mass_scaling")
    ap.add_argument("--cap", type=float, default=None, help="pbd max_depenetration_speed")
    ap.add_argument("--solver", default="jacobi", choices=["jacobi", "gauss_seidel"],
                    help="pbd solver")
    ap.add_argument("--cost", action="store_true", help="ms/frame of the Jacobi and "
                    "Gauss-Seidel settings of docs/physics.md on each column, interleaved")
    o = ap.parse_args()
    if o.cost:
        for a in o.a:
            print(f"a {a:g}, L0 {o.l0:g} cm: " + ", ".join(
                f"{s} {n} x {k} {ms:.1f} ms" for (s, n, k), ms in cost(a, o.l0).items()), flush=True)
        return
    solver = {"sor_omega": o.sor, "stack_mass_scaling": o.stack_scaling, "solver": o.solver}
    if o.cap is not None:
        solver["max_depenetration_speed"] = o.cap
    print(f"L0 {o.l0:g} cm ({o.l0 / (2 * R):g} d), grains mu {o.mu}, floor mu {o.floor_mu}, "
          f"rolling_resistance {o.rolling_resistance}, {o.substeps} x {o.iterations}, {solver}")
    print("| a (settled) | grains | (L_inf - L0) / L0 | Lube | ratio | lost |")
    print("|---:|---:|---:|---:|---:|---:|")
    for a in o.a:
        r = collapse(a, o.l0, mu=o.mu, floor_mu=o.floor_mu, rr=o.rolling_resistance,
                     substeps=o.substeps, iterations=o.iterations, settle_s=o.settle,
                     run_s=o.run, seed=o.seed, **solver)
        print(f"| {r['a']:.2f} | {r['grains']} | {r['runout']:.2f} | {r['lube']:.2f} | "
              f"{r['ratio']:.2f} | {r['lost']} |", flush=True)


if __name__ == "__main__":
    main()
