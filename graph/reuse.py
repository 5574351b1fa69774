"""Reuse in JSON: emitters that inherit from a parent emitter, module scripts and
dynamic-input scripts.

`expand` runs before everything else and returns the flat graph that the rest of the
compiler sees (and that runs), with a locator that places every problem in the file
its text came from — the parent's or the script's file, line:column and JSON path —
plus the chain of uses that led there.

Emitter inheritance (an emitter with "parent"):

    {"name": "Rocks", "parent": "library/granular.json#Grains",
     "capacity": 2000,                                    # any emitter key: replaced
     "set": {"particle_update.point_attraction_force.strength": 800},
     "remove": ["particle_update.drag"],
     "insert": [{"into": "particle_update", "before": "solve_forces_and_velocity",
                 "items": [{"module": "drag", "drag": 0.5}]}]}

The parent is `FILE#EMITTER` (FILE alone where it holds one emitter; `#EMITTER` for an
emitter of the same file), found relative to the file that names it, then on the library
path. The parent is flattened first (it may have a parent), then the child's own keys
replace the parent's, then `remove`, `insert` and `set` apply in that order, with paths
relative to the emitter as `takifx wedge` names places (an index, a `name`, or a
`module` called once in that list). A child without "name" takes the parent's.

Module scripts: a file `NAME.json` holding

    {"module_script": "NAME", "doc": "…",
     "inputs": {"density": {"type": "float", "default": 0.001, "min": 0, "unit": "g/cm³",
                            "doc": "…"}},
     "modules": [{"module": "calculate_size_and_rotational_inertia_by_mass",
                  "density": {"input": "density"}}, …]}

is used as `{"module": "NAME", "density": 0.002}` in any stage its calls allow: the call
is replaced by the script's calls, each `{"input": X}` by the value given (or the
default). Scripts nest; a cycle is an error with its chain. Expanding gives the same
calls (and random streams) as writing them inline.

Dynamic-input scripts: a file `NAME.json` holding {"dynamic_input": "NAME", "inputs":
{…}, "value": <any input form>} is used wherever an input is, as {"NAME": {args}}; in
expression text `Input.X` is the argument written as an expression (docs/reuse.md).

Where names are found: the folder of the file that uses them, its `library/` folder,
then the library path (`--library DIR`, `TAKIFX_LIBRARY`, os.pathsep-separated), then
folders that plugins ship (entry-point group `takifx.library`, each a folder path or a
function returning one). A name found in two places is an error naming both. Every
file found, and every file a parent's or a script's calls name (rebased to the graph's
folder from the file that writes the name), must resolve inside the graph's folder or a
library folder, and no name may be absolute, without `--allow-outside-paths`
(graph/files.py): checked before the file is opened.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Iterable

from .check import graph_folder
from .errors import Problem, did_you_mean
from .files import Outside, confine, is_file
from .load import Locator, decode, read_bytes, read_json
from .paths import PathError, element, parse_path, place

STACKS = ("emitter_update", "particle_spawn", "particle_update")
EMITTER_REUSE_KEYS = ("parent", "set", "remove", "insert")
SCRIPT_KEYS = ("$schema", "module_script", "doc", "inputs", "modules")
DYNAMIC_KEYS = ("$schema", "dynamic_input", "doc", "inputs", "value")
INPUT_KEYS = ("type", "default", "min", "max", "unit", "doc")
INPUT_TYPES = {  # a script input's type -> the JSON Schema of a literal of it
    "float": {"type": "number"}, "int": {"type": "integer"}, "bool": {"type": "boolean"},
    "vec3": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
    "vec4": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4},
    "any": {}}
TYPES = tuple(INPUT_TYPES)
MAX_NESTING = 32


@dataclass(frozen=True)
class Origin:
    """Where a piece of the flat graph came from: a file's locator and its JSON location
    there, and the uses that brought it in (outermost first)."""

    where: Locator
    loc: tuple
    via: tuple = ()


class Composite(Locator):
    """Places problems of the flat graph in the files its parts came from; `roots` are
    the library folders, where files that parents name (meshes) may be."""

    def __init__(self, base: Locator, roots: tuple[str, ...] = ()):
        super().__init__(base.file, base.entries, base.text)
        self.base = base
        self.origins: dict[tuple, Origin] = {}
        self.roots = roots
        self.written: dict[tuple, str] = {}  # a file name rebased: as its file writes it

    def problem(self, loc: tuple, message: str, at_key: bool = False) -> Problem:
        loc = tuple(loc)
        # a key belongs to the object that holds it, not to its value (which may have been
        # substituted from elsewhere)
        for k in range(len(loc) - 1 if at_key and loc else len(loc), -1, -1):
            o = self.origins.get(loc[:k])
            if o is not None:
                p = o.where.problem(o.loc + loc[k:], message, at_key)
                return replace(p, via=o.via) if o.via else p
        return self.base.problem(loc, message, at_key)


@dataclass
class _Ctx:
    root: Path  # the graph's folder
    allow_outside: bool
    library: list[Path]
    problems: list[Problem] = field(default_factory=list)
    files: dict[Path, tuple[Any, Locator]] = field(default_factory=dict)
    origin_of: dict[int, Origin] = field(default_factory=dict)  # id(container) -> Origin
    value_origin: dict[tuple[int, Any], Origin] = field(default_factory=dict)
    keep: list = field(default_factory=list)  # containers whose ids are keys above
    roots: dict[int, Any] = field(default_factory=dict)  # id(locator) -> its file's JSON
    written: dict[tuple[int, Any], str] = field(default_factory=dict)  # rebased: as written
    stack_limit: int = 128  # the graph's limits.modules: calls one stack may expand to
    left: int = 0  # calls the stack being expanded may still take (_expand_stack)

    # ---- files ----------------------------------------------------------------------
    def read(self, path: Path) -> tuple[Any, Locator] | None:
        path = path.resolve()
        if path not in self.files:
            try:
                data, where = read_json(decode(read_bytes(path), str(path)), str(path))
            except Exception as e:  # GraphError: its problems, with the file's places
                self.problems += getattr(e, "problems", [Problem("", str(e), file=str(path))])
                self.files[path] = (None, Locator(str(path), {}))
                return None
            self._annotate(data, Origin(where, ()))
            self.roots[id(where)] = data
            self.files[path] = (data, where)
        data, where = self.files[path]
        return None if data is None else (data, where)

    def _annotate(self, node: Any, origin: Origin) -> None:
        """Give every container of a file's JSON its origin (iteratively: deep files)."""
        todo = [(node, origin.loc)]
        while todo:
            n, loc = todo.pop()
            if isinstance(n, (dict, list)):
                self.origin_of[id(n)] = Origin(origin.where, loc, origin.via)
                self.keep.append(n)
                items = n.items() if isinstance(n, dict) else enumerate(n)
                todo += [(v, loc + (k,)) for k, v in items]

    def copy(self, node: Any, via: tuple = ()) -> Any:
        """A deep copy that keeps the origins (with `via` prepended to their chains)."""
        def walk(n):
            if isinstance(n, dict):
                out: Any = {k: walk(v) for k, v in n.items()}
            elif isinstance(n, list):
                out = [walk(v) for v in n]
            else:
                return n
            o = self.origin_of.get(id(n))
            if o is not None:
                self.origin_of[id(out)] = replace(o, via=via + o.via) if via else o
                self.keep.append(out)
            items = n.items() if isinstance(n, dict) else enumerate(n)
            for k, _ in items:
                vo = self.value_origin.get((id(n), k))
                if vo is not None:
                    self.value_origin[(id(out), k)] = replace(vo, via=via + vo.via) if via else vo
            return out
        return walk(node)

    def origin(self, node: Any) -> Origin:
        return self.origin_of[id(node)]

    def problem(self, origin: Origin, rest: tuple, message: str, at_key: bool = False) -> None:
        p = origin.where.problem(origin.loc + rest, message, at_key)
        self.problems.append(replace(p, via=origin.via) if origin.via else p)

    def place_text(self, origin: Origin) -> str:
        p = origin.where.problem(origin.loc, "")
        at = f"{Path(p.file).name if p.file else '<graph>'}"
        if p.line is not None:
            at += f":{p.line}:{p.column}"
        return f"{at} {p.path or '(top level)'}"

    # ---- finding names --------------------------------------------------------------
    def find(self, rel: str, user: Origin, what: str, rest: tuple) -> tuple[Path | None, bool]:
        """(the file `rel` names from the file of `user` — relative to it, its library/
        folder, then the library path — or None, whether a problem was reported: found
        twice, or refused: outside the graph's folder and the library folders, checked
        before anything is opened, graph/files.py)."""
        hits, refused = [], None
        for d in self.folders(user):
            try:
                p = confine(rel, d, (self.root, *self.library), self.allow_outside)
            except Outside as e:
                refused = refused or str(e)
                continue
            except (OSError, RuntimeError, ValueError):
                continue
            if is_file(p):
                hits.append(p)
        hits = list(dict.fromkeys(hits))
        if len(hits) > 1:
            self.problem(user, rest, f"{what} {rel!r} is found twice: {hits[0]} and {hits[1]}; "
                         "rename one or take one folder off the library path")
            return None, True
        if hits:
            return hits[0], False
        if refused:
            self.problem(user, rest, f"{what} {refused}")
            return None, True
        return None, False

    def folders(self, user: Origin) -> list[Path]:
        """Where the names `user`'s file uses are looked up, in order."""
        base = graph_folder(user.where.file)
        return [base, base / "library", *self.library]

    def known_scripts(self, user: Origin) -> list[str]:
        """The names (file stems) of the JSON files where `user`'s names are looked up."""
        names = []
        for d in self.folders(user):
            try:
                names += [p.stem for p in d.glob("*.json")]
            except OSError:
                pass
        return names


