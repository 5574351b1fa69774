import copy
import os
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ASSETS = ROOT / "assets"
sys.path.insert(0, str(Path(__file__).parent))

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")


# The longest tests (5-35 s each here) run first. pytest-xdist (--dist worksteal, in
# pyproject.toml) gives each worker half the list and a worker that runs out takes the
# end of the other's: a long test near the end kept one worker busy ~30 s while the other
# had nothing to do (a 3:51 run: the workers ended 32 s apart).
HEAVY_FIRST = ("tests/test_physics.py::test_validation_scene[column_deep]",
               "tests/test_physics.py::test_validation_scene[column_wide]",
               "tests/test_physics.py::test_validation_scene[beverloo]",
               "tests/test_physics.py::test_validation_scene[hopper]",
               "tests/test_physics.py::test_validation_scene[column]",
               "tests/test_physics.py::test_validation_scene", "tests/runtime/test_wedge.py",
               "tests/runtime/test_determinism.py", "tests/runtime/test_taichi_patches.py",
               "tests/runtime/test_preview.py",
               "tests/runtime/test_web.py", "tests/runtime/test_live.py",
               "tests/test_assets.py", "tests/modules/test_plugins.py",
               "tests/runtime/test_recording.py")


def pytest_collection_modifyitems(items):
    def heavy(item) -> int:
        rel = item.path.relative_to(ROOT).as_posix() + "::" + item.name
        return next((k for k, p in enumerate(HEAVY_FIRST) if rel.startswith(p)), len(HEAVY_FIRST))
    items.sort(key=heavy)  # stable: the rest keep their order


@pytest.fixture(scope="session", autouse=True)
def taichi_cpu():
    from takifx.runtime import backend

    backend.init("cpu")


@pytest.fixture(autouse=True)
def fresh_taichi():
    """Each test's first Simulation starts a fresh Taichi program when the test before
    made any field (a Simulation's or its own: backend.fresh): its fields then get the
    SNode ids a new process would give them, so
    kernels compiled before (by another test of the same structure, or an earlier run)
    come from the offline cache instead of compiling again (a new tree id misses it). A
    test that builds none pays no restart (backend.restart_at_next_init)."""
    from takifx.runtime import backend

    if os.environ.get("TAKIFX_TEST_RESTART", "1") == "1" and not backend.fresh():
        backend.restart_at_next_init()
    yield


def system(emitter: dict, **top) -> dict:
    """A one-emitter system graph around `emitter` (name E, capacity 64 unless given)."""
    em = {"name": "E", "capacity": 64, **copy.deepcopy(emitter)}
    return {"name": "t", "seed": 7, "fixed_dt": 1.0 / 60.0, **top, "emitters": [em]}


def load_asset(name: str) -> dict:
    """A shipped graph as JSON, its parents and module scripts expanded (graph/reuse.py):
    the flat graph that runs, which tests may edit as a dict."""
    from takifx.graph.load import read_json
    from takifx.graph.reuse import expand

    path = ASSETS / name
    data, where = read_json(path.read_text(), str(path))
    flat, _, _, problems = expand(data, where)
    assert not problems, problems
    return flat


def problems_after(graph: dict, edit) -> dict[str, str]:
    """{path: message} of the load problems of `graph` after `edit(graph)` (it must fail)."""
    import takifx
    from takifx.graph.errors import GraphError

    edit(graph)
    with pytest.raises(GraphError) as e:
        takifx.Simulation.from_dict(graph)
    return {p.path: p.message for p in e.value.problems}


def kernel_cache(folder: Path) -> Path:
    """A Taichi kernel cache of its own at `folder`, holding the kernels this machine has
    compiled before (as a render node's warm cache would): each kernel file linked from
    the default cache (they are written once, under their key) and its index copied
    under Taichi's own lock (a file made with O_EXCL: taichi/util/lock.h), so that no
    write of ours or of another process reaches the other cache. Empty where the default
    cache is not there or stays locked (the kernels then compile: slower, not wrong)."""
    folder.mkdir(parents=True)
    src = Path(os.environ.get("TI_OFFLINE_CACHE_FILE_PATH") or Path.home() / ".cache" / "taichi" / "ticache")
    index, lock = src / "ticache.tcb", src / "ticache.lock"
    if not index.exists():
        return folder
    for _ in range(100):
        try:
            os.close(os.open(lock, os.O_CREAT | os.O_EXCL, 0o660))
        except FileExistsError:
            time.sleep(0.02)
            continue
        try:
            for f in src.glob("*.tic"):
                os.link(f, folder / f.name)
            (folder / index.name).write_bytes(index.read_bytes())
        finally:
            lock.unlink()
        break
    return folder
