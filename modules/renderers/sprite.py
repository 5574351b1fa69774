"""Camera-facing discs (Rerun Points3D) of a size attribute (diameter) or a literal size."""

from __future__ import annotations

from typing import Literal

from . import Renderer, RenderOut, attribute_or


class SpriteRenderer(Renderer):
    """Camera-facing discs (Points3D) of a size attribute (diameter, cm) or a literal size."""

    type: Literal["sprite"]
    size: str | float = "Particles.SpriteSize"
    """an attribute name or a diameter in cm"""
    ATTRS = {**Renderer.ATTRS, "size": ("float", None)}

    def radii(self, p, n):
        return 0.5 * attribute_or(p, self.size, n, default=10.0)

    def log(self, out: RenderOut) -> None:
        out.rec.log(f"{out.base}/particles{out.suffix}", out.rr.Points3D(
            out.p["Position"], radii=self.radii(out.p, out.n), colors=out.colors))
