"""Physics validation: each scene of assets/validation/ measured against its analytic value.

    python benchmarks/physics.py            # the table (docs/physics.md holds a copy)
    python benchmarks/physics.py --quick    # skip the 10k iterations-vs-substeps table
    python benchmarks/physics.py --slow     # only the tall column collapses (~20 min)

tests/test_physics.py asserts the same rows within their tolerances (values, not times).
Units: cm, s, kg; g = 980 cm/s^2 along -z.
"""

import argparse
import copy
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "assets" / "validation"
G = 980.0


@dataclass
class Row:
    scene: str
    quantity: str
    measured: float
    analytic: float | None
    tolerance: str
    ok: bool

    @property
    def error(self) -> str:
        if self.analytic in (None, 0):
            return "-"
        return f"{abs(self.measured - self.analytic) / abs(self.analytic):.1%}"


def scene(name: str) -> dict:
    return json.loads((SCENES / f"{name}.json").read_text())


def sim_of(graph: dict):
    import takifx

    return takifx.Simulation.from_dict(graph)


def modules_named(graph: dict, name: str) -> list[dict]:
    em = graph["emitters"][0]
    calls = em["particle_update"] + [c for s in em.get("simulation_stages", []) for c in s["modules"]]
    return [c for c in calls if c["module"] == name]


def set_friction(graph: dict, mus: float, muk: float) -> dict:
    g = copy.deepcopy(graph)
    for c in modules_named(g, "pbd_particle_collision") + modules_named(g, "collision"):
        c["static_friction"], c["kinetic_friction"] = mus, muk
    return g


# ---- scenes ---------------------------------------------------------------------------

def sliding() -> list[Row]:
    g = scene("slide")
    muk = modules_named(g, "collision")[0]["kinetic_friction"]
    v0 = g["emitters"][0]["particle_spawn"][0]["values"]["Particles.Velocity"][0]
    sim = sim_of(g)
    dt = g["fixed_dt"]
    speeds, xs = [], []
    for _ in range(int(3.0 / dt)):
        sim.step()
        p = sim.particles("P")
        speeds.append(p["Velocity"][0, 0])
        xs.append(p["Position"][0, 0])
    speeds = np.array(speeds)
    moving = speeds > 0.2 * v0
    t = np.arange(1, len(speeds) + 1) * dt
    decel = -np.polyfit(t[moving], speeds[moving], 1)[0]
    stop = xs[-1]
    a, d = muk * G, v0 ** 2 / (2 * muk * G)
    return [Row("slide on a plane", "deceleration cm/s^2", decel, a, "5%", abs(decel - a) <= 0.05 * a),
            Row("slide on a plane", "stopping distance cm", stop, d, "5%", abs(stop - d) <= 0.05 * d)]


def slope(theta_deg: float) -> tuple[float, float, dict]:
    g = scene("slope")
    th = math.radians(theta_deg)
    n = [-math.sin(th), 0.0, math.cos(th)]
    c = modules_named(g, "collision")[0]
    c["planes"] = [{"normal": n, "point": [0, 0, 0]}]
    r = g["emitters"][0]["particle_spawn"][0]["values"]["Particles.CollisionRadius"]
    g["emitters"][0]["particle_spawn"][0]["values"]["Particles.Position"] = [x * r for x in n]
    sim = sim_of(g)
    x0 = np.array([x * r for x in n])
    steps = int(round(2.0 / g["fixed_dt"]))
    sim.step(steps)
    drift = float(np.linalg.norm(sim.particles("P")["Position"][0] - x0))
    return drift, r, c


def slopes() -> list[Row]:
    rows = []
    _, _, c = slope(0.0)
    mus, muk = c["static_friction"], c["kinetic_friction"]
    crit = math.degrees(math.atan(mus))
    below, above = crit - 6.0, crit + 8.0
    drift, r, _ = slope(below)
    rows.append(Row(f"slope {below:.1f} deg < atan(mu_s)", "drift over 2 s / radius", drift / r,
                    0.0, "< 1%", drift < 0.01 * r))
    drift, r, _ = slope(above)
    th = math.radians(above)
    want = 0.5 * G * (math.sin(th) - muk * math.cos(th)) * 2.0 ** 2
    rows.append(Row(f"slope {above:.1f} deg > atan(mu_s)", "slide distance in 2 s, cm", drift,
                    want, "slides; 5%", abs(drift - want) <= 0.05 * want))
    return rows


