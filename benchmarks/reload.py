"""Live-edit latency: Simulation.reload of pbd_basic, then its first frame.

    python benchmarks/reload.py

What `takifx preview` does on a save, without the watcher: each edit is applied to the
running simulation (built with the preview's headroom, and recording, so read-back
kernels exist), and the first frame after it is timed (it includes any compile). Edits:
a value, stage kernels recompiled in place (friction leaving zero, and back), a new
attribute (drag: its kernels in place), capacity within the headroom (in place, nothing
compiled: the headroom is the capacity's serial class, bind.headroom_capacity) and past
it (a rebuild, compiling every kernel for the new class). Goals (#15): a value edit
<= 50 ms, a structural edit <= 500 ms.
"""

import copy
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    import takifx  # noqa: I001  (first: it quiets Taichi's banner)
    from takifx.graph import compile_data

    g = json.loads((ROOT / "assets" / "pbd_basic.json").read_text())

    def pbd(h):
        return h["emitters"][0]["simulation_stages"][1]["modules"][0]

    def friction(mu):
        def edit(h):
            pbd(h)["static_friction"], pbd(h)["kinetic_friction"] = mu, 0.8 * mu
        return edit

    def value(h):
        h["user"]["AttractionStrength"] = 900.0

    def drag(h):
        h["emitters"][0]["particle_update"].insert(2, {"module": "drag", "drag": 0.1})

    def capacity(n):
        def edit(h):
            h["emitters"][0]["capacity"] = n
        return edit

    edits = [("value (AttractionStrength)", value), ("friction 0 -> 0.5", friction(0.5)),
             ("friction 0.5 -> 0 (compiled before)", friction(0.0)),
             ("friction 0 -> 0.5 (compiled before)", friction(0.5)),
             ("drag inserted (new attribute)", drag), ("back to the asset", lambda h: None),
             ("capacity 64 -> 65 (within the headroom)", capacity(65)),
             ("capacity 65 -> 20", capacity(20)),
             ("capacity 20 -> 500 (within the headroom: its serial class)", capacity(500)),
             ("capacity 500 -> 513 (past it, a new serial class: rebuilt)", capacity(513)),
             ("capacity 513 -> 16000 (within the new headroom)", capacity(16000)),
             ("back to the asset (a serial class again: rebuilt)", lambda h: None)]
    t = time.perf_counter()
    sim = takifx.Simulation(compile_data(g), headroom=True)  # as preview builds it
    sim.step(3)
    sim.particles("Spheres")  # as the preview's recording does every frame
    print(f"pbd_basic built and 3 frames: {time.perf_counter() - t:.2f} s")
    print("| edit | kind | in place | reload ms | first frame ms | total ms |")
    print("|---|---|---|---:|---:|---:|")
    for what, fn in edits:
        h = copy.deepcopy(g)
        fn(h)
        plan = compile_data(h)
        t = time.perf_counter()
        r = sim.reload(plan)
        t1 = time.perf_counter()
        sim.step()
        sim.particles("Spheres")
        t2 = time.perf_counter()
        recompiled = r.get("recompiled", {})
        inplace = "- (rebuilt)" if r["kind"] == "structural" and not recompiled else \
            "; ".join(", ".join(v) or "nothing compiled" for v in recompiled.values()) or "-"
        print(f"| {what} | {r['kind']} | {inplace} | {(t1 - t) * 1e3:.0f} | "
              f"{(t2 - t1) * 1e3:.0f} | {(t2 - t) * 1e3:.0f} |")
        sim.step(2)


if __name__ == "__main__":
    sys.exit(main())
