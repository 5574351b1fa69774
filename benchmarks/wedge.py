"""Wedge throughput: variants per minute of `takifx wedge` (a local Ray on this machine,
1 thread per task) against the same variants run one after the other with
`takifx run` (every core each), in the same invocation, both writing their .rrd.

    python benchmarks/wedge.py                       # pbd_10k, 8 variants x 120 frames
    python benchmarks/wedge.py --graph assets/pbd_basic.json --frames 240 --variants 16
    python benchmarks/wedge.py --cold                # both sides from an empty kernel cache
    python benchmarks/wedge.py --quick               # pbd_basic, 4 variants x 20 frames

Prints a table; numbers are for this machine only (read the ratio).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TAKIFX = str(Path(sys.executable).with_name("takifx"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--graph", default=str(ROOT / "assets" / "pbd_10k.json"))
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--variants", type=int, default=8, help="seeds 1..N")
    ap.add_argument("--threads", type=int, default=1, help="threads per wedge task")
    ap.add_argument("--cold", action="store_true", help="empty Taichi kernel cache per side")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    if a.quick:
        a.graph, a.frames, a.variants = str(ROOT / "assets" / "pbd_basic.json"), 20, 4
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)

        def side_env(name: str) -> dict:
            if not a.cold:
                return env
            return dict(env, TI_OFFLINE_CACHE_FILE_PATH=str(tmp / f"cache_{name}"))

        out = tmp / "wedge"
        t0 = time.perf_counter()
        r = subprocess.run([TAKIFX, "wedge", a.graph, "--seeds", f"1-{a.variants}",
                            "--frames", str(a.frames), "--out", str(out), "--threads",
                            str(a.threads), "--no-sheet"], env=side_env("wedge"),
                           capture_output=True, text=True)
        wedge_s = time.perf_counter() - t0
        if r.returncode != 0:
            sys.exit(f"takifx wedge failed:\n{r.stderr}")
        results = [json.loads(p.read_text()) for p in sorted(out.glob("v*/result.json"))]
        compiled = sum(bool(x.get("compiled")) for x in results)
        workers = len({x["pid"] for x in results})
        t0 = time.perf_counter()
        for x in results:
            folder = out / f"v{x['index']:04d}-{x['key']}"
            r = subprocess.run([TAKIFX, "run", str(folder / "graph.json"), "--frames",
                                str(a.frames), "--rrd", str(tmp / "alone.rrd")],
                               env=side_env("runs"), capture_output=True, text=True)
            if r.returncode != 0:
                sys.exit(f"takifx run failed:\n{r.stderr}")
        runs_s = time.perf_counter() - t0
    n = len(results)
    rows.append(("takifx wedge (local Ray, %d thread/task, %d workers; %d of %d variants "
                 "compiled)" % (a.threads, workers, compiled, n), wedge_s))
    rows.append(("takifx run, one after the other (all cores each)", runs_s))
    print(f"\n{Path(a.graph).name}: {n} variants x {a.frames} frames on {os.cpu_count()} cores"
          + (" (cold kernel cache)" if a.cold else ""))
    print("| side | wall s | variants/min | vs one after the other |\n|---|---:|---:|---:|")
    for name, s in rows:
        print(f"| {name} | {s:.1f} | {n * 60 / s:.1f} | {runs_s / s:.2f}x |")


if __name__ == "__main__":
    main()
