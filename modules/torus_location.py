"""Torus Location: Position uniform in a solid torus (or on its surface) about the z axis
through `center`: `major_radius` from the axis to the tube's centre line, `minor_radius`
the tube's (at most the major radius).

Exact, without rejection (a fixed number of draws per particle, so streams stay stable):
in the tube's cross-section, a point at distance rho from the centre line and angle phi
has density ∝ rho (R + rho cos phi) (Pappus: the ring it sweeps). rho's marginal is
∝ rho, so rho = r sqrt(u) as on a disc (rho = r on the surface); given rho, phi has
CDF (R phi + rho sin phi) / (2 pi R), inverted by 24 bisection steps (2 pi / 2^24 rad);
the angle about the axis is 2 pi w.
"""

import math
from typing import Annotated

from .api import PARTICLE_SPAWN, VEC3, Bool, Float, Lit, Module, ModuleInputs, Piece, Range, Vec3, ti

STEPS = 24


class TorusLocation(Module):
    name = "torus_location"
    stages = frozenset({PARTICLE_SPAWN})
    summary = "Position uniform in a z-axis torus (volume or surface)"
    writes = {"Particles.Position": VEC3}

    class Inputs(ModuleInputs):
        major_radius: Annotated[Float, Range(ge=0)] = Lit(50.0)
        """axis to the tube's centre line, cm"""
        minor_radius: Annotated[Float, Range(ge=0)] = Lit(10.0)
        """the tube's radius, cm (at most major_radius)"""
        center: Vec3 = Lit((0.0, 0.0, 0.0))
        """cm"""
        surface_only: Bool = Lit(False)
        """place on the tube's surface instead of in its volume"""

    def bounds(self):
        c, big, small = (self.literal(k) for k in ("center", "major_radius", "minor_radius"))
        if None in (c, big, small):
            return None
        out, small = big + min(small, big), min(small, big)
        return (c[0] - out, c[1] - out, c[2] - small), (c[0] + out, c[1] + out, c[2] + small)

    def build(self, ctx) -> Piece:
        big, small = ctx.input("major_radius"), ctx.input("minor_radius")
        center, surface = ctx.input("center"), ctx.input("surface_only")
        u0, u1, u2 = (ctx.uniform(ctx.next_draw()) for _ in range(3))
        P = ctx.attr("Particles.Position")

        @ti.func
        def body(i):
            R = big(i)
            r = ti.min(small(i), R)
            rho = r
            if not surface(i):
                rho *= ti.sqrt(u0(i))
            target = 2.0 * math.pi * R * u1(i)
            lo, hi = 0.0, 2.0 * math.pi
            for _ in range(STEPS):  # the CDF is increasing: bisect it
                mid = 0.5 * (lo + hi)
                if R * mid + rho * ti.sin(mid) < target:
                    lo = mid
                else:
                    hi = mid
            phi = 0.5 * (lo + hi)
            theta = 2.0 * math.pi * u2(i)
            ring = R + rho * ti.cos(phi)
            P[i] = center(i) + ti.Vector([ring * ti.cos(theta), ring * ti.sin(theta),
                                          rho * ti.sin(phi)], dt=ti.f32)
        return Piece(body)
