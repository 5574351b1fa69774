"""Emitter Transform: where the emitter is, animated over its life, and how its newborns
are placed along the path it moves in a frame (Niagara's system transform with
interpolated spawning; world space).

`position` (cm) is evaluated on the host at the frame's start and end — a literal, a user
parameter, or a curve of Emitter.Age (or Emitter.LoopedAge after an emitter_state) —
and every newborn's Position, as particle_spawn left it (a location module's point, a
`center` relative to the emitter), is moved by it: with `interpolated_spawning` the k-th
of the frame's n newborns is taken as born at the fraction f = (k + 1/2) / n of the
frame, placed at the emitter's position then (linear between the frame's two), and
given the age it would have by the frame's end: Position -= Velocity f dt and
Age -= f dt before this frame's update moves it a whole dt (exact for uniform motion),
so a fast emitter leaves a continuous stream instead of a clump per frame. Without it
every newborn takes the position at the frame's end. Particles already born do not
follow the emitter (world space) unless `local_space`: then every particle moves with
it, (end - start) dt / frame dt each step, and newborns start where the emitter was at
the frame's start, so they end it where it is. A curve of Emitter.LoopedAge that jumps at
a loop's end moves local-space particles with it.

`rotation` (degrees about the world x, then y, then z axis: R = Rz Ry Rx, Houdini's
default order) and `scale` (per axis) turn and stretch the emitter's frame, evaluated as
`position` is: a newborn's Position as particle_spawn left it is a point of that frame,
placed at position + R (scale * Position), and its Velocity (a cone's, an
add_velocity's) is a direction of it, turned to R Velocity (not scaled). Between the
frame's two transforms a newborn at fraction f takes the normalised linear blend of the
two rotations (nlerp: within 0.1% of a constant turn for turns under 20 degrees a
frame) and the linear blend of the scales. In local space each step carries every
particle from the emitter's frame at the step's start to that at its end, x ->
p_b + R_b (s_b / s_a * R_a^-1 (x - p_a)), and turns its Velocity by R_b R_a^-1: a
spinning emitter swings its particles round with it.
"""

import math
from typing import Annotated, Any

from .api import EMITTER_UPDATE, Lit, Module, ModuleInputs, Range, Vec3


def euler_quaternion(degrees) -> tuple[float, float, float, float]:
    """The unit quaternion [x, y, z, w] of turning about world x, then y, then z."""
    q = (0.0, 0.0, 0.0, 1.0)
    for axis, angle in enumerate(degrees):
        h = math.radians(angle) / 2
        r = [0.0, 0.0, 0.0, math.cos(h)]
        r[axis] = math.sin(h)
        q = quaternion_product(r, q)  # the later turn on the left
    return q


def quaternion_product(a, b) -> tuple[float, float, float, float]:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


class EmitterTransform(Module):
    name = "emitter_transform"
    stages = frozenset({EMITTER_UPDATE})
    summary = "the emitter's position, rotation and scale over its life; newborns placed along its path"
    moves_emitter = True

    class Inputs(ModuleInputs):
        position: Vec3 = Lit((0.0, 0.0, 0.0))
        """cm: a literal, user parameter or curve of Emitter.Age (host)"""
        interpolated_spawning: bool = True
        """newborns placed and aged along the frame's path (false: all at its end)"""
        local_space: bool = False
        """particles move with the emitter (interpolation then does not apply)"""
        rotation: Vec3 = Lit((0.0, 0.0, 0.0))
        """degrees about world x, then y, then z; host, as position"""
        scale: Annotated[Vec3, Range(gt=0)] = Lit((1.0, 1.0, 1.0))
        """of the emitter's frame, per axis; host, as position"""

    def turns(self) -> bool:
        """Does the frame turn or stretch (anything but the default literals)?"""
        r, s = self.inputs.rotation, self.inputs.scale
        return not (isinstance(r, Lit) and tuple(r.value) == (0.0, 0.0, 0.0)
                    and isinstance(s, Lit) and tuple(s.value) == (1.0, 1.0, 1.0))

    def spawn_count(self, ctx: Any) -> float:
        return 0.0

    def position_at(self, ctx: Any) -> tuple[float, float, float]:
        """The emitter's position at the host context's time (cm)."""
        return tuple(float(x) for x in ctx.host(self.inputs.position))

    def transform_at(self, ctx: Any) -> list[float]:
        """Position, unit quaternion and scale at the host context's time: 10 numbers."""
        turn = euler_quaternion([float(x) for x in ctx.host(self.inputs.rotation)])
        return [*self.position_at(ctx), *turn, *(float(x) for x in ctx.host(self.inputs.scale))]
