"""Instances of a mesh file (glTF/GLB/OBJ/STL, as Rerun's Asset3D), posed per particle."""

from __future__ import annotations

from typing import Literal

from . import Renderer, RenderOut


class MeshRenderer(Renderer):
    """Instances of a mesh file (glTF/GLB/OBJ/STL, via Rerun's Asset3D), posed per particle."""

    type: Literal["mesh"]
    mesh: str
    """path of the mesh file, relative to the graph file"""
    scale: str = "Particles.Scale"
    """a vec3 attribute (1 where absent)"""
    orientation: str = "Particles.MeshOrientation"
    """a quaternion attribute [x, y, z, w] (identity where absent)"""
    ATTRS = {**Renderer.ATTRS, "scale": ("vec3", "Particles.Scale"),
             "orientation": ("vec4", "Particles.MeshOrientation")}

    def files(self) -> list[tuple[str, str]]:
        return [("mesh", self.mesh)]

    def log(self, out: RenderOut) -> None:
        path = f"{out.base}/mesh{out.suffix}"
        if out.first(path):
            out.rec.log(path, out.rr.Asset3D(path=out.file(self.mesh)), static=True)
        quats = out.attr(self.orientation, 4, (0.0, 0.0, 0.0, 1.0))
        out.rec.log(path, out.rr.InstancePoses3D(translations=out.p["Position"],
                                                 scales=out.attr(self.scale, 3), quaternions=quats))