def roll(normal, v0=(0.0, 0.0, 0.0), spin=(0.0, 0.0, 0.0), mur=0.0, seconds=2.0):
    """The roll scene (a solid sphere, I = 0.4 m r^2, rolling on one plane): speeds and
    spin rates |w| r each frame, and the time."""
    g = scene("roll")
    em = g["emitters"][0]
    c = modules_named(g, "collision")[0]
    c["planes"], c["rolling_resistance"] = [{"normal": list(normal), "point": [0, 0, 0]}], mur
    vals = em["particle_spawn"][0]["values"]
    r = vals["Particles.CollisionRadius"]
    n = np.asarray(normal) / np.linalg.norm(normal)
    vals["Particles.Position"] = list(n * r)
    vals["Particles.Velocity"], vals["Particles.AngularVelocity"] = list(v0), list(spin)
    sim = sim_of(g)
    speed, rate = [], []
    for _ in range(int(round(seconds / g["fixed_dt"]))):
        sim.step()
        p = sim.particles("P")
        speed.append(float(np.linalg.norm(p["Velocity"][0])))
        rate.append(float(np.linalg.norm(p["AngularVelocity"][0])) * r)
    t = np.arange(1, len(speed) + 1) * g["fixed_dt"]
    return np.array(speed), np.array(rate), t


def rolling() -> list[Row]:
    rows = []
    th = math.radians(20.0)  # below atan(mu_s = 0.5): a sliding sphere would stick
    speed, rate, t = roll((-math.sin(th), 0.0, math.cos(th)))
    a, want = np.polyfit(t[5:], speed[5:], 1)[0], 5 / 7 * G * math.sin(th)
    rows.append(Row("sphere on a 20 deg slope, mu_s 0.5, rolling", "acceleration cm/s^2", a, want,
                    "5/7 g sin; 5%", abs(a - want) <= 0.05 * want))
    slip = float(np.abs(rate[5:] / speed[5:] - 1).max())
    rows.append(Row("sphere on a 20 deg slope", "max | |w| r / |v| - 1 |", slip, 0.0,
                    "rolls without slipping; < 1%", slip < 0.01))
    v0 = 200.0
    speed, rate, t = roll((0.0, 0.0, 1.0), v0=(v0, 0.0, 0.0), seconds=1.0)
    rows.append(Row("launched sliding at 200 cm/s, mu_k 0.3", "rolling speed cm/s", speed[-1],
                    5 / 7 * v0, "5/7 v0; 2%", abs(speed[-1] - 5 / 7 * v0) <= 0.02 * 5 / 7 * v0))
    mur, r = 0.05, scene("roll")["emitters"][0]["particle_spawn"][0]["values"]["Particles.CollisionRadius"]
    speed, rate, t = roll((0.0, 0.0, 1.0), v0=(v0, 0.0, 0.0), spin=(0.0, v0 / r, 0.0), mur=mur)
    moving = speed > 0.2 * v0
    a, want = -np.polyfit(t[moving], speed[moving], 1)[0], 5 / 7 * mur * G
    rows.append(Row(f"rolling at 200 cm/s, rolling_resistance {mur}", "deceleration cm/s^2", a,
                    want, "5/7 mu_r g; 5%", abs(a - want) <= 0.05 * want))
    return rows


def bed() -> list[Row]:
    out = {}
    for mu in (0.0, 0.5):
        g = set_friction(scene("bed"), mu, mu)
        sim = sim_of(g)
        sim.step(1)
        x0 = float(sim.particles("P")["Position"][-1, 0])
        sim.step(int(1.0 / g["fixed_dt"]))
        sim_x = sim.particles("P")["Position"][-1]
        assert sim_x[2] > 10.0, "the slider must stay on the bed"
        out[mu] = float(sim_x[0]) - x0
    ratio = out[0.5] / out[0.0]
    return [Row("slide over unyielding bed", "distance in 1 s, mu 0.5 / mu 0", ratio, None,
                "< 0.5 (friction decelerates)", ratio < 0.5)]


def stack() -> list[Row]:
    g = scene("stack")
    sim = sim_of(g)
    sim.step(1)
    top0 = sim.particles("P")["Position"][-1].copy()
    worst = 0.0
    for _ in range(int(10.0 / g["fixed_dt"])):
        sim.step()
        worst = max(worst, float(np.linalg.norm(sim.particles("P")["Position"][-1] - top0)))
    r = g["emitters"][0]["particle_spawn"][0]["values"]["Particles.CollisionRadius"]
    em = g["emitters"][0]
    pbd = modules_named(g, "pbd_particle_collision")[0]
    how = (f"substeps {em.get('substeps', 1)}, iterations {em['simulation_stages'][1]['iterations']}, "
           f"stack_mass_scaling {pbd.get('stack_mass_scaling', 0)}")
    return [Row(f"column of 10 ({how})", "top drift over 10 s / radius", worst / r, 0.0, "< 1%",
                worst < 0.01 * r)]


