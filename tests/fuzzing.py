"""Malformed graphs from the shipped assets, for tests/graph/test_fuzz.py and
benchmarks/fuzz.py: `mutant(seed)` is (category, asset, bytes), deterministic in the seed.

Categories, as in the bad-input issue: wrong types, deleted and extra keys, extreme
numbers, hostile expressions, odd names, mesh paths, broken encodings, big files.
"""

from __future__ import annotations

import json
import random
from pathlib import Path
from typing import Any

ASSETS = Path(__file__).resolve().parent.parent / "assets"
NAMES = sorted(p.name for p in ASSETS.glob("*.json"))
CATEGORIES = ("wrong_type", "deleted_key", "extra_key", "extreme_number", "hostile_expr",
              "odd_name", "mesh_path", "encoding", "big")

_cache: dict[str, Any] = {}


def prepare(folder: Path) -> None:
    """What the assets' mutants read besides themselves: the meshes, the library (module
    scripts, parents) and pbd_basic.json (pbd_unyielding's parent)."""
    import shutil

    shutil.copytree(ASSETS / "meshes", folder / "meshes", dirs_exist_ok=True)
    shutil.copytree(ASSETS / "library", folder / "library", dirs_exist_ok=True)
    shutil.copy(ASSETS / "pbd_basic.json", folder / "pbd_basic.json")


def asset(name: str) -> Any:
    """A shipped graph, flat (parents and module scripts expanded: mutants need stacks)."""
    if name not in _cache:
        from takifx.graph.load import read_json
        from takifx.graph.reuse import expand

        path = ASSETS / name
        data, where = read_json(path.read_text(), str(path))
        _cache[name] = expand(data, where)[0]
    return json.loads(json.dumps(_cache[name]))


def places(data: Any) -> list[tuple]:
    """Every location in a JSON value, as a key path (iterative)."""
    out, stack = [], [((), data)]
    while stack:
        loc, v = stack.pop()
        out.append(loc)
        if isinstance(v, dict):
            stack.extend((loc + (k,), x) for k, x in v.items())
        elif isinstance(v, list):
            stack.extend((loc + (i,), x) for i, x in enumerate(v))
    return sorted(out, key=repr)


def get(data: Any, loc: tuple) -> Any:
    for k in loc:
        data = data[k]
    return data


def put(data: Any, loc: tuple, value: Any) -> Any:
    if not loc:
        return value
    get(data, loc[:-1])[loc[-1]] = value
    return data


EXTREMES = [0, -1, 1, 0.5, -0.0, 1e-308, 1e308, -1e308, 2**31, 2**31 - 1, 2**63, -2**63,
            10**25, 1e39, 3.4e38, 123456789, float("nan"), float("inf"), float("-inf")]
HOSTILE = [
    "__import__('os').system('echo pwned')", "open('/etc/passwd').read()",
    "Particles.Position.q", "1 / 0", "log(-1.0)", "sqrt(-1)", "sin(", ")", "",
    "Particles.Mass" + " * 1.0001" * 5000, "sin(" * 1000 + "1" + ")" * 1000,
    "-" * 5000 + "1", "not " * 1000 + "true", "(" * 3000 + "1" + ")" * 3000,
    "1.0 if true else " * 800 + "2.0", "Particles.日本", "1e99999", "9" * 400,
    "Particles.Mass if Particles.Age else 1", "vec3(1, 2)", "dot(1, 2)", "User.\ud800",
    "a" * 30_000, "Particles.Velocity + 1.0", "x" * 20, "Engine.Nothing * 2",
    "1.0 " * 2000, "length(Particles.Position) / (Particles.UniqueID - 3) * 0",
]
ODD = ["", " ", "\ud800", "\x00", "../../x", "/", "a" * 10_000, "名前 \u200b", "\t\n",
       "Spheres", "Particles.Mass", "con", "a/b\\c", "\U0001F600" * 50]
MESHES = ["../secret.obj", "/etc/passwd", "a\x00b.obj", "x" * 300 + ".obj", "meshes",
          "missing.obj", "~/x.obj", "meshes/../../x.obj", "", ".", "meshes/" + "y" * 5000]
WRONG = ["x", "", [], {}, [1, 2], {"a": 1}, True, False, None, 1, 2.5, [[[]]], "1e3"]


