"""Closed meshes (`file`: an OBJ, PLY, STL or glTF, read with trimesh at load, relative
to the graph's file and confined to its folder or a library folder), placed at
offset + orientation * (scale * p). Their signed distance field is baked once per
process (`_sdf.py`: exact within two voxels of the surface, `resolution` voxels along
the longest side, the sign by ray parity) and s is trilinear in it with the gradient of
that interpolation (beyond the field's box, 3 voxels past the mesh: the edge value plus
the distance out). An obstacle is met as a box's (depth = r - s along g); a container
(`inside`) by its nearest surface only (depth = s + r along -g: a field has no faces,
so in a mesh's sharp inner corners a grain meets one wall per pass). Features finer
than a voxel are rounded; a mesh with holes is a load problem (it has no inside)."""

from typing import Any

import numpy as np
from pydantic import Field, PrivateAttr

from ..api import ti
from ._shape import Kit, Shape, conjugate, rotate, side_of, unit_quaternion


class MeshCollider(Shape):
    key, order = "meshes", 90
    doc = "closed meshes by a baked distance field [{file, offset, scale, orientation, inside, resolution}]"

    file: str
    """a closed mesh: OBJ, PLY, STL or glTF, relative to the graph file"""
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """where the mesh's origin goes, cm"""
    scale: float = Field(1.0, gt=0)
    """mesh units to cm"""
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    """quaternion [x, y, z, w] turning the mesh about its origin"""
    inside: bool = False
    """false: an obstacle particles stay out of; true: a container they stay in"""
    resolution: int = Field(48, ge=8, le=192)
    """voxels of the baked distance field along the mesh's longest side"""

    _triangles: Any = PrivateAttr(None)  # (triangles, their digest), read at load

    def values(self) -> list[float]:
        """offset, scale, unit quaternion: 8 numbers."""
        return [*self.offset, self.scale, *unit_quaternion(self.orientation)]

    def structure(self):
        return self.inside, self.resolution, self._triangles and self._triangles[1]

    def files(self) -> list[tuple[str, str]]:
        return [("file", self.file)]

    def read_files(self, paths: dict[str, Any]) -> str | None:
        from ..static_mesh_location import mesh_triangles, read_mesh

        try:
            mesh = read_mesh(paths[self.file])
        except ValueError as e:
            return f"{self.file!r}: {e}"
        if not mesh.is_watertight:
            return (f"{self.file!r}: a mesh collider needs a closed mesh (this one has holes or "
                    "open edges, so it has no inside)")
        self._triangles = mesh_triangles(mesh)
        return None

    def field(self) -> tuple[np.ndarray, np.ndarray, float]:
        """The baked distance field (values, origin, voxel size), in mesh units."""
        if self._triangles is None:
            raise RuntimeError("collision: its mesh files were not read (the graph was not checked)")
        return baked_field(*self._triangles, self.resolution)

    def contact(self, kit: Kit):
        values, origin, voxel = self.field()
        distance = field_distance(kit.ctx.table(values.reshape(-1)), [float(x) for x in origin],
                                  voxel, values.shape)
        offset_, scale_, q_, side = kit.param(0, 3), kit.param(3, 1), kit.param(4, 4), side_of(self)
        P, respond = kit.position, kit.respond

        @ti.func
        def contact(i, r, h):
            offset, scale, q = offset_(), scale_(), q_()
            local = rotate(conjugate(q), P[i] - offset) / scale
            s, g = distance(local)
            depth = side * s * scale + r
            if depth > 0.0:
                respond(i, depth, -side * rotate(q, g), r, h)
        return contact


_BAKED: dict[tuple[str, int], tuple] = {}


def baked_field(tris: np.ndarray, digest: str, resolution: int) -> tuple:
    """The mesh's distance field at `resolution` (values, origin, h), baked in Taichi the
    first time this process asks (`_sdf`; a preview's rebuilds reuse it)."""
    key = (digest, resolution)
    if key not in _BAKED:
        from .._sdf import bake

        _BAKED[key] = bake(tris, resolution)
    return _BAKED[key]


def field_distance(values: Any, origin: list[float], h: float, dims: tuple[int, int, int]):
    """ti.func(p): the signed distance and unit gradient at p (mesh units) of the field
    `values` (flattened x-major, voxel centres at origin + (index + 1/2) h): trilinear
    between voxel centres; past them, the edge value plus the distance beyond, along the
    way out."""

    @ti.func
    def distance(p):
        o = ti.Vector(origin)
        top = ti.Vector([dims[0] - 1, dims[1] - 1, dims[2] - 1], dt=ti.f32)
        u = (p - o) / h - 0.5
        uc = ti.min(ti.max(u, 0.0), top)
        base = ti.min(ti.cast(ti.floor(uc), ti.i32),
                      ti.Vector([dims[0] - 2, dims[1] - 2, dims[2] - 2]))
        f = uc - ti.cast(base, ti.f32)
        s = 0.0
        g = ti.Vector([0.0, 0.0, 0.0])
        for dx, dy, dz in ti.static(ti.ndrange(2, 2, 2)):
            v = values[((base[0] + dx) * dims[1] + base[1] + dy) * dims[2] + base[2] + dz]
            w = ti.Vector([f[0] if dx else 1.0 - f[0], f[1] if dy else 1.0 - f[1],
                           f[2] if dz else 1.0 - f[2]])
            dw = ti.Vector([1.0 if dx else -1.0, 1.0 if dy else -1.0, 1.0 if dz else -1.0])
            s += w[0] * w[1] * w[2] * v
            g += v * ti.Vector([dw[0] * w[1] * w[2], w[0] * dw[1] * w[2], w[0] * w[1] * dw[2]])
        out = (u - uc) * h
        beyond = out.norm()
        if beyond > 0.0:
            s += beyond
            g = out / beyond
        else:
            g = g / ti.max(g.norm(), 1e-30)
        return s, g
    return distance

