"""Validation does not depend on what the process ran before (issue 41, class 5): Taichi
sets the CPU's flush-to-zero and denormals-are-zero flags, after which a float compare
reads a float64 denormal as 0; numbers below float32's normal range are refused on their
bits, and a grid's cells must be normal float32 numbers. An allocation that fails at
raised limits is one line with the size asked for."""

import json
import os
import resource
import subprocess
import sys
from pathlib import Path

ASSETS = Path(__file__).resolve().parents[2] / "assets"

SCRIPT = """
import json, sys
from takifx.graph import GraphError, compile_data
import taichi as ti

g = json.loads(sys.argv[1])

def said():
    try:
        compile_data(g)
    except GraphError as e:
        return [str(p) for p in e.problems]
    return "ok"

before = said()
ti.init(arch=ti.cpu)
x = ti.field(ti.f32, 4)

@ti.kernel
def touch():
    x[0] = 1.0

touch()
print(json.dumps([before, said()]))
"""


def grid_graph(size, cells=(4, 4, 4)) -> dict:
    g = json.loads((ASSETS / "pbd_basic.json").read_text())
    g["emitters"][0]["data_interfaces"]["Grid"].update(world_bbox_size=size, num_cells=cells)
    return g


def problems_before_and_after_taichi(tmp_path, g) -> list:
    script = tmp_path / "judge.py"  # Taichi reads a kernel's source from its file
    script.write_text(SCRIPT)
    out = subprocess.run([sys.executable, str(script), json.dumps(g)], capture_output=True,
                         text=True, timeout=300, env={**os.environ, "TI_SKIP_VERSION_CHECK": "ON"})
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_denormal_box_is_refused_whether_or_not_taichi_ran(tmp_path):
    before, after = problems_before_and_after_taichi(tmp_path, grid_graph([5e-324, 400, 400]))
    assert before == after, (before, after)
    (p,) = before
    assert p == ("<graph>: emitters[0].data_interfaces.Grid.world_bbox_size[0]: 5e-324 is below "
                 "float32's smallest normal number (1.175e-38): the simulation would read it "
                 "as 0 or a denormal; write 0 or a larger number"), p


def test_cells_below_float32s_normal_range_are_refused(tmp_path):
    before, after = problems_before_and_after_taichi(
        tmp_path, grid_graph([1e-37, 400, 400], (400, 4, 4)))
    assert before == after
    assert before[0] == ("<graph>: emitters[0].data_interfaces.Grid.world_bbox_size: 1e-37 cm "
                         "over 400 cells (axis 0) makes cells below float32's smallest normal "
                         "number (1.175e-38 cm)"), before


def test_an_allocation_that_fails_is_one_line_with_the_size(tmp_path):
    g = json.loads((ASSETS / "pbd_basic.json").read_text())
    g["emitters"][0]["capacity"] = 500_000_000
    g["limits"] = {"memory_mb": 1_000_000, "capacity": 500_000_000}
    path = tmp_path / "big.json"
    path.write_text(json.dumps(g))

    def cap_memory():  # 6 GB of address space: the 84 GB store cannot be mapped
        resource.setrlimit(resource.RLIMIT_AS, (6 << 30, 6 << 30))

    out = subprocess.run([sys.executable, "-m", "takifx.runtime.cli", "run", str(path),
                          "--frames", "1", "--rrd", str(tmp_path / "b.rrd")],
                         capture_output=True, text=True, timeout=300, preexec_fn=cap_memory,
                         env={**os.environ, "TI_SKIP_VERSION_CHECK": "ON"})
    assert out.returncode == 1, out.stderr
    assert "Traceback" not in out.stderr and "RuntimeError" not in out.stderr, out.stderr
    (line,) = [ln for ln in out.stderr.splitlines() if ln.startswith("error:")]
    assert line == ("error: could not allocate the simulation's fields: 84.0 GB asked for (the "
                    "graph needs at least 84.0 GB); lower a capacity or run where more memory "
                    "is free"), line
