"""{"user": "Name"}: a user parameter of the system (also readable as User.Name).

Its value lives in the system's parameter field: an edit applies live everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from .._base import FLOAT, INT
from . import InputKind, fail, flat


@dataclass(frozen=True)
class UserRef(InputKind):
    name: str  # without "User."

    key = "user"
    on_host = True
    value_schema = {"type": "string"}
    summary = "a user parameter of the system"

    @classmethod
    def parse(cls, raw: dict, kind: str) -> "UserRef":
        val = raw[cls.key]
        if not isinstance(val, str) or not val:
            fail("user takes a name")
        return cls(val.removeprefix("User."))

    def reads(self, kind: str, kind_of, known=()) -> tuple[set[str], list[str]]:
        full = "User." + self.name
        k = kind_of(full)
        if k is None:
            return set(), [f"unknown user parameter {self.name!r}"]
        if k != kind and not (kind == INT and k == FLOAT):
            return {full}, [f"user parameter {self.name} is a {k}, this input needs a {kind}"]
        return {full}, []

    def kind_given(self, kind_of) -> str | None:
        return kind_of("User." + self.name)

    def user_numbers(self, user: dict[str, Any]) -> list[float]:
        v = user.get(self.name)
        return [] if v is None or isinstance(v, bool) else flat(v)

    def compile(self, kind: str, ctx: Any, path: str) -> Callable:
        return ctx.reader("User." + self.name, kind)

    def host_value(self, user: dict[str, Any], ctx: Any = None) -> Any:
        return user[self.name]