def library_path(extra: Iterable[str | Path] = ()) -> list[Path]:
    """--library folders, then TAKIFX_LIBRARY's, then those plugins ship."""
    dirs = [Path(d) for d in extra]
    dirs += [Path(d) for d in os.environ.get("TAKIFX_LIBRARY", "").split(os.pathsep) if d]
    dirs += _plugin_folders()
    out = []
    for d in dirs:
        try:
            r = d.expanduser().resolve()
        except (OSError, RuntimeError):
            continue
        if r not in out:
            out.append(r)
    return out


def library_scripts(folders: Iterable[Path]) -> list[dict]:
    """The module and dynamic-input scripts in `folders` (for `takifx modules`): kind,
    name, file, doc and inputs of each, in folder order, then by name."""
    import json

    out = []
    for d in folders:
        for f in sorted(Path(d).glob("*.json")):
            try:
                data = json.loads(f.read_text())
            except (OSError, ValueError):
                continue
            if not isinstance(data, dict):
                continue
            for kind, key in (("module script", "module_script"),
                              ("dynamic-input script", "dynamic_input")):
                if data.get(key) == f.stem:
                    inputs = data.get("inputs") if isinstance(data.get("inputs"), dict) else {}
                    out.append({"kind": kind, "name": f.stem, "file": str(f),
                                "doc": str(data.get("doc", "")), "inputs": inputs})
    return out


