"""Spawn Rate: `spawn_rate` particles per second; the fraction carries to the next frame."""

from typing import Annotated

from .api import EMITTER_UPDATE, Float, Module, ModuleInputs, Range


class SpawnRate(Module):
    name = "spawn_rate"
    stages = frozenset({EMITTER_UPDATE})
    summary = "spawn particles continuously (fractional counts carry over)"

    class Inputs(ModuleInputs):
        spawn_rate: Annotated[Float, Range(ge=0)]
        """particles per second"""

    def spawn_count(self, ctx) -> float:
        return max(ctx.host(self.inputs.spawn_rate), 0.0) * ctx.dt
