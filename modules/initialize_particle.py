"""Initialize Particle: mass, lifetime, colour and scale of a newborn; Age starts at 0."""

from typing import Annotated

from .api import (
    FLOAT,
    PARTICLE_SPAWN,
    VEC3,
    VEC4,
    Float,
    Lit,
    Module,
    ModuleInputs,
    Piece,
    Range,
    Vec3,
    Vec4,
    ti,
)


class InitializeParticle(Module):
    name = "initialize_particle"
    stages = frozenset({PARTICLE_SPAWN})
    summary = "set Mass, Lifetime, Color, Scale; Age = 0"
    writes = {"Particles.Mass": FLOAT, "Particles.Lifetime": FLOAT, "Particles.Color": VEC4,
              "Particles.Scale": VEC3, "Particles.Age": FLOAT}

    class Inputs(ModuleInputs):
        mass: Annotated[Float, Range(gt=0)] = Lit(1.0)
        """kg"""
        lifetime: Annotated[Float, Range(ge=0)] = Lit(5.0)
        """seconds until the particle dies"""
        color: Vec4 = Lit((1.0, 1.0, 1.0, 1.0))
        """linear RGBA"""
        scale: Vec3 = Lit((1.0, 1.0, 1.0))
        """mesh scale per axis"""

    def build(self, ctx) -> Piece:
        mass, life = ctx.input("mass"), ctx.input("lifetime")
        color, scale = ctx.input("color"), ctx.input("scale")
        M, L, C, S, A = (ctx.attr(n) for n in self.writes)

        @ti.func
        def body(i):
            M[i] = mass(i)
            L[i] = life(i)
            C[i] = color(i)
            S[i] = scale(i)
            A[i] = 0.0
        return Piece(body)
