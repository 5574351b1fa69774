"""Vector Field Force: a force sampled from a baked 3D vector field (Niagara's Sample
Vector Field + Apply Vector Field; Houdini's POP Advect by Volumes).

`file` is a `.npy` array, or a `.npz` holding one (named `field` when it holds more),
of shape (nx, ny, nz, 3), float: the vector at voxel (i, j, k), x first. It is read
when the graph loads (a path relative to the graph's file that may not leave its
folder, as a mesh renderer's; a changed file reloads the graph). The field covers the
box of `size` around `center`: voxel (i, j, k) is the value at the centre of its cell,
lo + (i + 0.5) * size / n, and a position in between is trilinear in its eight
neighbours. Outside the centres, `tiling` "clamp" holds the edge value (the field
extends beyond the box) and "wrap" repeats the box (a periodic field tiles space).

    PhysicsForce += strength * sample           (apply "force", kg cm/s^2 per unit)
    PhysicsForce += strength * sample * Mass    (apply "acceleration", cm/s^2 per unit)
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Annotated, Literal

import numpy as np

from .api import (
    FLOAT,
    PARTICLE_UPDATE,
    VEC3,
    FileModule,
    Float,
    Lit,
    ModuleInputs,
    Piece,
    Range,
    Vec3,
    ti,
)

MAX_VOXELS = 256 ** 3


MAX_FIELD_BYTES = MAX_VOXELS * 3 * 8  # the largest field, as float64


def _npy_size(fp, what: str) -> None:
    """Refuse an .npy (or an .npz member) whose header asks for more than the largest
    field, before numpy allocates it (an .npz of 2.6 MB may hold 2.6 GB)."""
    from numpy.lib import format as npy

    try:
        version = npy.read_magic(fp)
        read = npy.read_array_header_1_0 if version == (1, 0) else npy.read_array_header_2_0
        shape, _, dtype = read(fp)
    except Exception:  # noqa: BLE001 - not an .npy: np.load says what it is
        return
    size = int(np.prod(shape, dtype=object)) * dtype.itemsize
    if size > MAX_FIELD_BYTES:
        raise ValueError(f"{what} holds {size:,} bytes (shape {tuple(shape)}); a vector field "
                         f"has at most {MAX_VOXELS:,} voxels ({MAX_FIELD_BYTES:,} bytes)")


def _check_sizes(path: Path) -> None:
    import zipfile

    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as z:
            for info in z.infolist():
                if info.file_size > MAX_FIELD_BYTES + 4096:  # + the .npy header
                    raise ValueError(f"its member {info.filename!r} decompresses to "
                                     f"{info.file_size:,} bytes; a vector field has at most "
                                     f"{MAX_FIELD_BYTES:,}")
                with z.open(info) as fp:
                    _npy_size(fp, f"its member {info.filename!r}")
        return
    with open(path, "rb") as fp:
        _npy_size(fp, "it")


def read_field(path: Path) -> np.ndarray:
    """The (nx, ny, nz, 3) float32 array of a .npy or .npz file; ValueError saying what
    is wrong with it. Sizes are read from the headers (zip and .npy) before any array."""
    import zipfile

    try:
        _check_sizes(path)  # a ValueError says the size
    except (OSError, EOFError, zipfile.BadZipFile, NotImplementedError) as e:
        raise ValueError(f"cannot read it as .npy or .npz: {e}") from None
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - numpy raises many kinds for a bad file
        raise ValueError(f"cannot read it as .npy or .npz: {e}") from None
    if isinstance(data, np.lib.npyio.NpzFile):
        with data:
            names = list(data.files)
            if "field" in names:
                name = "field"
            elif len(names) == 1:
                name = names[0]
            else:
                raise ValueError(f"an .npz with several arrays needs one named 'field' "
                                 f"(it has: {', '.join(names)})")
            arr = data[name]
        if not isinstance(arr, np.ndarray):  # numpy gives a member that is no .npy as bytes
            raise ValueError(f"its member {name!r} is not an .npy array")
    else:
        arr = data
    if arr.ndim != 4 or arr.shape[3] != 3 or min(arr.shape[:3]) < 1:
        raise ValueError(f"a vector field is an array of shape (nx, ny, nz, 3), not {arr.shape}")
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"a vector field holds numbers, not {arr.dtype}")
    if int(np.prod(arr.shape[:3])) > MAX_VOXELS:
        raise ValueError(f"{arr.shape[:3]} voxels: at most {MAX_VOXELS:,}")
    arr = arr.astype(np.float32)
    if not np.isfinite(arr).all():
        raise ValueError("it holds NaN or infinite values")
    return arr


class VectorFieldForce(FileModule):
    name = "vector_field_force"
    stages = frozenset({PARTICLE_UPDATE})
    summary = "force from a baked vector field (.npy/.npz), trilinear, clamped or tiled"
    reads = {"Particles.Position": VEC3}
    optional_reads = {"Particles.PhysicsForce": VEC3, "Particles.Mass": FLOAT}
    writes = {"Particles.PhysicsForce": VEC3}

    class Inputs(ModuleInputs):
        file: str
        """the field: .npy or .npz, shape (nx, ny, nz, 3), relative to the graph file"""
        center: Vec3 = Lit((0.0, 0.0, 0.0))
        """centre of the field's box, cm"""
        size: Annotated[Vec3, Range(gt=0)] = Lit((100.0, 100.0, 100.0))
        """size of the field's box, cm"""
        strength: Float = Lit(1.0)
        """multiplies the sampled vector"""
        apply: Literal["force", "acceleration"] = "force"
        """the sample as a force, or as an acceleration (times Mass)"""
        tiling: Literal["clamp", "wrap"] = "clamp"
        """outside the voxel centres: hold the edge value, or repeat the box"""

    def load(self, path: Path) -> None:
        self._field = read_field(path)
        self.digest = hashlib.sha256(self._field.tobytes()).hexdigest()[:16]

    def structure(self) -> tuple:  # the field's shape and contents are compiled in
        return (self.inputs.apply, self.inputs.tiling, self.digest)

    def build(self, ctx) -> Piece:
        self.loaded()
        arr = self._field
        nx, ny, nz = arr.shape[:3]
        field = ctx.table(arr)
        dims = ti.Vector([nx, ny, nz], dt=ti.i32)
        center, size, strength = ctx.input("center"), ctx.input("size"), ctx.input("strength")
        P, F = ctx.attr("Particles.Position"), ctx.attr("Particles.PhysicsForce")
        mass = ctx.reader("Particles.Mass")
        wrap, per_mass = self.inputs.tiling == "wrap", self.inputs.apply == "acceleration"

        @ti.func
        def index(c):
            out = ti.min(ti.max(c, 0), dims - 1)
            if ti.static(wrap):
                out = c % dims  # Python's modulo: non-negative for a positive divisor
            return out

        @ti.func
        def body(i):
            u = (P[i] - center(i)) / size(i) * ti.cast(dims, ti.f32) + \
                ti.cast(dims, ti.f32) * 0.5 - 0.5
            if ti.static(not wrap):
                u = ti.min(ti.max(u, 0.0), ti.cast(dims - 1, ti.f32))
            base = ti.cast(ti.floor(u), ti.i32)
            f = u - ti.cast(base, ti.f32)
            v = ti.Vector([0.0, 0.0, 0.0])
            for dx in ti.static(range(2)):
                for dy in ti.static(range(2)):
                    for dz in ti.static(range(2)):
                        w = (dx * f[0] + (1 - dx) * (1.0 - f[0])) * \
                            (dy * f[1] + (1 - dy) * (1.0 - f[1])) * \
                            (dz * f[2] + (1 - dz) * (1.0 - f[2]))
                        v += w * field[index(base + ti.Vector([dx, dy, dz]))]
            s = strength(i)
            if ti.static(per_mass):
                s *= mass(i)
            F[i] += s * v
        return Piece(body)
