"""`run --usd OUT.usdc`: bake particles to USD as Houdini writes them.

One `UsdGeom.Points` per emitter under the system's default prim, every frame
time-sampled: `points`, `ids` (so varying particle counts stay matched across frames),
`widths` (2 × the renderer's radius), `velocities` (cm/s, for motion blur),
`accelerations` (the change of velocity of each id since the previous frame, / dt),
`extent`, and vertex-interpolated `primvars:displayColor` / `primvars:displayOpacity`
(linear, as the attributes hold them). Units: centimetres (`metersPerUnit` 0.01), z up
(Unreal's convention). `timeCodesPerSecond` = `framesPerSecond` = the graph's frame rate
(1 / fixed_dt, snapped to the nearest whole or NTSC rate when within 1e-5: 0.016666667 s
is 60 fps), one time code per frame from `startTimeCode` 1.

The layer is saved every `save_every` frames and on close, so an interrupted bake (the
CLI closes its sinks on Ctrl-C and SIGTERM) is a valid stage holding every frame done.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def frame_rate(dt: float) -> float:
    """1 / dt, snapped to a whole or NTSC (n * 1000 / 1001) rate within 1e-5 relative."""
    fps = 1.0 / dt
    for exact in (round(fps), round(fps * 1.001) / 1.001):
        if exact > 0 and abs(fps - exact) <= 1e-5 * exact:
            return float(exact)
    return fps


class UsdBake:
    def __init__(self, sim, path: str | Path, save_every: int = 100):
        from pxr import Usd, UsdGeom

        self.sim, self.path, self.save_every = sim, str(path), save_every
        self.stage = Usd.Stage.CreateNew(self.path)
        UsdGeom.SetStageMetersPerUnit(self.stage, 0.01)
        UsdGeom.SetStageUpAxis(self.stage, UsdGeom.Tokens.z)
        fps = frame_rate(sim.dt)
        self.stage.SetTimeCodesPerSecond(fps)
        self.stage.SetFramesPerSecond(fps)
        self.stage.SetStartTimeCode(1)
        self.stage.SetEndTimeCode(1)
        root = UsdGeom.Xform.Define(self.stage, f"/{_prim(sim.graph.name)}")
        self.stage.SetDefaultPrim(root.GetPrim())
        self.points, used = {}, set()
        for em in sim.plan.emitters:
            name = _prim(em.name)
            while name in used:  # two names that map to one identifier
                name += "_"
            used.add(name)
            pts = UsdGeom.Points.Define(self.stage, f"/{_prim(sim.graph.name)}/{name}")
            api = UsdGeom.PrimvarsAPI(pts)
            api.CreatePrimvar("displayColor", _sdf().ValueTypeNames.Color3fArray,
                              UsdGeom.Tokens.vertex)
            api.CreatePrimvar("displayOpacity", _sdf().ValueTypeNames.FloatArray,
                              UsdGeom.Tokens.vertex)
            self.points[em.name] = pts
        self._prev: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # ids, velocities
        self.frames = 0
        self.last = 1

    def log_frame(self) -> None:
        from pxr import UsdGeom, Vt

        t = self.sim.frame
        for em in self.sim.plan.emitters:
            p = self.sim.particles(em.name)
            if "Position" not in p:  # nothing writes positions: nothing to bake (as the viewer)
                continue
            n = len(p["UniqueID"])
            pts = self.points[em.name]
            ids = p["UniqueID"].astype(np.int64)
            pos = np.ascontiguousarray(p["Position"], np.float32)
            widths = np.ascontiguousarray(2 * radius_of(em, p, n), np.float32)
            rgba = p["Color"] if "Color" in p else np.ones((n, 4), np.float32)
            vel = np.ascontiguousarray(p["Velocity"], np.float32) if "Velocity" in p else \
                np.zeros((n, 3), np.float32)
            pts.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(pos), t)
            pts.GetWidthsAttr().Set(Vt.FloatArray.FromNumpy(widths), t)
            pts.GetIdsAttr().Set(Vt.Int64Array.FromNumpy(ids), t)
            pts.GetVelocitiesAttr().Set(Vt.Vec3fArray.FromNumpy(vel), t)
            pts.GetAccelerationsAttr().Set(Vt.Vec3fArray.FromNumpy(self._accelerations(
                em.name, ids, vel)), t)
            api = UsdGeom.PrimvarsAPI(pts)
            api.GetPrimvar("displayColor").Set(
                Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(rgba[:, :3], np.float32)), t)
            api.GetPrimvar("displayOpacity").Set(
                Vt.FloatArray.FromNumpy(np.ascontiguousarray(rgba[:, 3], np.float32)), t)
            extent = UsdGeom.Points.ComputeExtent(Vt.Vec3fArray.FromNumpy(pos),
                                                  Vt.FloatArray.FromNumpy(widths)) \
                if n else Vt.Vec3fArray([(0, 0, 0), (0, 0, 0)])
            pts.GetExtentAttr().Set(extent, t)
        self.last = t
        self.stage.SetEndTimeCode(t)
        self.frames += 1
        if self.save_every and self.frames % self.save_every == 0:
            self.stage.GetRootLayer().Save()

    def _accelerations(self, name: str, ids: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """(v - v of the same id a frame ago) / dt; 0 for particles born this frame."""
        acc = np.zeros_like(vel)
        prev = self._prev.get(name)
        if prev is not None and len(prev[0]) and len(ids):
            k = np.clip(np.searchsorted(prev[0], ids), 0, len(prev[0]) - 1)  # ids increase
            seen = prev[0][k] == ids
            acc[seen] = (vel[seen] - prev[1][k[seen]]) / self.sim.dt
        self._prev[name] = (ids, vel)
        return acc

    def close(self) -> None:
        self.stage.SetEndTimeCode(self.last)
        self.stage.GetRootLayer().Save()


def _sdf():
    from pxr import Sdf

    return Sdf


def radius_of(em, p: dict, n: int) -> np.ndarray:
    """Radii from the emitter's first sphere or sprite renderer (CollisionRadius, else 1 cm)."""
    from takifx.modules.api import attribute_or

    for r in em.spec.renderers:
        radii = r.radii(p, n)
        if radii is not None:
            return radii
    return attribute_or(p, "Particles.CollisionRadius", n)


def _prim(name: str) -> str:
    """A prim name from free text: ASCII letters, digits and '_' (others as '_')."""
    s = "".join(c if c.isascii() and (c.isalnum() or c == "_") else "_" for c in name)
    return s if s and not s[0].isdigit() else f"_{s}"
