"""All Rerun logging: a recording of a Simulation (the simulation never imports rerun).

Entity paths (DESIGN "What the viewer shows"):
    /<system>/<emitter>/particles   Points3D per frame (positions, radii, packed colours)
    /<system>/graph                 GraphNodes + GraphEdges of the module stacks (static)
    /<system>/stats/<emitter>/...   Scalars per frame
    /<system>/log                   TextLog of validation and runtime messages
Timelines: `frame` (sequence) and `sim_time` (seconds).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import rerun as rr

from takifx.graph.model import SphereRenderer

from .web import WebViewer


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def pack_colors(rgba: np.ndarray) -> np.ndarray:
    """Linear float RGBA (n, 4) -> packed 0xRRGGBBAA uint32, ~3x cheaper to log."""
    u8 = np.empty(rgba.shape, np.uint8)
    u8[:] = np.clip(rgba, 0.0, 1.0) * 255.0 + 0.5  # the cast truncates: +0.5 rounds
    return u8.view(">u4").reshape(-1).astype(np.uint32)  # bytes R,G,B,A -> 0xRRGGBBAA


def graph_of(plan) -> tuple[list[str], list[str], list[tuple[str, str]]]:
    """(node ids, labels, edges) of the module stacks.

    A node per module call, edges in stack order, and dataflow: a writer of an attribute
    -> a small node labelled with the attribute -> each later module reading it.
    """
    from takifx.graph.plan import input_reads

    ids, labels, edges = [], [], []
    for em in plan.emitters:
        prev = None
        writer: dict[str, str] = {}
        stacks = [("emitter_update", em.spawn_scripts)] + [(k.label, k.calls) for k in em.kernels]
        for label, calls in stacks:
            for n, call in enumerate(calls):
                node = f"{em.name}/{label}/{n}"
                ids.append(node)
                labels.append(f"{em.name}: {call.module.name}\n[{label}]")
                if prev is not None:
                    edges.append((prev, node))
                prev = node
                m = call.module
                reads = set(m.read_set()) | set(m.optional_reads) | input_reads(m)
                for attr in sorted(reads):
                    if attr in writer:
                        via = f"{writer[attr]}->{attr}"
                        if via not in ids:
                            ids.append(via)
                            labels.append(attr.removeprefix("Particles."))
                            edges.append((writer[attr], via))
                        edges.append((via, node))
                for attr in m.write_set():
                    writer[attr] = node
    return ids, labels, edges


def blueprint(plan):
    """The viewer layout sent with every recording and preview."""
    import rerun.blueprint as rrb

    root = f"/{plan.graph.name}"
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin=root, contents=[f"{root}/{e.name}/**" for e in plan.emitters],
                              name="particles"),
            rrb.Vertical(
                rrb.GraphView(origin=f"{root}/graph", name="module stacks"),
                rrb.TimeSeriesView(origin=f"{root}/stats", name="stats"),
                rrb.TextLogView(origin=f"{root}/log", name="log"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def needed_attributes(em) -> set[str]:
    """The attributes an emitter's renderers read (read back from the device per frame)."""
    names = {"Particles.Position"}
    if not em.spec.renderers:
        names.add("Particles.CollisionRadius")  # the default spheres
    for r in em.spec.renderers:
        names |= {getattr(r, key) for key in r.ATTRS if isinstance(getattr(r, key), str)}
        if r.type == "ribbon":
            names |= {"Particles.Age", "Particles.UniqueID"}  # age order
    return names


def attribute_or(p: dict, value, n: int, width: int = 1, default=1.0) -> np.ndarray:
    """A renderer input: the named attribute, else the literal (or `default` when the
    named attribute is absent), broadcast to n particles."""
    if isinstance(value, str):
        key = value.removeprefix("Particles.")
        if key in p:
            return p[key]
        value = default
    return np.broadcast_to(np.asarray(value, np.float32), (n, width) if width > 1 else (n,))


def point_radii(r, p: dict, n: int) -> np.ndarray:
    """Radii of a sphere (radius) or sprite (size / 2) renderer."""
    if r.type == "sphere":
        return attribute_or(p, r.radius, n)
    return 0.5 * attribute_or(p, r.size, n, default=10.0)


