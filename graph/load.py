"""load: JSON text -> SystemGraph, every problem reported at once with line:column."""

from __future__ import annotations

import json
import re
import struct
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from takifx.modules.api import FLOAT32_MAX, FLOAT32_TINY

from .errors import GraphError, Problem, did_you_mean, format_path
from .model import SystemGraph

_SKIP = json.JSONDecoder(parse_int=lambda _: 0, parse_float=lambda _: 0.0,
                         parse_constant=lambda _: 0.0)  # skips values at C speed
_WS = re.compile(r"[ \t\n\r]*")


def _place(text: str, parts: list) -> tuple[int | None, int] | None:
    """(offset of its key or None, offset of its value) of the value at key path `parts`
    in JSON `text`, or None where there is none. Only that path is walked: each sibling
    before it is skipped by the C decoder (a full source map in Python took ~2 s a MB).
    A key given twice is the last, as json.loads reads it."""
    ws = _WS.match
    at, key_at = ws(text, 0).end(), None
    for part in parts:
        if text[at] == "{":
            at, found = ws(text, at + 1).end(), None
            while text[at] != "}":
                k = at
                key, at = json.decoder.scanstring(text, at + 1)
                at = ws(text, at).end()
                if text[at] != ":":
                    return None
                at = ws(text, at + 1).end()
                if key == str(part):
                    found = (k, at)
                at = ws(text, _SKIP.raw_decode(text, at)[1]).end()
                if text[at] == ",":
                    at = ws(text, at + 1).end()
                elif text[at] != "}":
                    return None
            if found is None:
                return None
            key_at, at = found
        elif text[at] == "[" and str(part).isdigit():
            at = ws(text, at + 1).end()
            for _ in range(int(part)):
                if text[at] == "]":
                    return None
                at = ws(text, _SKIP.raw_decode(text, at)[1]).end()
                if text[at] != ",":
                    return None
                at = ws(text, at + 1).end()
            if text[at] == "]":
                return None
            key_at = None
        else:
            return None
    return key_at, at


@dataclass
class Locator:
    """Maps a location (("emitters", 0, "capacity")) to a Problem with line and column,
    found in the source text when a problem is reported (a valid graph never pays)."""

    file: str | None
    entries: dict  # key path -> its (key offset, value offset), as found
    text: str | None = None  # the source

    def _find(self, parts: list) -> tuple[int | None, int] | None:
        path = tuple(parts)
        if path not in self.entries:
            try:
                self.entries[path] = _place(self.text, parts) if self.text else None
            except (ValueError, IndexError, RecursionError):  # text beyond what it can walk
                self.entries[path] = None
        return self.entries[path]

    def problem(self, loc: tuple, message: str, at_key: bool = False) -> Problem:
        parts = list(loc)
        while True:
            found = self._find(parts)
            if found is not None:
                key, value = found
                spot = key if (at_key and key is not None) else value
                return Problem(format_path(loc), message, *_line_column(self.text, spot),
                               self.file)
            if not parts:
                return Problem(format_path(loc), message, None, None, self.file)
            parts.pop()
            at_key = False


MAX_FILE_BYTES = 16 * 1024 * 1024
"""a graph file larger than this is refused before it is read"""
MAX_DEPTH = 64
"""JSON nesting deeper than this is refused (a graph needs about 10 levels)"""
MAX_ITEMS = 10_000
"""a list or object with more entries is refused (a stack, a curve, the user parameters)"""
MAX_INT_DIGITS = 30


class _LongInt(ValueError):
    def __init__(self, literal: str):
        self.literal = literal


def _parse_int(literal: str) -> int:
    if len(literal.lstrip("-")) > MAX_INT_DIGITS:
        raise _LongInt(literal)
    return int(literal)


def _line_column(text: str, offset: int) -> tuple[int, int]:
    """The 1-based line and column of `offset` in `text`."""
    return text.count("\n", 0, offset) + 1, offset - (text.rfind("\n", 0, offset) + 1) + 1


def _at(text: str, offset: int, message: str, file: str | None) -> Problem:
    return Problem("", message, *_line_column(text, offset), file)


def read_json(text: str, file: str | None = None) -> tuple[Any, Locator]:
    try:
        data = json.loads(text, parse_int=_parse_int)
    except json.JSONDecodeError as e:
        raise GraphError([Problem("", f"malformed JSON: {e.msg}", e.lineno, e.colno, file)]) from None
    except _LongInt as e:
        raise GraphError([_at(text, max(text.find(e.literal), 0), f"a number of "
                              f"{len(e.literal.lstrip('-')):,} digits (at most "
                              f"{MAX_INT_DIGITS} are read)", file)]) from None
    except RecursionError:
        raise GraphError([Problem("", f"JSON nested too deeply to read (a graph may nest "
                                  f"at most {MAX_DEPTH} levels)", None, None, file)]) from None
    return data, Locator(file, {}, text)