def _plugin_folders() -> list[Path]:
    from importlib.metadata import entry_points

    out = []
    for ep in entry_points(group="takifx.library"):
        try:
            v = ep.load()
            out.append(Path(v() if callable(v) else v))
        except Exception:  # a broken plugin changes nothing else
            continue
    return out


def uses_reuse(data: Any) -> bool:
    """Whether `data` inherits or calls a name that is not a registered module (a script
    or a mistake: expand finds out)."""
    from takifx.modules.api import REGISTRY

    if not isinstance(data, dict) or not isinstance(data.get("emitters"), list):
        return False
    for em in data["emitters"]:
        if not isinstance(em, dict):
            continue
        if "parent" in em:
            return True
        for stack in (holder[key] for holder, key in _stack_slots(em)):
            for call in stack:
                if isinstance(call, dict) and isinstance(call.get("module"), str) \
                        and call["module"] not in REGISTRY:
                    return True
                if isinstance(call, dict) and any(_maybe_dynamic(v) for k, v in call.items()
                                                  if k != "module"):
                    return True
    return False


def _maybe_dynamic(v: Any) -> bool:
    """Whether a value holds {NAME: {...}} with NAME no input kind: a dynamic-input script
    (or a mistake that the module's check reports)."""
    from takifx.modules.api import INPUT_KINDS

    todo = [v]
    while todo:
        n = todo.pop()
        if isinstance(n, dict):
            if len(n) == 1:
                (k, arg), = n.items()
                if isinstance(k, str) and "." not in k and k not in INPUT_KINDS \
                        and isinstance(arg, dict):
                    return True
            todo += list(n.values())
        elif isinstance(n, list):
            todo += n
    return False


def expand(data: Any, where: Locator, allow_outside: bool = False,
           library: Iterable[str | Path] = ()) -> tuple[Any, Locator, list[str], list[Problem]]:
    """(flat data, its locator, the files read, problems). A graph that uses no parent and
    no script comes back as it is."""
    if not uses_reuse(data):
        return data, where, [], []
    ctx = _Ctx(graph_folder(where.file), allow_outside, library_path(library))
    limit = (data.get("limits") or {}).get("modules") if isinstance(data.get("limits"), dict) \
        else None
    if isinstance(limit, int) and not isinstance(limit, bool) and limit >= 1:
        ctx.stack_limit = limit
    ctx._annotate(data, Origin(where, ()))
    ctx.roots[id(where)] = data
    flat = dict(data)
    emitters = []
    for raw in data["emitters"]:
        em = _flatten(ctx, raw, ())
        if isinstance(em, dict):
            for stack_holder, key in _stack_slots(em):
                stack_holder[key] = _expand_stack(ctx, stack_holder[key], ())
            _rebase_files(ctx, em)
        emitters.append(em)
    flat["emitters"] = emitters
    ctx.origin_of[id(flat)] = Origin(where, ())
    comp = Composite(where, tuple(str(d) for d in ctx.library))
    _register(ctx, flat, (), comp)
    return flat, comp, [str(p) for p in ctx.files], ctx.problems


def _stack_slots(em: dict) -> list[tuple[Any, Any]]:
    """(holder, key) of each module stack of an emitter's JSON, simulation stages' too."""
    out = [(em, k) for k in STACKS if isinstance(em.get(k), list)]
    stages = em.get("simulation_stages")
    for st in stages if isinstance(stages, list) else []:
        if isinstance(st, dict) and isinstance(st.get("modules"), list):
            out.append((st, "modules"))
    return out


def _register(ctx: _Ctx, node: Any, loc: tuple, comp: Composite) -> None:
    todo = [(node, loc)]
    while todo:
        n, at = todo.pop()
        o = ctx.origin_of.get(id(n))
        if o is not None:
            comp.origins[at] = o
        items = n.items() if isinstance(n, dict) else enumerate(n)
        for k, v in items:
            vo = ctx.value_origin.get((id(n), k))
            if vo is not None:
                comp.origins[at + (k,)] = vo
            if (id(n), k) in ctx.written:
                comp.written[at + (k,)] = ctx.written[(id(n), k)]
            if isinstance(v, (dict, list)):
                todo.append((v, at + (k,)))


