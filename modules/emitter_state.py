"""Emitter State: loops, delays and completion of an emitter (Niagara's Emitter State).

The first call of emitter_update. The emitter's age t runs from its (re)start; loop k
is active for `loop_duration` seconds after its delay: with `loop_delay` d and duration
L, loop k is active on [k (d + L) + d, (k + 1)(d + L)) — or, with
`delay_first_loop_only`, on [d + k L, d + (k + 1) L). "once" runs loop 0, "multiple"
`loop_count` loops, "infinite" every loop.

The spawn scripts after it see the loop's age (Niagara's Emitter.LoopedAge) as their
time and spawn only inside active windows: a frame [t, t + dt) is cut at loop starts,
ends and delays into pieces, and each script's count is summed over them (a burst at
spawn_time 0 fires at every loop start, even inside a frame; a rate spawns rate × the
active part of the frame). After the last loop the emitter is complete: nothing more
spawns, and with `inactive_response` "kill" its particles are removed in the frame it
completes (counted in `died` and in `killed_on_completion`); "complete" lets them live
out their lifetimes.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field

from .api import EMITTER_UPDATE, Float, Lit, Module, ModuleInputs, Range


class EmitterState(Module):
    name = "emitter_state"
    stages = frozenset({EMITTER_UPDATE})
    summary = "loop duration, count and delay; what happens when the emitter completes"
    gates_spawning = True

    class Inputs(ModuleInputs):
        loop_behavior: Literal["infinite", "once", "multiple"] = "infinite"
        """how many loops run: every one, one, or loop_count"""
        loop_count: Annotated[int, Field(ge=1)] = 1
        """loops for "multiple\""""
        loop_duration: Annotated[Float, Range(gt=0)] = Lit(1.0)
        """seconds a loop spawns for"""
        loop_delay: Annotated[Float, Range(ge=0)] = Lit(0.0)
        """seconds before each loop (the first only with delay_first_loop_only)"""
        delay_first_loop_only: bool = False
        """delay the first loop only; the later loops follow one another"""
        inactive_response: Literal["complete", "kill"] = "complete"
        """when the last loop ends: let the particles live on, or remove them"""

    def loops(self) -> int | None:
        """How many loops run (None: infinite)."""
        return {"infinite": None, "once": 1, "multiple": self.inputs.loop_count}[
            self.inputs.loop_behavior]

    def window(self, ctx, k: int) -> tuple[float, float]:
        """The emitter ages [start, end) where loop k spawns."""
        length, delay = ctx.host(self.inputs.loop_duration), ctx.host(self.inputs.loop_delay)
        if self.inputs.delay_first_loop_only:
            start = delay + k * length
        else:
            start = k * (delay + length) + delay
        return start, start + length

    def spawn_windows(self, ctx) -> tuple[list[tuple[float, float]], bool]:
        """([(loop age, seconds), ...] pieces of this frame [ctx.time, ctx.time + ctx.dt)
        in which the later scripts spawn; whether the particles go this frame (the
        emitter completes in it, with inactive_response "kill")."""
        t0, t1 = ctx.time, ctx.time + ctx.dt
        length, delay = ctx.host(self.inputs.loop_duration), ctx.host(self.inputs.loop_delay)
        period = length if self.inputs.delay_first_loop_only else delay + length
        first = max(0, math.floor((t0 - delay) / period) - 1)
        n = self.loops()
        pieces = []
        k = first
        while n is None or k < n:
            start, end = self.window(ctx, k)
            if start >= t1:
                break
            lo, hi = max(t0, start), min(t1, end)
            if hi > lo:
                pieces.append((lo - start, hi - lo))
            k += 1
        kill = False
        if n is not None and self.inputs.inactive_response == "kill":
            done = self.window(ctx, n - 1)[1]
            kill = t0 <= done < t1
        return pieces, kill