class Recorder:
    """Streams a Simulation to an .rrd file, a spawned viewer or a running one."""

    def __init__(self, sim, rrd: str | Path | None = None, spawn: bool = False,
                 connect: str | None = None, web: "WebViewer | None" = None):
        self.sim = sim
        self.web = web
        if web is not None:
            connect = web.grpc_url
        self.root = f"/{sim.graph.name}"
        self.rec = rr.RecordingStream("takifx", recording_id=f"{sim.graph.name}-seed{sim.seed}")
        bp = blueprint(sim.plan)
        if rrd is not None:
            self.rec.save(str(rrd), default_blueprint=bp)
        elif connect is not None:
            self.rec.connect_grpc(connect, default_blueprint=bp)
        elif spawn:
            self.rec.spawn(default_blueprint=bp)
        self._sent_messages = 0
        self._meshes: set[str] = set()
        self._log_static()

    def _log_static(self) -> None:
        ids, labels, edges = graph_of(self.sim.plan)
        self.rec.log(f"{self.root}/graph", rr.GraphNodes(ids, labels=labels), static=True)
        self.rec.log(f"{self.root}/graph", rr.GraphEdges(edges, graph_type="directed"),
                     static=True)

    def log_frame(self) -> None:
        sim, rec = self.sim, self.rec
        rec.set_time("frame", sequence=sim.frame)
        rec.set_time("sim_time", duration=sim.time)
        for em in sim.plan.emitters:
            name = em.name
            p = sim.particles(name, needed_attributes(em))  # renderers may change live
            # no renderer: default spheres, so an emitter is never invisible by accident
            for k, r in enumerate(em.spec.renderers or [SphereRenderer(type="sphere")]):
                self._render(f"{self.root}/{name}", k, r, p)
            s = sim.stats(name)
            for key, v in s.items():  # the runtime's counters, then modules' ("<stage>/<module>/<stat>")
                if key != "ms":
                    parts = "/".join(rr.escape_entity_path_part(x) for x in key.split("/"))
                    rec.log(f"{self.root}/stats/{name}/{parts}", rr.Scalars(float(v)))
            for stage, ms in s.get("ms", {}).items():
                rec.log(f"{self.root}/stats/{name}/ms/{rr.escape_entity_path_part(stage)}",
                        rr.Scalars(ms))
        for msg in sim.messages[self._sent_messages:]:
            rec.log(f"{self.root}/log", rr.TextLog(msg, level="WARN"))
        self._sent_messages = len(sim.messages)

    def _render(self, base: str, k: int, r, p: dict) -> None:
        """One renderer of an emitter: the archetype its `type` promises."""
        rec, n = self.rec, len(p["Position"])
        suffix = f"_{k}" if k else ""

        def attr(value, width=1, default=1.0):
            return attribute_or(p, value, n, width, default)

        key = r.color.removeprefix("Particles.")
        colors = pack_colors(p[key]) if key in p else np.full(n, 0xFFFFFFFF, np.uint32)
        if r.type in ("sphere", "sprite"):
            radii = point_radii(r, p, n)
            rec.log(f"{base}/particles{suffix}", rr.Points3D(p["Position"], radii=radii,
                                                             colors=colors))
        elif r.type == "mesh":
            path = f"{base}/mesh{suffix}"
            if path not in self._meshes:
                self._meshes.add(path)
                rec.log(path, rr.Asset3D(path=self._file(r.mesh)), static=True)
            quats = attr(r.orientation, 4, (0.0, 0.0, 0.0, 1.0))
            rec.log(path, rr.InstancePoses3D(translations=p["Position"],
                                             scales=attr(r.scale, 3), quaternions=quats))
        elif r.type == "ribbon":
            ids = attr(r.ribbon_id, default=0).astype(np.int64)
            age = p.get("Age", -p["UniqueID"].astype(np.float32))
            strips, strip_colors = [], []
            for rid in np.unique(ids):
                sel = np.flatnonzero(ids == rid)
                sel = sel[np.argsort(-age[sel], kind="stable")]  # oldest first
                if len(sel) >= 2:
                    strips.append(p["Position"][sel])
                    strip_colors.append(colors[sel[-1]])
            rec.log(f"{base}/ribbons{suffix}",
                    rr.LineStrips3D(strips, radii=0.5 * r.width, colors=strip_colors))

    def refresh_assets(self) -> None:
        """Send mesh files again on the next frame (one changed on disk)."""
        self._meshes.clear()

    def _file(self, rel: str) -> str:
        base = Path(self.sim.plan.source).resolve().parent if self.sim.plan.source else Path.cwd()
        return str(base / rel)

    def log_text(self, text: str, level: str = "INFO") -> None:
        self.rec.log(f"{self.root}/log", rr.TextLog(text, level=level))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


def open_command(rrd: str | Path) -> str:
    exe = "rerun" if shutil.which("rerun") else "python -m rerun"
    return f"{exe} {rrd}"