# ---- inheritance ------------------------------------------------------------------------
def _flatten(ctx: _Ctx, raw: Any, chain: tuple) -> Any:
    """The emitter `raw` with its parents applied (a copy; `raw` itself is left as is)."""
    if not isinstance(raw, dict) or "parent" not in raw:
        return ctx.copy(raw)
    ref = raw["parent"]
    origin = ctx.origin(raw)
    if not isinstance(ref, str) or not ref.strip("#"):
        ctx.problem(origin, ("parent",), "a parent is \"FILE#EMITTER\", \"FILE\" (one emitter) or "
                    "\"#EMITTER\" (this file)")
        return None
    found = _parent(ctx, raw, ref, origin)
    if found is None:
        return None
    parent_raw, key = found
    if key in chain:
        names = [f"{Path(f).name}#{n}" for f, n in list(chain[chain.index(key):]) + [key]]
        ctx.problem(origin, ("parent",), "emitters inherit in a cycle: " + " -> ".join(names))
        return None
    if len(chain) >= MAX_NESTING:
        ctx.problem(origin, ("parent",), f"more than {MAX_NESTING} levels of parents")
        return None
    use = f"{ctx.place_text(Origin(origin.where, origin.loc + ('parent',)))} inherits {ref}"
    base = _flatten(ctx, parent_raw, chain + (key,))
    if not isinstance(base, dict):
        return None
    em = ctx.copy(base, via=origin.via + (use,))
    for k, v in raw.items():
        if k in EMITTER_REUSE_KEYS:
            continue
        em[k] = ctx.copy(v)
        if not isinstance(v, (dict, list)):
            ctx.value_origin[(id(em), k)] = Origin(origin.where, origin.loc + (k,), origin.via)
    _remove(ctx, em, raw.get("remove", []), origin)
    _insert(ctx, em, raw.get("insert", []), origin)
    _set(ctx, em, raw.get("set", {}), origin)
    return em


def _rebase_files(ctx: _Ctx, em: dict) -> None:
    """Files that the renderers and calls of a parent or a script name (meshes, vector
    fields) are relative to the file each name is written in (the caller's, for a
    script's input; the child's, for a `set`): written relative to the graph's folder,
    once the emitter is flat, so that the rest of takifx finds them."""
    from takifx.modules.api import REGISTRY, RENDERERS

    renderers = em.get("renderers")
    for r in renderers if isinstance(renderers, list) else []:
        kind = r.get("type") if isinstance(r, dict) else None
        cls = RENDERERS.get(kind) if isinstance(kind, str) else None
        try:
            files = [(((key,), rel)) for key, rel in cls.model_validate(r).files()] if cls else []
        except Exception:  # the check reports a bad renderer with its place
            continue
        _rebase_all(ctx, r, files)
    for holder, key in _stack_slots(em):
        for call in holder[key]:
            name = call.get("module") if isinstance(call, dict) else None
            cls = REGISTRY.get(name) if isinstance(name, str) else None
            if cls is None or cls.builtin:
                continue
            try:
                inputs, errors = cls.parse({k: v for k, v in call.items() if k != "module"})
                files = [] if errors else cls(inputs, "").files()
            except Exception:  # a plugin's bug: the check says it with its place
                continue
            _rebase_all(ctx, call, files)


def _rebase_all(ctx: _Ctx, node: Any, files: list[tuple[tuple, str]]) -> None:
    for sub, _ in files:
        holder = node
        for part in sub[:-1]:
            holder = holder[part]
        _rebase(ctx, holder, sub[-1])


def _rebase(ctx: _Ctx, holder: Any, key: Any) -> None:
    """Rewrite the relative path at holder[key] from the folder of the file it is written
    in to the graph's folder (where the check confines it and the runtime reads it)."""
    rel = holder[key]
    o = ctx.value_origin.get((id(holder), key)) or ctx.origin_of.get(id(holder))
    if o is None or not o.where.file or not isinstance(rel, str) or Path(rel).is_absolute():
        return
    try:
        folder = Path(o.where.file).resolve().parent
        if folder != ctx.root:
            holder[key] = os.path.relpath(folder / rel, ctx.root)  # (the check follows links)
            ctx.written[(id(holder), key)] = rel
    except (OSError, RuntimeError, ValueError):  # not a path: the check says so
        return


