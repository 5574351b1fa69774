"""What a particle does at a contact with a collider, whatever its shape: out of the
surface, then restitution and Coulomb friction (on the contact point's slip when the
spheres turn); the rule is in the collision module's docstring."""

from typing import Annotated

from ..api import FLOAT, VEC3, Float, Lit, Module, ModuleInputs, Range, ti


class TurningSpheres(Module):
    """The inputs `rolling` (bool) and `rolling_resistance` shared by the contact modules:
    with rolling they read RotationalInertia and write AngularVelocity; a resistance
    without rolling would be inert, so it is a load problem."""

    @classmethod
    def parse(cls, raw):
        inputs, errors = super().parse(raw)
        if inputs is not None and not inputs.rolling and not (
                isinstance(inputs.rolling_resistance, Lit) and inputs.rolling_resistance.value == 0.0):
            return None, [(("rolling_resistance",), "acts on turning spheres only: set "
                           "\"rolling\": true, or remove it", "takifx")]
        return inputs, errors

    def read_set(self) -> dict[str, str]:
        turning = {"Particles.RotationalInertia": FLOAT} if self.inputs.rolling else {}
        return {**self.reads, **turning}

    def write_set(self) -> dict[str, str]:
        turning = {"Particles.AngularVelocity": VEC3} if self.inputs.rolling else {}
        return {**self.writes, **turning}


class Response(ModuleInputs):
    """The inputs of `collision` after its colliders: how a particle leaves a contact."""

    restitution: Annotated[Float, Range(ge=0, le=1)] = Lit(0.0)
    """0: no bounce, 1: elastic"""
    bounce_threshold: Annotated[Float, Range(ge=0)] = Lit(20.0)
    """cm/s: slower approaches do not bounce (PhysX's 0.2 m/s; resting particles rest)"""
    static_friction: Annotated[Float, Range(ge=0)] = Lit(0.0)
    """Coulomb static coefficient"""
    kinetic_friction: Annotated[Float, Range(ge=0)] = Lit(0.0)
    """Coulomb kinetic coefficient"""
    rolling: bool = False
    """spheres turn: friction spins Particles.AngularVelocity through RotationalInertia"""
    rolling_resistance: Annotated[Float, Range(ge=0)] = Lit(0.0)
    """mu_r of the torque mu_r r N against rolling and spin (needs rolling; 0.001 steel..0.3 sand)"""


def responder(ctx, rolling: bool):
    """The ti.func respond(i, depth, n, r, h) of the module's call: particle i out along
    n by depth, restitution and Coulomb friction, on the contact point's slip when rolling."""
    e, mus, muk = (ctx.input(n) for n in ("restitution", "static_friction", "kinetic_friction"))
    threshold = ctx.input("bounce_threshold")
    P, V = ctx.attr("Particles.Position"), ctx.attr("Particles.Velocity")
    W = mass = inertia = mur = None
    if rolling:
        W, mass = ctx.attr("Particles.AngularVelocity"), ctx.reader("Particles.Mass")
        inertia, mur = ctx.reader("Particles.RotationalInertia"), ctx.input("rolling_resistance")

    @ti.func
    def respond(i, depth, n, r, h):
        P[i] += depth * n
        v = V[i]
        vn = v.dot(n)
        if vn < 0.0:
            vt = v - vn * n
            bounce = e(i)
            if -vn < threshold(i):  # a resting contact: no bounce, no jitter
                bounce = 0.0
            dvn = -(1.0 + bounce) * vn
            slip = vt
            k = 1.0  # slip change per unit velocity change
            lever = -r * n  # the contact point, from the centre
            m_over_i = 0.0
            if ti.static(rolling):
                if inertia(i) > 0.0 and r > 0.0:
                    m_over_i = mass(i) / inertia(i)
                    k += m_over_i * r * r
                    slip = vt + W[i].cross(lever)
            sl = slip.norm()
            u = ti.Vector([0.0, 0.0, 0.0])
            if sl < mus(i) * dvn * k:
                u = -slip / k  # sticks: the slip stops
            elif sl > 0.0:
                u = -slip * ti.min(muk(i) * dvn / sl, 1.0 / k)
            V[i] = vt + u - bounce * vn * n
            P[i] += u * h
            if ti.static(rolling):
                if m_over_i > 0.0:
                    w = W[i] + m_over_i * lever.cross(u)
                    s = w.norm()  # against rolling and spinning alike
                    if s > 0.0:
                        w -= w * ti.min(mur(i) * r * m_over_i * dvn / s, 1.0)
                    W[i] = w
    return respond
