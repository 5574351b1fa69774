import copy
import json
import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ASSETS = ROOT / "assets"
sys.path.insert(0, str(Path(__file__).parent))

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")


@pytest.fixture(scope="session", autouse=True)
def taichi_cpu():
    from takifx.runtime import backend

    backend.init("cpu")


def system(emitter: dict, **top) -> dict:
    """A one-emitter system graph around `emitter` (name E, capacity 64 unless given)."""
    em = {"name": "E", "capacity": 64, **copy.deepcopy(emitter)}
    return {"name": "t", "seed": 7, "fixed_dt": 1.0 / 60.0, **top, "emitters": [em]}


def load_asset(name: str) -> dict:
    return json.loads((ASSETS / name).read_text())