def _parent(ctx: _Ctx, raw: dict, ref: str, origin: Origin) -> tuple[dict, tuple] | None:
    file_part, _, name = ref.partition("#")
    if file_part:
        path, said = ctx.find(file_part, origin, "parent file", ("parent",))
        if path is None:
            if not said:
                near = [f"{n}.json" for n in ctx.known_scripts(origin)]
                ctx.problem(origin, ("parent",), f"no parent file {file_part!r} next to "
                            f"{Path(origin.where.file).name if origin.where.file else 'the graph'}"
                            f", in its library/ folder or on the library path"
                            f"{did_you_mean(Path(file_part).name, near)}")
            return None
        got = ctx.read(path)
        if got is None:
            return None
        data, _ = got
    else:
        path = Path(origin.where.file or "<graph>")
        data = ctx.roots[id(origin.where)]
    ems = data.get("emitters") if isinstance(data, dict) else None
    if not isinstance(ems, list):
        if isinstance(data, dict) and "capacity" in data and not name:
            return data, (str(path), "")
        ctx.problem(origin, ("parent",), f"{path.name} has no emitters")
        return None
    names = [em.get("name") for em in ems if isinstance(em, dict)]
    if not name:
        if len(ems) != 1:
            ctx.problem(origin, ("parent",), f"{path.name} has {len(ems)} emitters; name one: "
                        f"{ref}#{names[0] if names else 'NAME'} (it has {', '.join(map(str, names))})")
            return None
        return ems[0], (str(path), str(names[0]))
    hits = [em for em in ems if isinstance(em, dict) and em.get("name") == name]
    if len(hits) != 1:
        why = "no emitter" if not hits else f"{len(hits)} emitters"
        ctx.problem(origin, ("parent",), f"{path.name} has {why} named {name!r}"
                    f"{did_you_mean(name, [str(n) for n in names])}; it has "
                    f"{', '.join(map(str, names)) or 'none'}")
        return None
    if hits[0] is raw:
        ctx.problem(origin, ("parent",), "an emitter cannot be its own parent")
        return None
    return hits[0], (str(path), name)


def _remove(ctx: _Ctx, em: dict, paths: Any, origin: Origin) -> None:
    if not isinstance(paths, list):
        ctx.problem(origin, ("remove",), "a list of paths of calls or keys to remove")
        return
    for k, text in enumerate(paths):
        try:
            holder, key, _ = place(em, parse_path(str(text)), new_key=False)
        except PathError as e:
            ctx.problem(origin, ("remove", k), f"{text}: {e}")
            continue
        if isinstance(holder, list):
            holder.pop(key)
        else:
            del holder[key]


def _insert(ctx: _Ctx, em: dict, items: Any, origin: Origin) -> None:
    if not isinstance(items, list):
        ctx.problem(origin, ("insert",), "a list of {\"into\": PATH, \"items\": [...], "
                    "optional \"before\"/\"after\": an element, or \"at\": an index}")
        return
    for k, ins in enumerate(items):
        at = ("insert", k)
        if not isinstance(ins, dict) or not isinstance(ins.get("into"), str) \
                or not isinstance(ins.get("items"), list):
            ctx.problem(origin, at, "an insert is {\"into\": PATH, \"items\": [...]}")
            continue
        extra = sorted(set(ins) - {"into", "items", "before", "after", "at"})
        if extra:
            ctx.problem(origin, at + (extra[0],), f"an insert has no key {extra[0]!r}"
                        f"{did_you_mean(extra[0], ['into', 'items', 'before', 'after', 'at'])}")
            continue
        try:
            parts = parse_path(ins["into"])
            holder, key, _ = place(em, parts, new_key=True)
            if key not in holder if isinstance(holder, dict) else False:
                holder[key] = []
            target = holder[key]
            if not isinstance(target, list):
                raise PathError(f"{ins['into']} is not a list")
            here = ins["into"]
            if "before" in ins:
                pos = element(target, ins["before"], here)
            elif "after" in ins:
                pos = element(target, ins["after"], here) + 1
            elif "at" in ins:
                pos = ins["at"] if isinstance(ins["at"], int) else element(target, ins["at"], here)
                pos = max(0, min(len(target), pos))
            else:
                pos = len(target)
        except PathError as e:
            ctx.problem(origin, at, str(e))
            continue
        target[pos:pos] = [ctx.copy(x) for x in ins["items"]]


def _set(ctx: _Ctx, em: dict, values: Any, origin: Origin) -> None:
    if not isinstance(values, dict):
        ctx.problem(origin, ("set",), "an object {PATH: value}")
        return
    for text, v in values.items():
        try:
            holder, key, _ = place(em, parse_path(text), new_key=True)
        except PathError as e:
            ctx.problem(origin, ("set", text), str(e), at_key=True)
            continue
        holder[key] = ctx.copy(v)
        if not isinstance(v, (dict, list)):
            ctx.value_origin[(id(holder), key)] = Origin(origin.where, origin.loc + ("set", text),
                                                         origin.via)