def repose(mu: float, rolling_resistance: float | None = None) -> float:
    """The pile's angle of repose; with rolling_resistance the grains turn (solid
    spheres), with that resistance on grain and ground contacts."""
    g = set_friction(scene("pile"), mu, 0.8 * mu)
    if rolling_resistance is not None:
        vals = g["emitters"][0]["particle_spawn"][1]["values"]
        vals["Particles.RotationalInertia"] = 0.4 * vals["Particles.CollisionRadius"] ** 2
        for c in modules_named(g, "pbd_particle_collision") + modules_named(g, "collision"):
            c["rolling"], c["rolling_resistance"] = True, rolling_resistance
    sim = sim_of(g)
    sim.step(int(7.0 / g["fixed_dt"]))
    p = sim.particles("P")
    x, r = p["Position"].astype(np.float64), float(p["CollisionRadius"][0])
    rho = np.hypot(x[:, 0] - np.median(x[:, 0]), x[:, 1] - np.median(x[:, 1]))
    height = np.percentile(x[:, 2], 99) - r
    base = np.percentile(rho, 95)
    return math.degrees(math.atan2(height, base))


def piles() -> list[Row]:
    mus = (0.0, 0.2, 0.5, 1.0)
    angles = [repose(m) for m in mus]
    mono = all(b > a for a, b in zip(angles, angles[1:]))
    return [Row(f"pile, mu = {m}", "angle of repose, deg", a, None,
                "increases with mu" if k == 0 else "", mono) for k, (m, a) in enumerate(zip(mus, angles))]


def rolling_piles() -> list[Row]:
    murs = (0.0, 0.3)
    angles = [repose(0.5, m) for m in murs]
    rises = angles[1] > angles[0] + 10.0
    return [Row(f"pile, mu = 0.5, turning grains, rolling_resistance {m}", "angle of repose, deg",
                a, None, "rises with rolling_resistance (> 10 deg)" if k == 0 else "", rises)
            for k, (m, a) in enumerate(zip(murs, angles))]


BEVERLOO = {"C": 0.58, "k": 1.4, "exponent": 2.5}  # Beverloo et al. 1961; Nedderman 1992


def as_hopper(g: dict, hole: float, half_angle: float) -> None:
    """silo_discharge with a conical hopper for a floor: a funnel from the tube's radius
    down to the orifice, `half_angle` degrees from the vertical, below the tube; the
    gate, the flux plane, the kill box and the grid moved down with the orifice."""
    col = modules_named(g, "collision")[0]
    tube = col["funnels"][0]["top_radius"]
    height = (tube - hole) / math.tan(math.radians(half_angle))
    col["funnels"].append({"center": [0.0, 0.0, -height / 2], "top_radius": tube,
                           "bottom_radius": hole, "height": height})
    col["discs"] = []
    col["rectangles"][0]["center"] = [0.0, 0.0, -height - 1.0]
    modules_named(g, "measure_flux")[0]["point"] = [0.0, 0.0, -height]
    modules_named(g, "kill_particles_in_volume")[0]["center"] = [0.0, 0.0, -height - 25.0]
    grid = g["emitters"][0]["data_interfaces"]["Grid"]
    cells = math.ceil((86.0 + height) / 2.0)
    grid["num_cells"][2], grid["world_bbox_size"][2] = cells, 2.0 * cells
    grid["center"][2] = 78.0 - cells


