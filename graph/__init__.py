"""The authoring model: JSON <-> pydantic, validation, compile passes."""

from .compile import compile_bytes, compile_data, compile_file
from .errors import GraphError, Problem
from .model import SystemGraph
from .plan import Plan, describe

__all__ = ["GraphError", "Plan", "Problem", "SystemGraph", "compile_bytes", "compile_data",
           "compile_file", "describe"]