# ---- module scripts ---------------------------------------------------------------------
def _expand_stack(ctx: _Ctx, calls: list, chain: tuple) -> list:
    """The calls of a stack with its script calls replaced by theirs; counted as they
    are made, so scripts that would expand to more calls than a stack may hold
    (limits.modules) stop there, with one problem, instead of building them all."""
    from takifx.modules.api import REGISTRY

    if not chain:
        ctx.left = ctx.stack_limit
    out: list = []
    for call in calls:
        if ctx.left < 0:
            break
        name = call.get("module") if isinstance(call, dict) else None
        if not isinstance(name, str) or name in REGISTRY:
            ctx.left -= 1
            if ctx.left < 0:
                ctx.problem(ctx.origin(call if isinstance(call, dict) else calls), (),
                            f"this stack, its module scripts expanded, holds more than "
                            f"{ctx.stack_limit:,} module calls (limits.modules); the rest "
                            "were not expanded")
                break
            if isinstance(call, dict):
                _dynamic_inputs(ctx, call, chain)
            out.append(call)
            continue
        body = _script_calls(ctx, call, name, chain)
        if body is None:
            out.append(call)  # not a script: resolve says "unknown module" with did-you-mean
        else:
            out += body
    return out


def _script_calls(ctx: _Ctx, call: dict, name: str, chain: tuple) -> list | None:
    origin = ctx.origin(call)
    path, said = ctx.find(f"{name}.json", origin, "module script", ("module",))
    if path is None:
        if said:
            return []
        close = did_you_mean(name, ctx.known_scripts(origin))
        if close:  # a script's name mistyped (a module's is resolve's to say)
            ctx.problem(origin, ("module",), f"unknown module or module script {name!r}"
                        f"{close.replace('did you mean', 'did you mean module script')}")
            return []
        return None
    got = ctx.read(path)
    if got is None:
        return []
    script, swhere = got
    sorigin = Origin(swhere, ())
    if not isinstance(script, dict) or script.get("module_script") != name:
        ctx.problem(origin, ("module",), f"{path.name} is not a module script (it needs "
                    f"\"module_script\": {name!r})")
        return []
    checked = _header(ctx, "module script", SCRIPT_KEYS, script, path, chain, name, origin,
                      ("module",))
    if checked is None:
        return []
    inputs, bad = checked
    modules = script.get("modules")
    if not isinstance(modules, list):
        ctx.problem(sorigin, ("modules",), "a list of module calls")
        return []
    args = {k: v for k, v in call.items() if k != "module"}
    use = f"{ctx.place_text(origin)} uses module script {name}"
    values = _arguments(ctx, f"module script {name}", inputs, args, origin, swhere, use)
    if bad or values is None:
        return []
    body = ctx.copy(modules, via=origin.via + (use,))
    _substitute(ctx, body, values, name)
    return _expand_stack(ctx, body, chain + (str(path),))


def _header(ctx: _Ctx, what: str, keys: tuple, script: dict, path: Path, chain: tuple,
            name: str, origin: Origin, at: tuple) -> tuple[dict, bool] | None:
    """A script's own checks: no cycle through it, not too deep, known keys, well-formed
    input declarations. (its inputs, whether something was wrong), or None where it
    cannot be used at all."""
    sorigin = Origin(ctx.files[path][1], ())
    if str(path) in chain:
        names = [Path(c).stem for c in chain[chain.index(str(path)):]] + [name]
        ctx.problem(origin, at, f"{what}s use each other in a cycle: " + " -> ".join(names))
        return None
    if len(chain) >= MAX_NESTING:
        ctx.problem(origin, at, f"{what}s nest more than {MAX_NESTING} deep")
        return None
    bad = False
    for k in script:
        if k not in keys:
            ctx.problem(sorigin, (k,), f"a {what} has no key {k!r}{did_you_mean(k, keys)}",
                        at_key=True)
            bad = True
    inputs = script.get("inputs", {})
    if not isinstance(inputs, dict):
        ctx.problem(sorigin, ("inputs",), "an object {name: {\"type\": …, \"default\": …}}")
        return None
    for iname, spec in inputs.items():
        bad |= not _check_input_spec(ctx, sorigin, iname, spec)
    return inputs, bad


def _arguments(ctx: _Ctx, what: str, inputs: dict, args: dict, origin: Origin,
               swhere: Locator, use: str) -> dict | None:
    """{input: (value, its origin)} for a script's call with `args` (at `origin`); None
    if the call gives an unknown input, a literal that does not fit, or misses one."""
    bad = False
    for k, v in args.items():
        if k not in inputs:
            names = list(inputs)
            ctx.problem(origin, (k,), f"{what} has no input {k!r}"
                        f"{did_you_mean(k, names) or ' (inputs: ' + (', '.join(names) or 'none') + ')'}",
                        at_key=True)
            bad = True
        elif isinstance(inputs[k], dict):
            why = _literal_problem(inputs[k], v)
            if why:
                ctx.problem(origin, (k,), f"{what.split()[-1]}.{k}: {why}")
                bad = True
    for iname, spec in inputs.items():
        if iname not in args and isinstance(spec, dict) and "default" not in spec:
            ctx.problem(origin, (), f"{what} needs input {iname!r} (it has no default)")
            bad = True
    if bad:
        return None
    values = {}
    for iname, spec in inputs.items():
        if iname in args:
            values[iname] = (args[iname], ctx.origin_of.get(id(args[iname])) or
                             Origin(origin.where, origin.loc + (iname,), origin.via))
        else:
            values[iname] = (spec["default"], Origin(swhere, ("inputs", iname, "default"),
                                                     origin.via + (use,)))
    return values