def silo_rates(holes=(4.0, 4.5, 5.0, 5.5, 6.0), settle=40, rest=120, transient=15, window=80,
               hopper: float | None = None):
    """The silo_discharge scene (2000 grains of d = 2 cm in a tube of 30 cm over a disc,
    the orifice closed by a gate while the bed settles): for each orifice radius the
    steady discharge (grains/s over `window` frames after `transient`), the two halves
    of that window, the fill's packing fraction before the gate opens, and the bed's mean
    speed then (the first orifice's bed settles for `rest` frames, the others for
    `settle`). One Simulation: the orifice and the gate are value edits (no recompile).
    With `hopper` (a half-angle, degrees) the floor is a conical hopper (as_hopper)."""
    from takifx.graph import compile_data
    from takifx.graph.load import Locator

    def graph(hole: float, gate: bool) -> dict:
        g = scene("silo_discharge")
        col = modules_named(g, "collision")[0]
        col["discs"][0]["hole_radius"] = hole
        if hopper is not None:
            as_hopper(g, hole, hopper)
        if not gate:
            col["rectangles"] = [{**col["rectangles"][0], "center": [0.0, 0.0, -1000.0]}]
        return g

    sim = sim_of(graph(holes[0], True))
    dt = scene("silo_discharge")["fixed_dt"]
    out = []
    for hole in holes:
        sim.reload(compile_data(graph(hole, True), Locator(None, {})))
        sim.reset()
        sim.step(rest if hole == holes[0] else settle)
        phi = sim.stats("Grains")["packing_fraction"]
        still = float(np.linalg.norm(sim.particles("Grains")["Velocity"], axis=1).mean())
        sim.reload(compile_data(graph(hole, False), Locator(None, {})))
        crossed = []
        for _ in range(transient + window):
            sim.step()
            crossed.append(sim.stats("Grains")["crossed"])
        c = np.array(crossed[transient:])
        half = window // 2
        out.append((hole, c.sum() / (window * dt), c[:half].sum(), c[half:].sum(), phi, still))
    return out


WINDOW_S = 80 / 60  # silo_rates' window, s


def free_exponent(D: np.ndarray, n: np.ndarray, d: float) -> float:
    """Beverloo's exponent fitted with k: the k whose log-log line fits best, its slope."""
    best = None
    for kk in np.linspace(0.0, 2.5, 251):
        x, y = np.log(D - kk * d), np.log(np.maximum(n, 1e-9))
        b, a = np.polyfit(x, y, 1)
        res = float(((a + b * x - y) ** 2).sum())
        if best is None or res < best[0]:
            best = (res, b)
    return best[1]


def beverloo() -> list[Row]:
    """Beverloo's law W = C rho_b sqrt(g) (D - k d)^(5/2), as grains/s: rho_b is the
    fill's packing fraction over a grain's volume."""
    d = 2.0
    rates = silo_rates()
    D = np.array([2 * h for h, *_ in rates])
    n = np.array([w for _, w, *_ in rates])
    phi = float(np.mean([r[4] for r in rates]))
    slope, icpt = np.polyfit(D, n ** 0.4, 1)  # the 5/2 law is a line in W^(2/5)
    k = -icpt / slope / d
    C = slope ** 2.5 * (4 / 3 * math.pi * (d / 2) ** 3) / (phi * math.sqrt(G))
    exponent = free_exponent(D, n, d)
    # its counting noise: refit Poisson draws of the same counts (a seeded bootstrap)
    counts = n * WINDOW_S
    rng = np.random.default_rng(0)
    spread = float(np.std([free_exponent(D, rng.poisson(counts) / WINDOW_S, d)
                           for _ in range(100)]))
    drift = abs(sum(r[3] for r in rates) / sum(r[2] for r in rates) - 1)  # summed: less noise
    still = rates[0][5]
    how = "silo, d 2 cm, D 8-12 cm, 16 substeps x 4, sleep_speed 1"
    return [
        Row(f"{how}: the settled fill", "packing fraction", phi, None, "0.55-0.64 (random packing)",
            0.55 <= phi <= 0.64),
        Row(f"{how}: the fill after 2 s", "mean |v|, cm/s", still, 0.0, "at rest: < 0.05",
            still < 0.05),
        Row(f"{how}: Beverloo, exponent 5/2", "C", C, BEVERLOO["C"], "0.45-0.7", 0.45 <= C <= 0.7),
        Row(f"{how}: Beverloo, exponent 5/2", "k", k, BEVERLOO["k"], "1.2-2.0", 1.2 <= k <= 2.0),
        # reported: over D/d 4-6 the joint fit of k and the exponent is ill-conditioned
        # (2.0-2.8 across settings that all hold C and k; docs/physics.md)
        Row(f"{how}: Beverloo, free", f"exponent (counting noise +- {spread:.2f})", exponent,
            BEVERLOO["exponent"], "reported (k and exponent trade off over D/d 4-6)", True),
        Row(f"{how}: discharge", "|second half / first half - 1|, all orifices", drift, 0.0,
            "rate independent of fill height; < 10%", drift < 0.1),
    ]


