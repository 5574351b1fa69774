"""Curl Noise Force: a smooth, divergence-free turbulence, deterministic from `seed`.

The field is the curl of a random Fourier vector potential: per octave o (frequency
f·2^o, amplitude 2^-o) and wave k of WAVES, a unit direction a, a unit vector b and a
phase φ drawn from `seed`; with y = x - offset - pan_velocity * Engine.Time,

    PhysicsForce += strength / sqrt(WAVES * octaves) * Σ 2^-o cos(2π f 2^o a·y + φ) (a × b)

Each term is the curl of b sin(…)/(2π f 2^o), so the sum has zero divergence exactly
(in float32: to rounding) and no sources or sinks: particles swirl, never bunch up.
The table is compiled in (an edit of `seed` or `octaves` recompiles; the rest is live).
"""

from typing import Annotated

import numpy as np
from pydantic import Field

from .api import PARTICLE_UPDATE, VEC3, Float, Lit, Module, ModuleInputs, Piece, Range, Vec3, ti

WAVES = 8


def wave_table(seed: int, octaves: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(a, a × b, φ, octave) for every wave, from `seed` (numpy's PCG64: the same on
    every machine)."""
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x6375726C])  # "curl"
    n = WAVES * octaves
    a = rng.normal(size=(n, 3))
    b = rng.normal(size=(n, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    phase = rng.uniform(0.0, 2.0 * np.pi, n)
    return a, np.cross(a, b), phase, np.repeat(np.arange(octaves), WAVES)


class CurlNoiseForce(Module):
    name = "curl_noise_force"
    stages = frozenset({PARTICLE_UPDATE})
    summary = "divergence-free turbulence (kg cm/s^2), deterministic from a seed"
    reads = {"Particles.Position": VEC3}
    optional_reads = {"Particles.PhysicsForce": VEC3}
    writes = {"Particles.PhysicsForce": VEC3}

    class Inputs(ModuleInputs):
        strength: Float = Lit(100.0)
        """typical force, kg cm/s^2 (the field's RMS is about this)"""
        frequency: Annotated[Float, Range(gt=0)] = Lit(0.01)
        """of the first octave, 1/cm (0.01: swirls ~100 cm across)"""
        octaves: Annotated[int, Field(ge=1, le=8)] = 2
        """each doubles the frequency and halves the amplitude (compiled in)"""
        pan_velocity: Vec3 = Lit((0.0, 0.0, 0.0))
        """the field drifts with this velocity, cm/s"""
        offset: Vec3 = Lit((0.0, 0.0, 0.0))
        """shifts the field, cm"""
        seed: Annotated[int, Field(ge=0)] = 0
        """which field (compiled in)"""

    def structure(self):
        return (self.inputs.octaves, self.inputs.seed)

    def build(self, ctx) -> Piece:
        a, axb, phase, octave = wave_table(self.inputs.seed, self.inputs.octaves)
        norm = 1.0 / np.sqrt(len(a))
        waves = [(tuple(map(float, a[k])), tuple(map(float, axb[k])), float(phase[k]),
                  float(2.0 ** octave[k]), float(norm * 0.5 ** octave[k])) for k in range(len(a))]
        strength, freq = ctx.input("strength"), ctx.input("frequency")
        pan, offset, time = ctx.input("pan_velocity"), ctx.input("offset"), ctx.reader("Engine.Time")
        P, F = ctx.attr("Particles.Position"), ctx.attr("Particles.PhysicsForce")

        @ti.func
        def body(i):
            y = P[i] - offset(i) - pan(i) * time(i)
            w = 2.0 * np.pi * freq(i)
            f = ti.Vector([0.0, 0.0, 0.0])
            for k in ti.static(range(len(waves))):
                ak = ti.Vector(waves[k][0], dt=ti.f32)
                ck = ti.Vector(waves[k][1], dt=ti.f32)
                f += waves[k][4] * ti.cos(w * waves[k][3] * ak.dot(y) + waves[k][2]) * ck
            F[i] += strength(i) * f
        return Piece(body)
