"""Line strips joining the particles of each RibbonID, oldest to newest (Rerun LineStrips3D)."""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from . import Renderer, RenderOut


class RibbonRenderer(Renderer):
    """Line strips joining the particles of each RibbonID, oldest to newest."""

    type: Literal["ribbon"]
    ribbon_id: str = "Particles.RibbonID"
    """an int attribute (one ribbon where absent)"""
    width: Annotated[float, Field(gt=0)] = 1.0
    """ribbon width, cm"""
    ATTRS = {**Renderer.ATTRS, "ribbon_id": ("int", "Particles.RibbonID")}

    def attributes(self) -> set[str]:
        return super().attributes() | {"Particles.Age", "Particles.UniqueID"}  # age order

    def log(self, out: RenderOut) -> None:
        p = out.p
        ids = out.attr(self.ribbon_id, default=0).astype(np.int64)
        age = p.get("Age", -p["UniqueID"].astype(np.float32))
        strips, strip_colors = [], []
        for rid in np.unique(ids):
            sel = np.flatnonzero(ids == rid)
            sel = sel[np.argsort(-age[sel], kind="stable")]  # oldest first
            if len(sel) >= 2:
                strips.append(p["Position"][sel])
                strip_colors.append(out.colors[sel[-1]])
        out.rec.log(f"{out.base}/ribbons{out.suffix}",
                    out.rr.LineStrips3D(strips, radii=0.5 * self.width, colors=strip_colors))
