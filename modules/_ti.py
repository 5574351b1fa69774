"""Small ti.func helpers shared by modules and the runtime."""

import taichi as ti

_EXP = 0x7F800000


@ti.func
def nonfinite(x):
    """True for NaN or +-inf. Tests the exponent bits, which fast-math cannot fold away."""
    return (ti.bit_cast(ti.cast(x, ti.f32), ti.u32) & ti.u32(_EXP)) == ti.u32(_EXP)


@ti.func
def nonfinite_vec(v):
    b = False
    for k in ti.static(range(v.n)):
        b = b | nonfinite(v[k])
    return b
