"""`run --usd OUT.usdc`: bake particles to USD, one UsdGeom.Points per emitter.

Time-sampled points, widths (2 x the renderer's radius), displayColor and ids (so
varying particle counts stay matched across frames). Units: centimetres, stated as
metersPerUnit 0.01; z up (Unreal's convention); timeCodesPerSecond = 1 / fixed_dt, one
time code per frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


class UsdBake:
    def __init__(self, sim, path: str | Path):
        from pxr import Usd, UsdGeom

        self.sim, self.path = sim, str(path)
        self.stage = Usd.Stage.CreateNew(self.path)
        UsdGeom.SetStageMetersPerUnit(self.stage, 0.01)
        UsdGeom.SetStageUpAxis(self.stage, UsdGeom.Tokens.z)
        self.stage.SetTimeCodesPerSecond(1.0 / sim.dt)
        self.stage.SetStartTimeCode(1)
        root = UsdGeom.Xform.Define(self.stage, f"/{_prim(sim.graph.name)}")
        self.stage.SetDefaultPrim(root.GetPrim())
        self.points = {em.name: UsdGeom.Points.Define(self.stage, f"/{_prim(sim.graph.name)}/"
                                                       f"{_prim(em.name)}")
                       for em in sim.plan.emitters}
        self.last = 1

    def log_frame(self) -> None:
        from pxr import Vt

        t = self.sim.frame
        for em in self.sim.plan.emitters:
            p = self.sim.particles(em.name)
            if "Position" not in p:  # nothing writes positions: nothing to bake (as the viewer)
                continue
            n = len(p["UniqueID"])
            pts = self.points[em.name]
            radius = radius_of(em, p, n)
            color = p["Color"][:, :3] if "Color" in p else np.ones((n, 3), np.float32)
            pts.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(p["Position"].astype(np.float32)), t)
            pts.GetWidthsAttr().Set(Vt.FloatArray.FromNumpy((2 * radius).astype(np.float32)), t)
            pts.GetIdsAttr().Set(Vt.Int64Array.FromNumpy(p["UniqueID"].astype(np.int64)), t)
            pts.GetDisplayColorPrimvar().Set(
                Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(color, np.float32)), t)
        self.last = t

    def close(self) -> None:
        self.stage.SetEndTimeCode(self.last)
        self.stage.GetRootLayer().Save()


def radius_of(em, p: dict, n: int) -> np.ndarray:
    """Radii from the emitter's first sphere or sprite renderer (CollisionRadius, else 1 cm)."""
    from takifx.modules.api import attribute_or

    for r in em.spec.renderers:
        radii = r.radii(p, n)
        if radii is not None:
            return radii
    return attribute_or(p, "Particles.CollisionRadius", n)


def _prim(name: str) -> str:
    import re

    s = re.sub(r"\W", "_", name)
    return s if s and not s[0].isdigit() else f"_{s}"