def poured_bed() -> list[Row]:
    """1600 grains (d = 2 cm) poured from a random non-overlapping cloud (φ 0.3,
    random_packing_location) into a 21 x 13 cm box: the settled bed's packing fraction in
    its interior after 3 s, and its motion then: the mean displacement over the next
    0.5 s, and the mean of the Velocity attribute (what a renderer's motion blur or a
    speed-based kill reads), each at rest."""
    sim = sim_of(scene("poured_bed"))
    sim.step(180)
    phi = sim.stats("Grains")["packing_fraction"]
    p = sim.particles("Grains")
    x0, reported = p["Position"].astype(np.float64), float(np.linalg.norm(p["Velocity"], axis=1).mean())
    sim.step(30)
    moved = float(np.linalg.norm(sim.particles("Grains")["Position"] - x0, axis=1).mean()) / 0.5
    how = "poured bed, d 2 cm, 1600 grains, 16 substeps x 4, sleep_speed 1"
    return [Row(f"{how}: after 3 s", "packing fraction", phi, None, "0.55-0.64 (random packing)",
                0.55 <= phi <= 0.64),
            Row(f"{how}: after 3 s", "mean displacement / time, cm/s", moved, 0.0,
                "at rest: < 0.05", moved < 0.05),
            Row(f"{how}: after 3 s", "mean |Velocity|, cm/s", reported, 0.0,
                "at rest: < 0.05", reported < 0.05)]


# grains, floor, mu_r: rolling resistance 0.4 (0.3 until 2026-12-24 put a ~ 2 at 1.23-1.29
# of Lube over seeds, at the band's edge; docs/physics.md)
COLUMN_FRICTION = dict(mu=(0.4, 0.3), floor_mu=(0.8, 0.7), rr=0.4)


def collapse_rows(a: float, L0: float, substeps: int, iterations: int, law: str,
                  detail: str = "", lost: str | None = None, **timing) -> list[Row]:
    """One column collapse solved to convergence by the Gauss-Seidel solve
    (COLUMN_FRICTION; column_collapse.py): its runout within 0.8-1.25 of Lube's (`law`
    names it) and its grains lost (none)."""
    from column_collapse import R, collapse

    r = collapse(a, L0, substeps=substeps, iterations=iterations, solver="gauss_seidel",
                 **COLUMN_FRICTION, **timing)
    how = (f"column collapse, L0 {L0 / (2 * R):g} d, a {r['a']:.2f}, {r['grains']} grains, "
           f"gauss_seidel {substeps} substeps x {iterations}{detail}")
    return [Row(how, "runout (L_inf - L0) / L0", r["runout"], r["lube"],
                f"Lube et al. 2005{law}; within 0.8-1.25 of it (#8)", 0.8 <= r["ratio"] <= 1.25),
            Row(lost or f"{how}: grains", "outside the grid", r["lost"], 0.0, "none lost",
                r["lost"] == 0)]


def column() -> list[Row]:
    """Granular column collapse in a channel (benchmarks/column_collapse.py: a random
    fill behind a gate, frictionless side walls, the gate moved away by a value edit)
    against Lube et al. 2005's (L_inf - L0) / L0 = 1.2 a, at a ~ 1 with a column 20
    grains across, solved to convergence by the Gauss-Seidel solve at 24 x 4 (the
    Jacobi solve needs 64 x 4: docs/physics.md)."""
    return collapse_rows(1.0, 40.0, 24, 4, ": 1.2 a",
                         ", grains mu 0.4/0.3, floor 0.8/0.7, rolling_resistance 0.4",
                         "column collapse: grains", settle_s=1.0, run_s=1.0)


def column_deep() -> list[Row]:
    """The column collapse of column() at a ~ 2: 40 grains deep (settled 2 s, run 2 s)."""
    return collapse_rows(2.0, 40.0, 24, 4, ": 1.2 a")


def column_wide() -> list[Row]:
    """The column collapse of column() at a ~ 0.5: 40 grains across, 1.5 s + 1.5 s
    (2 s + 2 s gives 1.10 of Lube against 1.09)."""
    return collapse_rows(0.5, 80.0, 24, 4, ": 1.2 a", settle_s=1.5, run_s=1.5)


# The aspect ratio the suite has no room for, solved to convergence: a ~ 4, 80 grains
# deep, needs 8 iterations and 32 substeps (docs/physics.md: the error grows with the
# depth squared; at 24 x 8 it sat at 1.25-1.27 of Lube over seeds 5-7, at the band's
# edge, at 32 x 8 1.20), ~1.5 minutes on 2 cores (1:26, 2026-12-24): `python benchmarks/physics.py --slow`,
# or the tests with TAKIFX_SLOW=1.
TALL_COLUMNS = ((4.0, 40.0, 32, 8, 1.5),)  # a, L0 cm, substeps, iterations, settle = run s


