"""Fuzz validate and run with malformed graphs (tests/fuzzing.py) and print, per
category: tried / clean (a GraphError with places) / accepted / traceback / hang / crash,
for validate and for a 2-frame run of what validate accepts.

    python benchmarks/fuzz.py               # 1,000 graphs, 2 workers
    python benchmarks/fuzz.py --n 200 --workers 1 --timeout 30
    python benchmarks/fuzz.py --quick       # 40 graphs (the CI smoke)

Each graph runs in a worker process (a crash or a hang past --timeout is counted and the
worker replaced); a traceback is any exception other than takifx's own GraphError.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from fuzzing import CATEGORIES, mutant  # noqa: E402

WORKER = r"""
import json, sys, traceback
from pathlib import Path
sys.path.insert(0, sys.argv[1])
from fuzzing import mutant, prepare
folder = Path(sys.argv[2]); prepare(folder)
from takifx.graph import GraphError, compile_file
import takifx
for line in sys.stdin:
    seed, run = json.loads(line)
    category, name, raw = mutant(seed)
    path = folder / "g.json"
    path.write_bytes(raw)
    out = {"seed": seed, "category": category, "asset": name}
    def emit(**kw):
        out.update(kw); print(json.dumps(out), flush=True)
    try:
        plan = compile_file(path)
    except GraphError as e:
        placed = all(p.file and (p.path or p.line or p.message) for p in e.problems)
        emit(validate="clean" if e.problems and placed else "traceback",
             detail="" if placed else "a problem without a place")
        continue
    except BaseException as e:
        emit(validate="traceback", detail=f"{type(e).__name__}: {str(e)[:200]}"); continue
    if not run:
        emit(validate="accepted"); continue
    print(json.dumps({"seed": seed, "started": "run"}), flush=True)
    try:
        sim = takifx.Simulation(plan)
        sim.step(2)
        emit(validate="accepted", run="clean")
    except GraphError:
        emit(validate="accepted", run="clean")
    except BaseException as e:
        last = traceback.extract_tb(e.__traceback__)[-1]
        emit(validate="accepted", run="traceback",
             detail=f"{type(e).__name__}: {str(e)[:200]} ({last.filename}:{last.lineno})")
"""


class Worker:
    def __init__(self, folder: str):
        self.folder = folder
        self.proc = subprocess.Popen([sys.executable, "-c", WORKER, str(ROOT / "tests"), folder],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True, bufsize=1,
                                     env={**os.environ, "TI_LOG_LEVEL": "error"})

    def ask(self, seed: int, run: bool, timeout: float) -> dict:
        import select

        self.proc.stdin.write(json.dumps([seed, run]) + "\n")
        self.proc.stdin.flush()
        phase, end = "validate", time.time() + timeout
        while True:
            ready, _, _ = select.select([self.proc.stdout], [], [], max(0.0, end - time.time()))
            if not ready:
                self.proc.kill()
                return {"seed": seed, phase: "hang"}
            line = self.proc.stdout.readline()
            if not line:
                self.proc.wait()
                return {"seed": seed, phase: "crash", "detail": f"exit {self.proc.returncode}"}
            r = json.loads(line)
            if r.get("started") == "run":
                phase, end = "run", time.time() + timeout
                continue
            return r

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.wait(timeout=10)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="graphs to generate")
    ap.add_argument("--start", type=int, default=0, help="first seed")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds before a hang")
    ap.add_argument("--no-run", action="store_true", help="validate only")
    ap.add_argument("--quick", action="store_true", help="40 graphs, validate and run")
    args = ap.parse_args()
    n = 40 if args.quick else args.n
    seeds = list(range(args.start, args.start + n))
    results: list[dict] = []
    t0 = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        from concurrent.futures import ThreadPoolExecutor

        def lane(k: int) -> None:
            folder = os.path.join(tmp, f"w{k}")
            os.makedirs(folder)
            w = Worker(folder)
            for seed in seeds[k::args.workers]:
                cat = mutant(seed)[0]
                r = w.ask(seed, not args.no_run, args.timeout)
                r.setdefault("category", cat)
                if r.get("validate") in ("hang", "crash") or r.get("run") in ("hang", "crash"):
                    w = Worker(folder)  # the old one is dead or killed
                results.append(r)
            w.close()

        with ThreadPoolExecutor(args.workers) as pool:
            list(pool.map(lane, range(args.workers)))
    wall = time.time() - t0
    table: dict[str, Counter] = defaultdict(Counter)
    for r in results:
        c = table[r["category"]]
        c["tried"] += 1
        c["v_" + r.get("validate", "?")] += 1
        if "run" in r:
            c["r_" + r["run"]] += 1
    cols = ["tried", "v_clean", "v_accepted", "v_traceback", "v_hang", "v_crash",
            "r_clean", "r_traceback", "r_hang", "r_crash"]
    print(f"fuzz: {len(results)} graphs from seeds {seeds[0]}..{seeds[-1]}, {wall:.0f} s, "
          f"{args.workers} workers, hang = over {args.timeout:g} s")
    print("| category | " + " | ".join(c.replace("v_", "validate ").replace("r_", "run ")
                                      for c in cols) + " |")
    print("|---|" + "---:|" * len(cols))
    total: Counter = Counter()
    for cat in CATEGORIES:
        c = table.get(cat, Counter())
        total.update(c)
        print(f"| {cat} | " + " | ".join(str(c[k]) for k in cols) + " |")
    print("| all | " + " | ".join(str(total[k]) for k in cols) + " |")
    bad = [r for r in results if r.get("validate") in ("traceback", "hang", "crash")
           or r.get("run") in ("traceback", "hang", "crash")]
    for r in bad[:20]:
        print(f"  seed {r['seed']} ({r['category']}): validate={r.get('validate')} "
              f"run={r.get('run', '-')} {r.get('detail', '')}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
