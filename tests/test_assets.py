"""Every shipped asset loads, compiles and steps 120 frames headless without NaN."""

import json

import numpy as np
import pytest
from conftest import ASSETS

import takifx

# the graphs in assets/ and those of its library (parents; module scripts are not graphs)
ALL = sorted(p.name for p in ASSETS.glob("*.json")) + sorted(
    f"library/{p.name}" for p in (ASSETS / "library").glob("*.json")
    if "emitters" in json.loads(p.read_text()))


def test_the_four_issue_assets_ship():
    assert {"pbd_basic.json", "pbd_unyielding.json", "pbd_10k.json", "fountain.json",
            "library/grains.json"} <= set(ALL)


def fountain_shows_birth_death_and_ground(sim):
    """240 frames: drops are born and die (over 100 deaths), and none is under the ground."""
    died = 0
    for _ in range(240):
        sim.step()
        died += sim.stats("Drops")["died"]
    p = sim.particles("Drops")
    assert died > 100
    assert (p["Position"][:, 2] >= p["CollisionRadius"] - 1e-3).all()  # nothing under the ground


def grid_cell_covers_the_largest_contact(sim):
    """pbd_10k's grid cell is at least the largest sphere's diameter (its radii are set at
    spawn: frame 1 has them all)."""
    g = json.loads((ASSETS / "pbd_10k.json").read_text())
    grid = g["emitters"][0]["data_interfaces"]["Grid"]
    cell = min(s / n for s, n in zip(grid["world_bbox_size"], grid["num_cells"]))
    sim.step(1)
    assert cell >= 2 * sim.particles("Spheres")["CollisionRadius"].max()
    sim.step(119)


def silo_discharges_through_its_orifice_only(sim):
    """Grains leave the silo only through the orifice (the flux stat counts every grain
    under the floor), none pass through the tube's wall, and the bowl holds them."""
    through = 0
    for _ in range(120):
        sim.step()
        through += sim.stats("Grains")["crossed"]
    x = sim.particles("Grains")["Position"].astype(np.float64)
    below = x[:, 2] < 0
    assert through > 150
    assert below.sum() == through
    assert (np.hypot(x[~below, 0], x[~below, 1]) < 12.0).all()  # in the tube
    assert (np.linalg.norm(x, axis=1) < 60.0).all()  # in the bowl
    assert sim.stats("Grains")["grid_out_of_grid"] == 0


def rockfall_grains_settle_on_and_around_the_mesh_rock(sim):
    """The rock is a closed mesh collider: no pebble inside it (its brute-force signed
    distance, less a fifth of a voxel's interpolation), some resting on its top, none
    lost, all at rest after 4 s."""
    trimesh = pytest.importorskip("trimesh")
    import reference as ref

    sim.step(240)
    p = sim.particles("Pebbles")
    rock = trimesh.load(ASSETS / "meshes" / "rock.obj", force="mesh")
    local = (p["Position"].astype(np.float64) - [0, 0, 16.5]) / 30.0
    clearance = ref.mesh_sdf(local, np.asarray(rock.triangles)) * 30.0 - p["CollisionRadius"]
    assert len(local) == 600 and clearance.min() > -0.3, clearance.min()
    assert ((clearance < 0.5) & (p["Position"][:, 2] > 35.0)).sum() >= 5
    stats = sim.stats("Pebbles")
    assert stats["grid_out_of_grid"] == 0 and stats["grid_overflow"] == 0
    assert np.linalg.norm(p["Velocity"], axis=1).mean() < 0.05


def debris_tumbles_then_rolls_to_rest(sim):
    """The chunks' spin comes from their contacts: on the ground they roll (the contact
    point's slip small against their speed), and rolling resistance brings them to rest."""
    sim.step(120)
    p = sim.particles("Chunks")
    r, x, v, w = (p[k].astype(np.float64) for k in ("CollisionRadius", "Position", "Velocity",
                                                      "AngularVelocity"))
    slip = v + np.cross(w, -r[:, None] * np.array([0.0, 0.0, 1.0]))
    fast = (np.abs(x[:, 2] - r) < 0.05) & (np.linalg.norm(v[:, :2], axis=1) > 10.0)
    rolls = np.linalg.norm(slip[:, :2], axis=1) < 0.1 * np.linalg.norm(v[:, :2], axis=1)
    assert fast.sum() > 20 and rolls[fast].mean() > 0.8
    sim.step(180)
    p = sim.particles("Chunks")
    assert np.linalg.norm(p["Velocity"], axis=1).max() < 0.05
    assert np.linalg.norm(p["AngularVelocity"], axis=1).max() < 0.05


# What an asset claims beyond stepping cleanly, checked on the same run (one build and
# one run of each asset, not one for the claim and one more for the 120 frames): each
# steps the Simulation itself, at least 120 frames.
CLAIMS = {"fountain.json": fountain_shows_birth_death_and_ground,
          "pbd_10k.json": grid_cell_covers_the_largest_contact,
          "silo.json": silo_discharges_through_its_orifice_only,
          "rockfall.json": rockfall_grains_settle_on_and_around_the_mesh_rock,
          "debris.json": debris_tumbles_then_rolls_to_rest}


def test_every_claim_is_of_a_shipped_asset():
    assert set(CLAIMS) <= set(ALL)


@pytest.mark.parametrize("name", ALL)
def test_asset_steps_120_frames_and_holds_its_claims(name):
    """Every asset steps 120 frames (or its claim's frames) with no NaN, and holds what
    CLAIMS says of it."""
    sim = takifx.Simulation.from_file(ASSETS / name)
    CLAIMS.get(name, lambda s: s.step(120))(sim)
    assert sim.frame >= 120
    for em in sim.emitter_names:
        p = sim.particles(em)
        assert len(p["UniqueID"]) > 0
        for k, v in p.items():
            if v.dtype.kind == "f":
                assert np.isfinite(v).all(), (em, k)
        assert sim.stats(em)["nan_count"] == 0


def test_unyielding_asset_is_about_a_third_red():
    sim = takifx.Simulation.from_file(ASSETS / "pbd_unyielding.json")
    sim.step(1)
    p = sim.particles("Spheres")
    u = p["Unyielding"]
    assert 0.15 < u.mean() < 0.55
    assert np.allclose(p["Color"][u], [1.0, 0.1, 0.1, 1.0])
    assert np.allclose(p["Color"][~u], [0.2, 0.4, 1.0, 1.0])
