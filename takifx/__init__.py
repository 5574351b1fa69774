"""takifx: Niagara-like particle systems as JSON graphs, compiled to fused Taichi kernels."""

import os

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "False")  # keep stdout clean (schema)
os.environ.setdefault("TI_LOG_LEVEL", "warn")  # ti.init would otherwise try the network

from takifx.graph import GraphError, Problem  # noqa: E402

__version__ = "0.1.0"


def __getattr__(name: str):
    # Simulation pulls in Taichi; keep `import takifx` light for validate/schema.
    if name == "Simulation":
        from takifx.runtime.simulation import Simulation

        return Simulation
    if name == "wedge":  # parameter sweeps on Ray (the "wedge" extra)
        from takifx.runtime.wedge import wedge

        return wedge
    raise AttributeError(name)


def __dir__() -> list[str]:
    return sorted(__all__)


__all__ = ["GraphError", "Problem", "Simulation", "wedge", "__version__"]