def read_bytes(path: str | Path) -> bytes:
    """A graph file's bytes; refused before reading beyond MAX_FILE_BYTES."""
    p = Path(path)
    try:
        check_size(p.stat().st_size, p)
        return p.read_bytes()
    except (OSError, ValueError) as e:
        why = getattr(e, "strerror", None) or str(e)
        raise GraphError([Problem("", f"cannot read {p}: {why}", None, None, str(p))]) from None


def check_size(size: int, path: str | Path) -> None:
    """GraphError for a graph file of more than MAX_FILE_BYTES (read or about to be)."""
    if size > MAX_FILE_BYTES:
        raise GraphError([Problem("", f"the file is {_size(size)}; a graph may be at "
                                  f"most {_size(MAX_FILE_BYTES)}", None, None, str(path))])


def _size(n: int) -> str:
    return f"{n / 2**20:.1f} MiB ({n:,} bytes)"


def decode(raw: bytes, file: str | None = None) -> str:
    """UTF-8 text (a UTF-8 byte-order mark is dropped); anything else is a problem with
    the line and column of the first bad byte."""
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise GraphError([Problem("", "the file is UTF-16 (it starts with a UTF-16 byte-order "
                                  "mark); save it as UTF-8", 1, 1, file)])
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        head = raw[:e.start]
        line = head.count(b"\n") + 1
        col = len(head[head.rfind(b"\n") + 1:].decode("utf-8", "replace")) + 1
        raise GraphError([Problem("", f"not UTF-8: byte 0x{raw[e.start]:02x} at offset "
                                  f"{e.start} ({e.reason}); save the file as UTF-8",
                                  line, col, file)]) from None


_TINY_BITS = struct.unpack("<Q", struct.pack("<d", FLOAT32_TINY))[0]


def _below_float32(v: float) -> bool:
    """0 < |v| < float32's smallest normal number, tested on the bits: a float compare
    would read a float64 denormal as 0 once Taichi has run in the process (it sets the
    CPU's flush-to-zero and denormals-are-zero flags), so validation would depend on
    what the process ran before."""
    bits = struct.unpack("<Q", struct.pack("<d", v))[0] & ~(1 << 63)
    return 0 < bits < _TINY_BITS


def scan(data: Any, where: Locator) -> list[Problem]:
    """Problems no schema can see, one per place, found without recursion: NaN and
    ±Infinity (JSON has neither; Python's reader accepts both, and 1e999 overflows to
    infinity), numbers beyond float32 (every value is simulated as one) and nonzero ones
    below its normal range (_below_float32); strings
    holding a lone UTF-16 surrogate (JSON allows "\\ud800"; no file, terminal or
    recording can hold it); nesting deeper than MAX_DEPTH; lists and objects longer than
    MAX_ITEMS."""
    problems = []
    stack: list[tuple[Any, tuple]] = [(data, ())]
    while stack:
        v, loc = stack.pop()
        if isinstance(v, float) and not abs(v) <= FLOAT32_MAX:
            what = "NaN" if v != v else "infinite" if abs(v) == float("inf") else f"{v:g}"
            problems.append(where.problem(loc, f"{what} is not a number takifx can simulate "
                                          f"(finite, at most {FLOAT32_MAX:.4g} in size)"))
        elif isinstance(v, float) and _below_float32(v):
            problems.append(where.problem(loc, f"{v!r} is below float32's smallest normal "
                                          f"number ({FLOAT32_TINY:.4g}): the simulation "
                                          "would read it as 0 or a denormal; write 0 or a "
                                          "larger number"))
        elif isinstance(v, str) and _surrogate(v):
            problems.append(where.problem(loc, f"{v!r} holds a lone UTF-16 surrogate, which "
                                          "no file or terminal can hold"))
        elif isinstance(v, (dict, list)):
            if len(loc) >= MAX_DEPTH:
                problems.append(where.problem(loc[:3], f"nested more than {MAX_DEPTH} levels "
                                              "deep"))
                continue
            if len(v) > MAX_ITEMS:
                problems.append(where.problem(loc, f"{len(v):,} entries; at most {MAX_ITEMS:,} "
                                              "are allowed in one list or object"))
                continue
            items = v.items() if isinstance(v, dict) else enumerate(v)
            for k, x in reversed(list(items)):
                if isinstance(k, str) and _surrogate(k):
                    problems.append(where.problem(loc + (k,), f"the key {k!r} holds a lone "
                                                  "UTF-16 surrogate", at_key=True))
                    continue
                stack.append((x, loc + (k,)))
    return problems


