"""Logging cost: Recorder.log_frame (read back + Rerun, to an .rrd) vs Simulation.step.

    python benchmarks/logging.py            # N = 10k, 100k, 1M
    python benchmarks/logging.py --quick    # N = 10k

Both measured in the same process on the same frames; prints ms each and the ratio.
Target: logging <= 10% of the frame at 100k.
"""

import os
import sys

# This file is named after the issue that asked for it, and `python benchmarks/logging.py`
# puts benchmarks/ first on sys.path, where it would shadow the standard `logging`.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

import argparse  # noqa: E402
import importlib.util  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402


def _pbd_frame():
    spec = importlib.util.spec_from_file_location("pbd_frame", os.path.join(_HERE, "pbd_frame.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def measure(n: int, frames: int) -> tuple[float, float]:
    import takifx  # noqa: I001  (first: it quiets Taichi's banner)
    from takifx.runtime.preview import Recorder
    import taichi as ti

    sim = takifx.Simulation.from_dict(_pbd_frame().scaled_graph(n))
    with tempfile.TemporaryDirectory() as d:
        rec = Recorder(sim, rrd=Path(d) / "log.rrd")
        sim.step(3)
        rec.log_frame()
        step, log = [], []
        for _ in range(frames):
            t = time.perf_counter()
            sim.step()
            ti.sync()
            t1 = time.perf_counter()
            rec.log_frame()
            t2 = time.perf_counter()
            step.append((t1 - t) * 1e3)
            log.append((t2 - t1) * 1e3)
        rec.close()
    return statistics.median(step), statistics.median(log)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    sizes = [10_000] if a.quick else [10_000, 100_000, 1_000_000]
    print("N | step ms | log ms | log / (step + log)")
    print("- | ------- | ------ | ------------------")
    for n in sizes:
        step, log = measure(n, 5 if a.quick or n >= 1_000_000 else 20)
        print(f"{n:,} | {step:.2f} | {log:.2f} | {log / (step + log):.1%}")


if __name__ == "__main__":
    main()