def _check_input_spec(ctx: _Ctx, sorigin: Origin, iname: str, spec: Any) -> bool:
    at = ("inputs", iname)
    if not isinstance(spec, dict):
        ctx.problem(sorigin, at, "an input is {\"type\": …, \"default\": …, \"min\": …, "
                    "\"max\": …, \"unit\": …, \"doc\": …}")
        return False
    ok = True
    for k in spec:
        if k not in INPUT_KEYS:
            ctx.problem(sorigin, at + (k,), f"an input has no key {k!r}{did_you_mean(k, INPUT_KEYS)}",
                        at_key=True)
            ok = False
    if spec.get("type", "any") not in TYPES:
        ctx.problem(sorigin, at + ("type",), f"type is one of {', '.join(TYPES)}"
                    f"{did_you_mean(str(spec.get('type')), TYPES)}")
        ok = False
    elif "default" in spec:
        why = _literal_problem(spec, spec["default"])
        if why:
            ctx.problem(sorigin, at + ("default",), why)
            ok = False
    return ok


def _literal_problem(spec: dict, v: Any) -> str | None:
    """Why a literal value does not fit a script input (None: it fits, or it is not a
    literal — a dynamic input is checked by the module that reads it)."""
    t = spec.get("type", "any")
    if isinstance(v, dict) or t == "any":
        return None
    number = isinstance(v, (int, float)) and not isinstance(v, bool)
    if t == "bool" and not isinstance(v, bool):
        return f"a bool (true or false); got {v!r}"
    if t in ("float", "int") and not number:
        return f"a number; got {v!r}"
    if t == "int" and number and v != int(v):
        return f"an integer; got {v!r}"
    if t in ("vec3", "vec4"):
        n = int(t[-1])
        if not (isinstance(v, list) and len(v) == n and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)):
            return f"{n} numbers [{', '.join('xyzw'[:n])}]; got {v!r}"
    nums = v if isinstance(v, list) else [v] if number else []
    lo, hi = spec.get("min"), spec.get("max")
    for x in nums:
        if isinstance(lo, (int, float)) and x < lo:
            return f"must be >= {lo}, got {x}"
        if isinstance(hi, (int, float)) and x > hi:
            return f"must be <= {hi}, got {x}"
    return None


def _substitute(ctx: _Ctx, body: Any, values: dict, name: str) -> None:
    """Replace every {"input": X} in `body` by X's value (a copy keeping its origin), and
    `Input.X` in expression text by X as an expression."""
    todo = [body]
    while todo:
        n = todo.pop()
        items = list(n.items()) if isinstance(n, dict) else list(enumerate(n))
        for k, v in items:
            if k == "expr" and isinstance(v, str) and "Input." in v:
                n[k] = _expr_text(ctx, v, values, name, ctx.origin_of.get(id(n)))
            elif isinstance(v, dict) and set(v) == {"input"}:
                x = v["input"]
                o = ctx.origin_of.get(id(v))
                if not isinstance(x, str) or x not in values:
                    hint = did_you_mean(x, values) if isinstance(x, str) else \
                        f" (an input is named by a string: {', '.join(values) or 'none'})"
                    ctx.problem(o, ("input",), f"module script {name} has no input {x!r}{hint}")
                    continue
                value, vorigin = values[x]
                new = ctx.copy(value) if isinstance(value, (dict, list)) else value
                n[k] = new
                if isinstance(new, (dict, list)):
                    ctx.origin_of[id(new)] = vorigin
                    ctx.keep.append(new)
                else:
                    ctx.value_origin[(id(n), k)] = vorigin
            elif isinstance(v, (dict, list)):
                todo.append(v)


_INPUT_NAME = re.compile(r"\bInput\.([A-Za-z_][A-Za-z0-9_]*)")


def _expr_text(ctx: _Ctx, text: str, values: dict, name: str, origin: Origin | None) -> str:
    """`Input.X` in an expression, replaced by X's value written as an expression: a
    number, a vector (vec3/vec4), a user parameter, an attribute or an expression. An
    expression argument must parse on its own, so that in brackets it is one operand
    (its tree, not text that could close them: `1.0) * 0.0 + (5.0`); the text after
    substitution is measured before it is built, against the expression limit."""
    from takifx.modules.api import INPUT_KINDS, MAX_EXPR_CHARS

    said: dict[str, str | None] = {}

    def one(x: str) -> str | None:
        if x not in values:
            if origin is not None:
                ctx.problem(origin, ("expr",), f"{name} has no input {x!r}{did_you_mean(x, values)}")
            return None
        v, vorigin = values[x]
        as_expr = _as_expression(v)
        if as_expr is None and origin is not None:
            ctx.problem(vorigin, (), f"input {x!r} is used in an expression of {name}: give "
                        "a number, a vector, {\"user\": …}, {\"attribute\": …} or {\"expr\": …}")
        if as_expr is not None and isinstance(v, dict) and "expr" in v:
            try:
                INPUT_KINDS["expr"].parse(v, "float")
            except ValueError as e:  # pydantic's error: its message is the reason
                reason = getattr(e, "message", lambda: str(e))()
                ctx.problem(vorigin, ("expr",), f"{reason} (input {x!r} of {name}: an "
                            f"argument is one whole expression)")
                return None
        return as_expr

    parts, size, at = [], 0, 0
    for m in _INPUT_NAME.finditer(text):
        x = m.group(1)
        if x not in said:
            said[x] = one(x)
        new = said[x] if said[x] is not None else m.group(0)
        size += m.start() - at + len(new)
        if size > MAX_EXPR_CHARS:
            if origin is not None:
                ctx.problem(origin, ("expr",), f"{name}'s expression with its inputs put in "
                            f"would pass {MAX_EXPR_CHARS:,} characters (the limit); pass the "
                            f"inputs through attributes or user parameters")
            return text
        parts += [text[at:m.start()], new]
        at = m.end()
    return "".join(parts) + text[at:]