def _surrogate(s: str) -> bool:
    try:
        s.encode("utf-8")
    except UnicodeEncodeError:
        return True
    return False


# ---- pydantic errors -> plain messages ------------------------------------------------

_PLAIN = {
    "float_type": "expected a number", "float_parsing": "expected a number",
    "int_type": "expected a whole number", "int_parsing": "expected a whole number",
    "int_from_float": "expected a whole number", "bool_type": "expected true or false",
    "bool_parsing": "expected true or false", "string_type": "expected a string",
    "list_type": "expected a list", "dict_type": "expected an object",
    "model_type": "expected an object", "tuple_type": "expected a list",
    "finite_number": "must be finite",
}


def _model_at(root: type, loc: tuple) -> type | None:
    """The pydantic model class whose field the last element of `loc` names."""
    t: Any = root
    for part in loc[:-1]:
        t = _strip(t)
        if isinstance(part, int):
            args = typing.get_args(t)
            t = args[0] if args else None
        elif isinstance(t, type) and issubclass(t, BaseModel):
            f = t.model_fields.get(part) or next(
                (f for f in t.model_fields.values() if f.alias == part), None)
            t = f.annotation if f else None
        elif typing.get_origin(t) is dict:
            t = typing.get_args(t)[1]
        else:
            return None
    t = _strip(t)
    return t if isinstance(t, type) and issubclass(t, BaseModel) else None


def _strip(t: Any) -> Any:
    while typing.get_origin(t) is typing.Annotated:
        t = typing.get_args(t)[0]
    if typing.get_origin(t) in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        models = [a for a in typing.get_args(t) if isinstance(a, type) and issubclass(a, BaseModel)]
        if len(models) == 1:
            return models[0]
    return t


def _keys(model: type) -> list[str]:
    return [f.alias or n for n, f in model.model_fields.items()]


def plain_message(root: type, loc: tuple, msg: str, kind: str, ctx: dict | None = None) -> tuple[str, bool]:
    """(message, whether it is about the key itself) for one pydantic error."""
    if kind == "extra_forbidden":
        model = _model_at(root, loc)
        hint = did_you_mean(loc[-1], _keys(model)) if model else ""
        known = f" (known: {', '.join(_keys(model))})" if model and not hint else ""
        return f"unknown key {loc[-1]!r}{hint}{known}", True
    if kind == "missing":
        return f"missing required key {loc[-1]!r}", False
    if kind == "literal_error" and ctx and "expected" in ctx:
        return f"expected {ctx['expected']}", False
    if kind == "takifx":
        return msg, False
    if kind in ("union_tag_invalid", "union_tag_not_found") and ctx:
        tags = [t.strip(" '") for t in str(ctx.get("expected_tags", "")).split(",") if t.strip()]
        if kind == "union_tag_not_found":
            return f"missing key {loc[-1]!r} (one of: {', '.join(tags)})", False
        hint = did_you_mean(ctx.get("tag"), tags) or f" (known: {', '.join(tags)})"
        return f"unknown {loc[-1]} {ctx.get('tag')!r}{hint}", False
    return _PLAIN.get(kind, msg[0].lower() + msg[1:] if msg else msg), False


def pydantic_problems(e: ValidationError, root: type, where: Locator, prefix: tuple = ()) -> list[Problem]:
    out = []
    for err in e.errors():
        loc = tuple(err["loc"])
        ctx = err.get("ctx") or {}
        if err["type"] in ("union_tag_invalid", "union_tag_not_found"):  # {"type": ...} unions
            loc += (ctx.get("discriminator", "'type'").strip("'"),)
        msg, at_key = plain_message(root, loc, err["msg"], err["type"], ctx)
        out.append(where.problem(prefix + loc, msg, at_key))
    # "unknown key 'emiters'; did you mean 'emitters'?" already says what is missing.
    suggested = {(p.path.rsplit(".", 1)[0] if "." in p.path else "", p.message.split("'")[-2])
                 for p in out if "did you mean" in p.message}
    out = [p for p in out if not (p.message.startswith("missing required key") and
                                  (p.path.rsplit(".", 1)[0] if "." in p.path else "",
                                   p.path.rsplit(".", 1)[-1]) in suggested)]
    seen, unique = set(), []
    for p in out:
        if (p.path, p.message) not in seen:
            seen.add((p.path, p.message))
            unique.append(p)
    return unique


def validate(data: Any, where: Locator) -> SystemGraph:
    if not isinstance(data, dict):
        raise GraphError([where.problem((), "a system graph is a JSON object")])
    try:
        return SystemGraph.model_validate(data)
    except ValidationError as e:
        raise GraphError(pydantic_problems(e, SystemGraph, where)) from None
