"""runtime/backend.py patches Taichi 1.7's front end and launch path for speed
(TAKIFX_TAICHI_PATCHES=0 turns every one off): the reference scenes step bitwise the
same with the patches off as on."""

import os
import subprocess
import sys

from conftest import ROOT

# scenes that between them compile every kind of kernel the patches touch: Jacobi PBD
# with lists (pbd_basic), Gauss-Seidel with rolling and sleep (sand_column), events and
# a spawn handler (sparks_on_impact), colliders with rolling (debris)
SCENES = {"pbd_basic.json": 40, "sand_column.json": 2, "sparks_on_impact.json": 40,
          "debris.json": 30}

DIGESTS = """
import hashlib, sys
import takifx
from takifx.runtime import backend
for name, frames in %r.items():
    sim = takifx.Simulation.from_file(%r + "/assets/" + name, arch="cpu")
    sim.step(frames)
    h = hashlib.sha256()
    for e in sim.emitter_names:
        for k, v in sorted(sim.particles(e).items()):
            h.update(k.encode()); h.update(v.tobytes())
        h.update(repr(sorted((k, v) for k, v in sim.stats(e).items() if k != "ms")).encode())
    print(name, h.hexdigest())
from taichi.lang import util
print("patched", backend.PATCHED, getattr(util.get_traceback, "_takifx", False))
"""


def digests(patches: str) -> tuple[list[str], str]:
    env = dict(os.environ, TAKIFX_TAICHI_PATCHES=patches)
    r = subprocess.run([sys.executable, "-c", DIGESTS % (SCENES, str(ROOT))],
                       capture_output=True, text=True, env=env, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    lines = r.stdout.strip().splitlines()
    return lines[:-1], lines[-1]


def test_the_taichi_patches_change_speed_never_results():
    on, said_on = digests("1")
    off, said_off = digests("0")
    assert said_on == "patched True True" and said_off == "patched False False"
    assert len(on) == len(SCENES)
    assert on == off
