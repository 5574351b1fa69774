"""`Simulation.emitters`: a read-only view of each bound emitter.

What `particles()` and `stats()` do not say, for tools and tests: how the emitter is
stored (its places, its order), its compiled kernels (which a reload keeps or compiles
anew) and its data interfaces' runtime storage. A view reads the running Simulation
each time a property is asked for, so one kept across steps and reloads stays current;
nothing it returns writes back (arrays are copies; interface storage is the runtime's
and must be read, not written).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

from takifx.modules.api import BOOL

if TYPE_CHECKING:
    from takifx.graph.plan import EmitterPlan

    from .simulation import Simulation


@dataclass(frozen=True)
class KernelInfo:
    """One stage kernel of an emitter, in stage order (spawn, update, each simulation
    stage, end of frame)."""

    label: str
    """the stage's name in the graph, as stats()["ms"] and reload's "recompiled" give it"""
    iterations: int
    """runs per substep (a simulation stage's `iterations`; 1 otherwise)"""
    compiled: Any
    """the compiled kernel: the same object for as long as reloads keep it"""


class EmitterView:
    """Emitter `name` of a Simulation as it is bound now."""

    __slots__ = ("_sim", "name")

    def __init__(self, sim: "Simulation", name: str):
        self._sim, self.name = sim, name

    def __repr__(self) -> str:
        return f"<emitter {self.name!r}: {self.alive} of {self.capacity} alive>"

    @property
    def _run(self) -> Any:
        return self._sim._get(self.name)

    @property
    def plan(self) -> "EmitterPlan":
        """Its compiled plan (graph/plan.py): spec, attributes, kernels' calls, cell_order."""
        return self._run.b.plan

    @property
    def capacity(self) -> int:
        """Particles it may hold, as the graph gives it."""
        return self._run.b.plan.spec.capacity

    @property
    def stored(self) -> int:
        """Places each per-particle field holds: the capacity, or more with `headroom`."""
        return self._run.b.f.capacity

    @property
    def alive(self) -> int:
        """Particles alive (as Simulation.alive)."""
        return self._run.n

    @property
    def next_unique_id(self) -> int:
        """The UniqueID its next newborn gets."""
        return self._run.next_id

    @property
    def attributes(self) -> Mapping[str, str]:
        """Attribute name -> kind, as stored."""
        return MappingProxyType(self._run.b.f.kinds)

    @property
    def kernels(self) -> tuple[KernelInfo, ...]:
        """Its stage kernels as bound now."""
        return tuple(KernelInfo(k.label, k.iterations, kern) for k, kern in self._run.b.kernels)

    @property
    def recompiled(self) -> int:
        """Kernels compiled into the running program by in-place reloads since it was
        bound (Simulation.reload; each holds memory until a rebuild)."""
        return self._run.b.recompiled

    @property
    def interfaces(self) -> Mapping[str, Any]:
        """Data interface name -> its runtime storage (a neighbour grid's `columns`,
        `start`, `sorted`, ...); Simulation.grid_cells reads a grid in UniqueID places."""
        return MappingProxyType(self._run.b.f.interfaces)

    @property
    def unique_id_order(self) -> np.ndarray | None:
        """The store places of its particles in UniqueID order, which particles() reads
        them by; None where the store is in that order (not stored in cell order)."""
        order = self._sim._id_order(self._run)
        return None if order is None else order.copy()

    def store(self, attributes: Any = None) -> dict[str, np.ndarray]:
        """Its alive particles in the store's own order (what the kernels see; particles()
        gives UniqueID order); keys and `attributes` as particles()'s."""
        e = self._run
        f = e.b.f
        wanted = None if attributes is None else {
            a if a.startswith("Particles.") else "Particles." + a for a in attributes}
        return {a.removeprefix("Particles."): v != 0 if f.kinds[a] == BOOL else v
                for a, v in f.transfer.read(e.n, wanted).items()}


class Emitters(Mapping):
    """Emitter name -> EmitterView, in graph order (Simulation.emitters)."""

    def __init__(self, sim: "Simulation"):
        self._sim = sim

    def __getitem__(self, name: str) -> EmitterView:
        self._sim._get(name)  # a KeyError naming the emitters there are
        return EmitterView(self._sim, name)

    def __iter__(self) -> Iterator[str]:
        return iter(self._sim.emitter_names)

    def __len__(self) -> int:
        return len(self._sim.emitter_names)
