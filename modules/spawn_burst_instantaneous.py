"""Spawn Burst Instantaneous: `count` particles once, in the frame containing spawn_time."""

from typing import Annotated

from .api import EMITTER_UPDATE, Float, Int, Lit, Module, ModuleInputs, Range


class SpawnBurstInstantaneous(Module):
    name = "spawn_burst_instantaneous"
    stages = frozenset({EMITTER_UPDATE})
    summary = "spawn `count` particles once, in the frame that contains spawn_time"

    class Inputs(ModuleInputs):
        count: Annotated[Int, Range(ge=0)]
        """particles to spawn"""
        spawn_time: Float = Lit(0.0)
        """emitter time of the burst, s"""

    def spawn_count(self, ctx) -> float:
        # Frame k covers [t, t + dt): a burst at 0 fires on the first frame.
        t, dt = ctx.time, ctx.dt
        when = ctx.host(self.inputs.spawn_time)
        return float(max(ctx.host(self.inputs.count), 0)) if t <= when < t + dt else 0.0