def columns_tall() -> list[Row]:
    """The column collapse of column() at a ~ 4."""
    return [row for a, L0, substeps, iterations, t in TALL_COLUMNS
            for row in collapse_rows(a, L0, substeps, iterations, ": 1.9 a^(2/3)",
                                     settle_s=t, run_s=t)]


ROSE_TANAKA = -0.35  # W ~ (tan theta)^-0.35 below the stagnant zone's angle (Rose & Tanaka 1956)


def hopper() -> list[Row]:
    """Conical hoppers of half-angle 30 and 20 degrees with the silo's orifice D/d = 5:
    each faster than the flat-bottomed silo (a hopper's walls replace the stagnant zone),
    the steeper faster by Rose & Tanaka's factor (tan 20 / tan 30)^-0.35 = 1.175, and
    each rate independent of the fill height."""
    flat = silo_rates(holes=(5.0,), rest=60)[0]
    steep, wide = (silo_rates(holes=(5.0,), rest=60, hopper=a)[0] for a in (20.0, 30.0))
    want = (math.tan(math.radians(20)) / math.tan(math.radians(30))) ** ROSE_TANAKA
    ratio = steep[1] / wide[1]
    # each half of the window counts ~300-400 grains: the halves' ratio carries
    # sqrt(1/c1 + 1/c2), ~7-8%, of Poisson noise; the band is 2 sigma of the hopper's own
    drift, band = max((abs(r[3] / r[2] - 1), 2 * math.sqrt(1 / r[2] + 1 / r[3]))
                      for r in (steep, wide))
    how = "hopper, d 2 cm, D 10 cm, 16 substeps x 4, sleep_speed 1"
    return [
        Row(f"{how}: half-angle 30 deg", "rate / flat-bottomed silo's", wide[1] / flat[1], None,
            "> 1 (Rose & Tanaka's factor >= 1)", wide[1] > flat[1]),
        # the counts (about 600 and 750 in the window) carry +-4% Poisson noise each
        Row(f"{how}: 20 deg against 30 deg", "rate ratio", ratio, want,
            "Rose & Tanaka (tan ratio)^-0.35; within 10% (2 sigma of counting)",
            abs(ratio / want - 1) < 0.1),
        Row(f"{how}: discharge", "|second half / first half - 1|, the hopper drifting more", drift,
            0.0, f"rate independent of fill height; < {band:.1%} (2 sigma of counting)",
            drift < band),
    ]


def pair(positions, velocities, masses, frames=1, **pbd):
    """Two spheres of radius 1 in zero gravity (assets/validation/pair.json) with these
    pbd_particle_collision inputs: their particles after `frames` frames, and before."""
    g = scene("pair")
    modules_named(g, "pbd_particle_collision")[0].update(pbd)
    sim = sim_of(g)
    m = np.array(masses, float)
    state = {"Position": np.array(positions, float), "Velocity": np.array(velocities, float),
             "Mass": m, "CollisionRadius": np.ones(2), "RotationalInertia": 0.4 * m,
             "AngularVelocity": np.zeros((2, 3))}
    sim.set_particles("P", state)
    sim.step(frames)
    return state, sim.particles("P")


FOERSTER = (("glass", 0.97), ("cellulose acetate", 0.87))  # Foerster et al. 1994, Phys. Fluids 6


def restitution() -> list[Row]:
    """Head-on collisions of equal spheres at 120 cm/s: the rebound (vB - vA) / v0 is the
    input's e (the velocity pass after the position iterations, Mueller et al. 2020)."""
    rows = []
    v0 = 120.0
    for name, e in (*FOERSTER, ("half", 0.5)):
        _, p = pair([[-2.5, 0, 0], [0.5, 0, 0]], [[v0, 0, 0], [0, 0, 0]], [1, 1], restitution=e)
        got = float(p["Velocity"][1, 0] - p["Velocity"][0, 0]) / v0
        rows.append(Row(f"head-on pair, equal masses, restitution {e} ({name})",
                        "rebound (vB - vA) / v0", got, e, "2%", abs(got / e - 1) < 0.02))
    return rows


ONE_SIDED = {"expr": "0.5 if Particles.UniqueID < 0.5 else 0.0"}  # A: 0.5, B: 0


