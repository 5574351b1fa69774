"""Static Mesh Location: spawn on the surface of a triangle mesh, uniform by area, or
uniform inside a closed one (Niagara's Static Mesh Location; Houdini's Scatter).

`file` is an OBJ, PLY, STL or glTF mesh read with trimesh when the graph loads (a path
relative to the graph's file, confined to its folder; a changed file reloads). Its
points are placed at offset + scale * p (mesh units to cm).

- "surface": a triangle drawn with probability proportional to its area (a binary
  search of the area CDF), then a point uniform in it (barycentric sqrt(u1): the
  standard area-preserving map), three draws per particle.
- "volume" (the mesh must be closed): up to `tries` points uniform in the mesh's
  bounding box, the first inside it (a ray-parity test against every triangle, along a
  direction off the axes so no ray meets an edge of an axis-aligned mesh); each draw is
  keyed, so the result is deterministic. A particle whose every try fell outside (at a
  fill of 30% of the box, 32 tries miss with probability 1e-5) takes the mesh's
  centroid and is counted in `mesh_location_misses` (a loss, warned once).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field

from .api import (
    INT,
    PARTICLE_SPAWN,
    VEC3,
    FileModule,
    Float,
    Lit,
    ModuleInputs,
    Piece,
    Stat,
    Vec3,
    ti,
)

MAX_TRIANGLES = 200_000
RAY = (1.0, 0.00237, 0.00371)  # off the axes: no ray of an axis-aligned mesh grazes an edge


def read_mesh(path: Path) -> Any:
    """The trimesh.Trimesh in the file; ValueError saying what is wrong with it."""
    try:
        import trimesh
    except ImportError:
        raise ValueError("reading meshes needs trimesh: pip install 'takifx[mesh]'") from None
    try:
        mesh = trimesh.load(str(path), force="mesh")
    except Exception as e:  # noqa: BLE001 - loaders raise many kinds for a bad file
        raise ValueError(f"cannot read it as a mesh: {e}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError("it holds no triangles")
    if len(mesh.faces) > MAX_TRIANGLES:
        raise ValueError(f"{len(mesh.faces):,} triangles: at most {MAX_TRIANGLES:,}")
    if not np.isfinite(mesh.vertices).all():
        raise ValueError("its vertices hold NaN or infinite values")
    if mesh.area <= 0:
        raise ValueError("its triangles have no area")
    return mesh


def mesh_triangles(mesh: Any) -> tuple[np.ndarray, str]:
    """A mesh's triangles (n, 3 corners, 3) as float32 and a digest of them (for a
    module's structure: a changed file recompiles)."""
    tris = np.asarray(mesh.triangles, dtype=np.float32)
    return tris, hashlib.sha256(tris.tobytes()).hexdigest()[:16]


class StaticMeshLocation(FileModule):
    name = "static_mesh_location"
    stages = frozenset({PARTICLE_SPAWN})
    summary = "spawn on a mesh's surface (uniform by area) or inside a closed mesh"
    writes = {"Particles.Position": VEC3}
    stats = {"mesh_location_misses": Stat(
        INT, "sum", "particles no try placed inside the mesh (put at its centroid)",
        loss="particles no try placed inside the mesh were put at its centroid (raise tries)",
        reset="frame")}

    class Inputs(ModuleInputs):
        file: str
        """the mesh: OBJ, PLY, STL or glTF, relative to the graph file"""
        mode: Literal["surface", "volume"] = "surface"
        """on the surface, or inside (a closed mesh)"""
        scale: Float = Lit(1.0)
        """mesh units to cm"""
        offset: Vec3 = Lit((0.0, 0.0, 0.0))
        """added after scaling, cm"""
        tries: Annotated[int, Field(ge=1, le=64)] = 32
        """volume: points drawn in the bounding box before giving up"""

    def load(self, path: Path) -> None:
        mesh = read_mesh(path)
        if self.inputs.mode == "volume" and not mesh.is_watertight:
            raise ValueError("volume sampling needs a closed mesh (this one has holes or open "
                             "edges); use \"mode\": \"surface\"")
        self._tris, self.digest = mesh_triangles(mesh)
        area = np.asarray(mesh.area_faces, dtype=np.float64)
        self._cdf = (np.cumsum(area) / area.sum()).astype(np.float32)
        self._cdf[-1] = 1.0
        self._lo, self._hi = mesh.bounds.astype(np.float32)
        self._centroid = np.asarray(mesh.centroid, dtype=np.float32)

    def structure(self) -> tuple:  # the triangles are compiled in (their count, contents)
        return (self.inputs.mode, self.inputs.tries, self.digest)

    def build(self, ctx) -> Piece:
        self.loaded()
        n = len(self._tris)
        tris, cdf = ctx.table(self._tris.reshape(n, 9)), ctx.table(self._cdf)
        P = ctx.attr("Particles.Position")
        scale, offset = ctx.input("scale"), ctx.input("offset")
        lo, hi = ti.Vector(self._lo.tolist()), ti.Vector(self._hi.tolist())
        centroid, ray = ti.Vector(self._centroid.tolist()), ti.Vector(RAY)
        volume, tries = self.inputs.mode == "volume", self.inputs.tries
        draws = [[ctx.uniform(ctx.next_draw()) for _ in range(3)]]  # surface
        if volume:
            box = ctx.draws(3 * tries)  # try k: draws 3k, 3k + 1, 3k + 2
            misses = ctx.stat("mesh_location_misses")

        @ti.func
        def corner(t, c):
            return ti.Vector([tris[t, 3 * c], tris[t, 3 * c + 1], tris[t, 3 * c + 2]])

        @ti.func
        def on_surface(i):
            u0, u1, u2 = draws[0][0](i), draws[0][1](i), draws[0][2](i)
            a, b = 0, n - 1  # the first triangle whose CDF exceeds u0
            while a < b:
                m = (a + b) // 2
                if cdf[m] <= u0:
                    a = m + 1
                else:
                    b = m
            s = ti.sqrt(u1)
            return (1.0 - s) * corner(a, 0) + s * (1.0 - u2) * corner(a, 1) + \
                s * u2 * corner(a, 2)

        @ti.func
        def inside(p):
            hits = 0
            for t in range(n):  # Moller-Trumbore along `ray`, counting crossings
                v0, v1, v2 = corner(t, 0), corner(t, 1), corner(t, 2)
                e1, e2 = v1 - v0, v2 - v0
                h = ray.cross(e2)
                det = e1.dot(h)
                if ti.abs(det) > 1e-12:
                    f = 1.0 / det
                    s = p - v0
                    u = f * s.dot(h)
                    q = s.cross(e1)
                    v = f * ray.dot(q)
                    if u >= 0.0 and v >= 0.0 and u + v <= 1.0 and f * e2.dot(q) > 0.0:
                        hits += 1
            return hits % 2 == 1

        @ti.func
        def in_volume(i):
            p = centroid
            found = 0
            for k in range(tries):
                if found == 0:
                    c = lo + (hi - lo) * ti.Vector([box(i, 3 * k), box(i, 3 * k + 1),
                                                    box(i, 3 * k + 2)])
                    if inside(c):
                        p = c
                        found = 1
            if found == 0:
                ti.atomic_add(misses[None], 1)
            return p

        @ti.func
        def body(i):
            p = ti.Vector([0.0, 0.0, 0.0])
            if ti.static(volume):
                p = in_volume(i)
            else:
                p = on_surface(i)
            P[i] = offset(i) + scale(i) * p
        return Piece(body)
