"""Emitter Motion (built-in where an emitter_transform moves the emitter): last in
particle_spawn, each newborn is moved by the emitter's position — interpolated along the
frame's path, at its end, or (local space) at its start — and, in local space, first in
particle_update every particle moves with the emitter, (end - start) * dt / frame dt a
step (emitter_transform's docstring); with `turns` the frame's rotation and scale too.
The host writes the frame's numbers — the positions at its start and end, the first
newborn's slot, the newborns' count, the frame's dt, then the rotations and scales at
its start and end and its start time — into each call's `frame` parameters (FRAME
numbers) before the kernels run."""

from typing import Literal

from .api import (
    FLOAT,
    PARTICLE_SPAWN,
    PARTICLE_UPDATE,
    VEC3,
    Module,
    ModuleInputs,
    Piece,
    ti,
    vec_from,
)
from .collision import conjugate, rotate

MOVES = "Emitter.Transform"  # markers `written` holds when an emitter_transform runs
INTERPOLATES = "Emitter.InterpolatedSpawning"
LOCAL = "Emitter.LocalSpace"
TURNS = "Emitter.Turns"
FRAME = 24  # the host's numbers a frame


class EmitterMotion(Module):
    name = "emitter_motion"
    stages = frozenset({PARTICLE_SPAWN, PARTICLE_UPDATE})
    summary = "newborns moved by the emitter's position; in local space every particle follows"
    builtin = True
    builtin_at = ((PARTICLE_SPAWN, "last"), (PARTICLE_UPDATE, "first"))
    optional_reads = {"Particles.Position": VEC3, "Particles.Velocity": VEC3}

    class Inputs(ModuleInputs):
        mode: Literal["interpolated", "end", "local"] = "interpolated"
        age: bool = False
        """the emitter has Particles.Age (aged along the path too)"""
        turns: bool = False
        """the frame turns or stretches (rotation, scale)"""
        velocity: bool = False
        """the emitter has Particles.Velocity (turned with the frame)"""

    @classmethod
    def builtin_inputs(cls, stage, covered, written):
        if MOVES not in written:
            return None
        mode = "local" if LOCAL in written else "interpolated" if INTERPOLATES in written else "end"
        if stage == PARTICLE_UPDATE and mode != "local":
            return None
        return {"mode": mode, "age": "Particles.Age" in written, "turns": TURNS in written,
                "velocity": "Particles.Velocity" in written}

    def _turned(self) -> dict[str, str]:
        return {"Particles.Velocity": VEC3} if self.inputs.turns and self.inputs.velocity else {}

    def write_set(self) -> dict[str, str]:
        aged = self.inputs.age and self.inputs.mode == "interpolated"
        return {"Particles.Position": VEC3, **({"Particles.Age": FLOAT} if aged else {}),
                **self._turned()}

    def read_set(self) -> dict[str, str]:
        aged = self.inputs.age and self.inputs.mode == "interpolated"
        return {**({"Particles.Age": FLOAT} if aged else {}), **self._turned()}

    def frame_slot(self) -> str:
        return f"{self.path}.frame"

    @staticmethod
    def frame_numbers(start: list[float], end: list[float], dt: float, time: float) -> list[float]:
        """The FRAME numbers `build` reads, from emitter_transform's transforms at the
        frame's start and end (transform_at's 10 numbers each), the frame's dt and start
        time; places 6 and 7 (the first newborn's slot, the newborns' count) are left 0
        for the host to fill once it knows them."""
        return [*start[:3], *end[:3], 0.0, 0.0, dt, *start[3:7], *end[3:7], *start[7:],
                *end[7:], time]

    def params(self):  # the host's numbers for this frame (zeros until it writes them)
        return super().params() + [(self.frame_slot(), [0.0] * FRAME)]

    def build(self, ctx) -> Piece:
        base = ctx.param([0.0] * FRAME, self.frame_slot())
        p0, p1 = vec_from(ctx.params, base, 3), vec_from(ctx.params, base + 3, 3)
        lo, born = vec_from(ctx.params, base + 6, 1), vec_from(ctx.params, base + 7, 1)
        frame_dt = vec_from(ctx.params, base + 8, 1)
        P, V, dt = ctx.attr("Particles.Position"), ctx.reader("Particles.Velocity"), \
            ctx.reader("Engine.DeltaTime")
        mode, updating = self.inputs.mode, ctx.stage == PARTICLE_UPDATE
        aged = self.inputs.age and mode == "interpolated"
        A = ctx.attr("Particles.Age") if aged else None
        turns, Vw = self.inputs.turns, None
        turns_v = turns and self.inputs.velocity
        q0 = q1 = s0 = s1 = t_frame = now = None
        if turns:
            q0, q1 = vec_from(ctx.params, base + 9, 4), vec_from(ctx.params, base + 13, 4)
            s0, s1 = vec_from(ctx.params, base + 17, 3), vec_from(ctx.params, base + 20, 3)
            t_frame, now = vec_from(ctx.params, base + 23, 1), ctx.reader("Engine.Time")
            if self.inputs.velocity:
                Vw = ctx.attr("Particles.Velocity")

        @ti.func
        def at(f):
            """The emitter's frame at fraction f of this frame: position, rotation
            (nlerp), scale (no turn and unit scale where it does not turn)."""
            q = ti.Vector([0.0, 0.0, 0.0, 1.0])
            sc = ti.Vector([1.0, 1.0, 1.0])
            if ti.static(turns):
                b = q1()
                if q0().dot(b) < 0.0:
                    b = -b
                q = ((1.0 - f) * q0() + f * b).normalized()
                sc = s0() + (s1() - s0()) * f
            return p0() + (p1() - p0()) * f, q, sc

        @ti.func
        def place(i, f, back):
            """A newborn (its frame's point and direction) into the world at fraction f,
            moved back along its velocity by `back` seconds."""
            p, q, sc = at(f)
            x, v = P[i], V(i)
            if ti.static(turns):
                x = rotate(q, sc * x)
                if ti.static(turns_v):
                    v = rotate(q, v)
                    Vw[i] = v
            P[i] = x + (p - v * back)

        @ti.func
        def body(i):
            if ti.static(updating and turns):  # local space: from this step's start to its end
                a = (now(i) - t_frame()) / ti.max(frame_dt(), 1e-30)
                pa, qa, sa = at(a)
                pb, qb, sb = at(a + dt(i) / ti.max(frame_dt(), 1e-30))
                inv = conjugate(qa)
                P[i] = pb + rotate(qb, sb / ti.max(sa, 1e-6) * rotate(inv, P[i] - pa))
                if ti.static(turns_v):
                    Vw[i] = rotate(qb, rotate(inv, Vw[i]))
            elif ti.static(updating):  # local space: carried along, this step's share
                P[i] += (p1() - p0()) * (dt(i) / ti.max(frame_dt(), 1e-30))
            else:  # a newborn: along the path, at its end, or (local) at its start, where
                f = 1.0  # this frame's update carries it along
                back = 0.0
                if ti.static(mode == "interpolated"):
                    f = (ti.cast(i, ti.f32) - lo() + 0.5) / ti.max(born(), 1.0)
                    back = f * dt(i)
                    if ti.static(aged):
                        A[i] -= f * dt(i)
                elif ti.static(mode == "local"):
                    f = 0.0
                place(i, f, back)
        return Piece(body)