def momentum() -> list[Row]:
    """Isolated pairs, each input that once broke it: total momentum after one frame
    against before, relative to the momentum that moved (the larger sum of m |v| of the
    two states); float32 rounding is ~1e-7."""
    still = [[0, 0, 0], [0, 0, 0]]
    cases = (
        ("friction 0.5 on A, 0 on B, oblique", [[-1.5, 0, 0], [0.8, 0.9, 0]], [[60, 0, 0], [0, 0, 0]],
         [1, 1], {"static_friction": ONE_SIDED, "kinetic_friction": ONE_SIDED}),
        ("stack_mass_scaling 0.5, resting overlap", [[0, 0, 0], [0, 0, 1.6]], still, [1, 1],
         {"stack_mass_scaling": 0.5}),
        ("max_depenetration_speed 5, masses 4:1", [[0, 0, 0], [1.2, 0, 0]], still, [4, 1],
         {"max_depenetration_speed": 5.0}),
        ("restitution 0.9, masses 3:1", [[-2.5, 0, 0], [0.5, 0, 0]], [[120, 0, 0], [-30, 0, 0]],
         [3, 1], {"restitution": 0.9}),
        ("rolling, rolling_resistance 0.1, friction 0.5, masses 1:2", [[-1.5, 0, 0], [0.8, 0.9, 0]],
         [[60, 0, 0], [0, 0, 0]], [1, 2], {"rolling": True, "rolling_resistance": 0.1,
                                            "static_friction": 0.5, "kinetic_friction": 0.4}),
    )
    rows = []
    for name, x, v, m, inputs in cases:
        before, p = pair(x, v, m, **inputs)
        mass = np.array(m, float)[:, None]
        p0, v1 = (mass * before["Velocity"]).sum(0), p["Velocity"].astype(np.float64)
        scale = max((mass * np.abs(before["Velocity"])).sum(), (mass * np.abs(v1)).sum())
        drift = float(np.linalg.norm((mass * v1).sum(0) - p0) / scale)
        rows.append(Row(f"isolated pair: {name}", "|momentum change| / momentum moved", drift, 0.0,
                        "float32: < 1e-5", drift < 1e-5))
    # A bed: each contact's correction is shared by mass, then each particle averages its
    # own by its contact count (Jacobi averaging, the seed's and Macklin 2014's), which is
    # not symmetric between two particles of different counts: reported.
    # With averaging "pair" each contact's correction is divided by the larger count of
    # its two particles instead: both get the same impulse, and the bed keeps its momentum.
    # The Gauss-Seidel solve resolves each contact whole on both spheres: it keeps it too.
    for averaging, solver in (("particle", "jacobi"), ("pair", "jacobi"),
                              ("particle", "gauss_seidel")):
        g = scene("depenetration")
        g["emitters"][0]["particle_spawn"][0]["mass"] = {"random_range": [1.0, 4.0]}
        for call in modules_named(g, "pbd_particle_collision"):
            call["averaging"] = averaging
            if solver == "gauss_seidel":  # with friction too
                call.update(solver=solver, static_friction=0.4, kinetic_friction=0.3)
        sim = sim_of(g)
        sim.step(1)
        p = sim.particles("P")
        mv = p["Mass"][:, None].astype(np.float64) * p["Velocity"]
        drift = float(np.linalg.norm(mv.sum(0)) / np.linalg.norm(mv, axis=1).sum())
        if solver == "gauss_seidel":
            rows.append(Row("the same bed, solver gauss_seidel, friction 0.4/0.3",
                            "|momentum| / sum m|v| after frame 1", drift, 0.0, "float32: < 1e-5",
                            drift < 1e-5))
        elif averaging == "particle":
            rows.append(Row("1000 overlapping spheres at rest, masses 1-4", "|momentum| / sum "
                            "m|v| after frame 1", drift, 0.0,
                            "reported (Jacobi averaging by each particle's count)", True))
        else:
            rows.append(Row("the same bed, averaging pair", "|momentum| / sum m|v| after frame 1",
                            drift, 0.0, "float32: < 1e-5", drift < 1e-5))
    return rows


def depenetration() -> list[Row]:
    rows = []
    for cap in (30.0, None):
        g = scene("depenetration")
        pbd = modules_named(g, "pbd_particle_collision")[0]
        if cap is None:
            pbd.pop("max_depenetration_speed", None)
        else:
            pbd["max_depenetration_speed"] = cap
        sim = sim_of(g)
        sim.step(1)
        peak = float(np.linalg.norm(sim.particles("P")["Velocity"], axis=1).max())
        if cap is None:
            rows.append(Row("1000 overlapping, no cap (Niagara)", "peak speed after frame 1, cm/s",
                            peak, None, "reported", True))
        else:
            rows.append(Row(f"1000 overlapping, cap {cap:g} cm/s", "peak speed after frame 1, cm/s",
                            peak, cap, "<= cap", peak <= cap * (1 + 1e-4)))
    return rows


