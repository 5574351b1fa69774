"""Spheres (Rerun Points3D) of a radius attribute or a literal radius."""

from __future__ import annotations

from typing import Literal

from . import Renderer, RenderOut, attribute_or


class SphereRenderer(Renderer):
    """Spheres (Points3D) of a radius attribute or a literal radius."""

    type: Literal["sphere"]
    radius: str | float = "Particles.CollisionRadius"
    """an attribute name or a radius in cm"""
    ATTRS = {**Renderer.ATTRS, "radius": ("float", None)}

    def radii(self, p, n):
        return attribute_or(p, self.radius, n)

    def log(self, out: RenderOut) -> None:
        out.rec.log(f"{out.base}/particles{out.suffix}", out.rr.Points3D(
            out.p["Position"], radii=self.radii(out.p, out.n), colors=out.colors))