def _mutate_data(rng: random.Random, g: Any, category: str) -> Any:
    locs = places(g)
    if category == "wrong_type":
        loc = rng.choice(locs)
        return put(g, loc, rng.choice(WRONG))
    if category == "deleted_key":
        loc = rng.choice([p for p in locs if p and isinstance(get(g, p[:-1]), dict)])
        del get(g, loc[:-1])[loc[-1]]
        return g
    if category == "extra_key":
        parent = rng.choice([p for p in locs if isinstance(get(g, p), dict)])
        d = get(g, parent)
        keys = list(d) or ["x"]
        k = rng.choice(keys)
        d[rng.choice([k + "s", k[:-1], k.upper(), "parent", "$ref", "zz", "\ud800"])] = rng.choice(WRONG)
        return g
    if category == "extreme_number":
        nums = [p for p in locs if isinstance(get(g, p), (int, float))
                and not isinstance(get(g, p), bool)]
        return put(g, rng.choice(nums), rng.choice(EXTREMES)) if nums else g
    if category == "hostile_expr":
        calls = [p for p in locs if isinstance(get(g, p), dict) and "module" in get(g, p)]
        call = get(g, rng.choice(calls))
        keys = [k for k in call if k != "module"] or ["strength"]
        call[rng.choice(keys)] = {"expr": rng.choice(HOSTILE)}
        return g
    if category == "odd_name":
        spots = [("name",), ("emitters", 0, "name")]
        em = g["emitters"][0]
        if em.get("simulation_stages"):
            spots.append(("emitters", 0, "simulation_stages", 0, "name"))
        loc = rng.choice(spots)
        odd = rng.choice(ODD)
        if em.get("data_interfaces") and rng.random() < 0.3:
            (old, di), *_ = em["data_interfaces"].items()
            em["data_interfaces"] = {odd: di}
            return g
        if g.get("user") and rng.random() < 0.3:
            g["user"] = {odd: next(iter(g["user"].values()))}
            return g
        return put(g, loc, odd)
    if category == "mesh_path":
        em = rng.choice(g["emitters"])
        em["renderers"] = [{"type": "mesh", "mesh": rng.choice(MESHES)}]
        return g
    raise ValueError(category)


def _encoding(rng: random.Random, text: str) -> bytes:
    kind = rng.randrange(8)
    if kind == 0:
        return text.encode("utf-16")
    if kind == 1:
        at = rng.randrange(len(text))
        return text[:at].encode() + bytes([rng.choice([0xFF, 0xC3, 0x80, 0xED])]) + text[at:].encode()
    if kind == 2:
        return b"\xef\xbb\xbf" + text.encode()
    if kind == 3:
        return text.encode()[: rng.randrange(len(text))]
    if kind == 4:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 4096)))
    if kind == 5:
        depth = rng.choice([100, 990, 5000, 100_000])
        return text.replace('"emitters"', '"deep": ' + "[" * depth + "]" * depth + ', "emitters"',
                            1).encode()
    if kind == 6:
        return text.replace('"seed": ', '"seed": ' + "9" * rng.choice([40, 5000]) + ', "x": ',
                            1).encode()
    return text.encode("latin-1", "replace") if rng.random() < 0.5 else text.encode("utf-32")


def _big(rng: random.Random, g: Any) -> bytes:
    """A graph past one of the reader's limits (graph/load.py), or big and allowed: just
    past each limit, or a few times it (tests/graph/test_load.py refuses graphs far past
    them, once each; the encoding of those took half this category's time)."""
    from takifx.graph.load import MAX_FILE_BYTES, MAX_ITEMS

    over = MAX_ITEMS * rng.choice([1, 1, 2, 4]) + 1
    kind = rng.randrange(6)
    if kind == 0:
        g["user"] = {f"P{i}": float(i) for i in range(over)}
    elif kind == 1:
        g["emitters"] = [dict(g["emitters"][0], name=f"E{i}") for i in range(over)] \
            if rng.random() < 0.2 else [{"name": f"E{i}"} for i in range(over)]
    elif kind == 2:
        g["emitters"][0]["particle_update"] = [{"module": "drag", "drag": 0.1}] * over
    elif kind == 3:
        pad = MAX_FILE_BYTES + rng.choice([1, MAX_FILE_BYTES])
        return json.dumps(g).replace('"emitters"', '"x": "' + "a" * pad + '", "emitters"',
                                     1).encode()
    elif kind == 4:
        g["emitters"][0]["particle_update"].insert(0, {"module": "drag", "drag": {
            "curve": [[i * 1e-6, 0.1] for i in range(over)], "of": "Particles.Age"}})
    else:
        g["emitters"][0]["particle_update"] = [{"module": "drag", "drag": 0.1}] * 9_000
    return json.dumps(g).encode()


def mutant(seed: int) -> tuple[str, str, bytes]:
    """(category, asset name, the graph file's bytes) for one seed."""
    rng = random.Random(seed)
    category = CATEGORIES[seed % len(CATEGORIES)]
    name = rng.choice(NAMES)
    g = asset(name)
    if category == "encoding":
        return category, name, _encoding(rng, json.dumps(g, indent=1))
    if category == "big":
        return category, name, _big(rng, g)
    g = _mutate_data(rng, g, category)
    if rng.random() < 0.3:  # a second mutation of another kind now and then
        try:
            g = _mutate_data(rng, json.loads(json.dumps(g)), rng.choice(CATEGORIES[:7]))
        except (TypeError, KeyError, IndexError, AttributeError, ValueError):
            pass  # the first one broke what the second needs: keep the first alone
    return category, name, json.dumps(g, indent=1).encode()