def box() -> list[Row]:
    g = scene("box")
    sim = sim_of(g)

    def energy():
        p = sim.particles("P")
        return float(0.5 * (p["Mass"] * (p["Velocity"].astype(np.float64) ** 2).sum(1)).sum())

    sim.step(1)
    e0 = energy()
    worst = 0.0
    for _ in range(int(10.0 / g["fixed_dt"])):
        sim.step()
        worst = max(worst, energy() / e0 - 1.0)
    return [Row("closed box, no gravity/friction", "max KE increase over 10 s", worst, 0.0,
                "<= 1%", worst <= 0.01),
            Row("closed box, no gravity/friction", "KE after 10 s / KE after frame 1",
                energy() / e0, None, "reported (PBD contacts are inelastic)", True)]


def overlap_after(sim_state, iterations: int, substeps: int) -> float:
    import takifx

    g = json.loads((ROOT / "assets" / "pbd_10k.json").read_text())
    em = g["emitters"][0]
    em["emitter_update"] = []
    em["substeps"] = substeps
    em["simulation_stages"][1]["iterations"] = iterations
    sim = takifx.Simulation.from_dict(g)
    sim.set_particles("Spheres", sim_state)
    sim.step(1)
    p = sim.particles("Spheres")
    return overlaps(p["Position"].astype(np.float64), p["CollisionRadius"].astype(np.float64))


def overlaps(x: np.ndarray, r: np.ndarray) -> tuple[float, float]:
    """(deepest, mean) sphere-sphere overlap over touching pairs, brute force in blocks."""
    worst, total, count = 0.0, 0.0, 0
    for lo in range(0, len(x), 512):
        d = np.linalg.norm(x[lo:lo + 512, None] - x[None], axis=2)
        o = r[lo:lo + 512, None] + r[None] - d
        o[d < 1e-9] = 0.0
        touching = o > 0
        worst = max(worst, float(o.max()))
        total += float(o[touching].sum())
        count += int(touching.sum())
    return worst, total / max(count, 1)


def iterations_vs_substeps() -> list[tuple[int, int, tuple[float, float]]]:
    import takifx

    sim = takifx.Simulation.from_file(ROOT / "assets" / "pbd_10k.json")
    sim.step(90)
    keep = ("Position", "Velocity", "Mass", "Scale", "CollisionRadius", "Previous.Position",
            "Lifetime", "Color", "RotationalInertia", "UniqueID")
    state = {k: v for k, v in sim.particles("Spheres").items() if k in keep}
    return [(it, sub, overlap_after(state, it, sub)) for it, sub in ((8, 1), (4, 2), (2, 4), (1, 8))]


SCENES_ALL = (sliding, slopes, rolling, bed, stack, piles, rolling_piles, beverloo, hopper,
              poured_bed, column, column_deep, column_wide, restitution, momentum, depenetration,
              box)
SCENES_SLOW = (columns_tall,)  # not in the default table nor in CI's tests: 1.5 minutes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the 10k table")
    ap.add_argument("--slow", action="store_true",
                    help="only the rows CI has no room for (the a ~ 4 column, ~1.5 min)")
    a = ap.parse_args()
    rows = [r for f in (SCENES_SLOW if a.slow else SCENES_ALL) for r in f()]
    head = ("scene", "quantity", "measured", "analytic", "error", "tolerance", "ok")
    print(" | ".join(head))
    print(" | ".join("-" * len(h) for h in head))
    for r in rows:
        an = "-" if r.analytic is None else f"{r.analytic:.4g}"
        print(f"{r.scene} | {r.quantity} | {r.measured:.4g} | {an} | {r.error} | {r.tolerance} | "
              f"{'yes' if r.ok else 'NO'}")
    if not (a.quick or a.slow):
        print("\nresidual max overlap after one frame, pbd_10k after 90 frames, equal cost "
              "(iterations x substeps = 8):")
        print("iterations | substeps | max overlap cm | mean overlap cm")
        print("---------- | -------- | -------------- | ---------------")
        for it, sub, (worst, mean) in iterations_vs_substeps():
            print(f"{it} | {sub} | {worst:.4f} | {mean:.4f}")
    sys.exit(0 if all(r.ok for r in rows) else 1)


if __name__ == "__main__":
    main()