def _as_expression(v: Any) -> str | None:
    if isinstance(v, bool):
        return None
    if isinstance(v, (int, float)):
        return repr(float(v))
    if isinstance(v, list) and len(v) in (3, 4) and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        return f"vec{len(v)}({', '.join(repr(float(x)) for x in v)})"
    if isinstance(v, dict) and len(v) == 1:
        (k, a), = v.items()
        if k == "user" and isinstance(a, str):
            return a if a.startswith("User.") else f"User.{a}"
        if k == "attribute" and isinstance(a, str):
            return a if a.startswith("Particles.") else f"Particles.{a}"
        if k == "expr" and isinstance(a, str):
            return f"({a})"
    return None


# ---- dynamic-input scripts ------------------------------------------------------------
def _dynamic_inputs(ctx: _Ctx, call: dict, chain: tuple) -> None:
    """Replace each {NAME: {args}} in `call`'s inputs, where NAME.json is a dynamic-input
    script, by the script's value with the arguments set (recursively)."""
    from takifx.modules.api import INPUT_KINDS

    todo = [call]
    while todo:
        n = todo.pop()
        items = list(n.items()) if isinstance(n, dict) else list(enumerate(n))
        for k, v in items:
            if n is call and k == "module":
                continue
            if isinstance(v, dict) and len(v) == 1:
                (dname, args), = v.items()
                if isinstance(dname, str) and "." not in dname and dname not in INPUT_KINDS \
                        and isinstance(args, dict):
                    new = _dynamic_value(ctx, v, dname, args, chain)
                    if new is not _NOT_FOUND:
                        n[k] = new
                        if not isinstance(new, (dict, list)):
                            o = ctx.origin_of.get(id(v))
                            if o is not None:
                                ctx.value_origin[(id(n), k)] = o
                        continue  # (its own dynamic inputs are expanded already)
            if isinstance(v, (dict, list)):
                todo.append(v)


_NOT_FOUND = object()


def _dynamic_value(ctx: _Ctx, node: dict, dname: str, args: dict, chain: tuple) -> Any:
    origin = ctx.origin_of.get(id(node))
    if origin is None:
        return _NOT_FOUND
    path, said = ctx.find(f"{dname}.json", origin, "dynamic-input script", (dname,))
    if path is None:
        return None if said else _NOT_FOUND
    got = ctx.read(path)
    if got is None:
        return None
    script, swhere = got
    sorigin = Origin(swhere, ())
    if not isinstance(script, dict) or script.get("dynamic_input") != dname:
        return _NOT_FOUND  # another kind of file of that name: the module's check says
    checked = _header(ctx, "dynamic-input script", DYNAMIC_KEYS, script, path, chain, dname,
                      origin, (dname,))
    if checked is None:
        return None
    inputs, bad = checked
    if "value" not in script:
        ctx.problem(sorigin, (), "a dynamic-input script needs \"value\": the input it stands for")
        return None
    aorigin = ctx.origin_of.get(id(args)) or Origin(origin.where, origin.loc + (dname,), origin.via)
    use = f"{ctx.place_text(origin)} uses dynamic-input script {dname}"
    values = _arguments(ctx, f"dynamic-input script {dname}", inputs, args, aorigin, swhere, use)
    if bad or values is None:
        return None
    holder = {"value": ctx.copy(script["value"], via=origin.via + (use,))}
    vo = Origin(swhere, ("value",), origin.via + (use,))
    if not isinstance(holder["value"], (dict, list)):
        ctx.value_origin[(id(holder), "value")] = vo
    ctx.origin_of[id(holder)] = Origin(swhere, (), origin.via + (use,))
    ctx.keep.append(holder)
    _substitute(ctx, holder, values, dname)
    # nested dynamic inputs inside the value
    inner = {"module": None, "value": holder["value"]}
    ctx.origin_of[id(inner)] = ctx.origin_of[id(holder)]
    ctx.keep.append(inner)
    _dynamic_inputs(ctx, inner, chain + (str(path),))
    return inner["value"]
