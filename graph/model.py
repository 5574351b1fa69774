"""The JSON format as pydantic models (DESIGN.md, "JSON format").

Module calls stay raw dicts here: each is validated against its module's own input
model by `load`, which knows the registry and reports per-call problems with places.
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, PlainValidator, WithJsonSchema
from pydantic_core import PydanticCustomError

Vec3 = tuple[float, float, float]
PosInt = Annotated[int, Field(ge=1)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)


ModuleCall = dict[str, Any]
"""{"module": <name>, <input>: <value>, ...}"""


class SimulationStage(_Strict):
    name: str
    """shown in the plan, stats and profiler"""
    iterations: PosInt = 1
    """how many times the stage runs per frame (PBD: Jacobi iterations)"""
    modules: list[ModuleCall] = []


class NeighborGrid3D(_Strict):
    type: Literal["neighbor_grid_3d"]
    num_cells: tuple[PosInt, PosInt, PosInt]
    """cells per axis"""
    world_bbox_size: tuple[Annotated[float, Field(gt=0)], Annotated[float, Field(gt=0)],
                           Annotated[float, Field(gt=0)]]
    """size of the covered box, cm; a cell should be at least the largest contact distance"""
    center: Vec3 = (0.0, 0.0, 0.0)
    """centre of the box, cm"""
    max_neighbors_per_cell: PosInt | None = None
    """Niagara-style cap; particles beyond it are left out of the cell and counted"""


DataInterface = NeighborGrid3D


class _Renderer(_Strict):
    color: str = "Particles.Color"
    """an RGBA attribute (white where the emitter has none)"""

    # attribute-valued fields: name -> (kind wanted, default attribute that may be absent)
    ATTRS: ClassVar[dict[str, tuple[str, str | None]]] = {"color": ("vec4", "Particles.Color")}


class SphereRenderer(_Renderer):
    """Spheres (Points3D) of a radius attribute or a literal radius."""

    type: Literal["sphere"]
    radius: str | float = "Particles.CollisionRadius"
    """an attribute name or a radius in cm"""
    ATTRS: ClassVar = {**_Renderer.ATTRS, "radius": ("float", None)}


class SpriteRenderer(_Renderer):
    """Camera-facing discs (Points3D) of a size attribute (diameter, cm) or a literal size."""

    type: Literal["sprite"]
    size: str | float = "Particles.SpriteSize"
    """an attribute name or a diameter in cm"""
    ATTRS: ClassVar = {**_Renderer.ATTRS, "size": ("float", None)}


class MeshRenderer(_Renderer):
    """Instances of a mesh file (glTF/GLB/OBJ/STL, via Rerun's Asset3D), posed per particle."""

    type: Literal["mesh"]
    mesh: str
    """path of the mesh file, relative to the graph file"""
    scale: str = "Particles.Scale"
    """a vec3 attribute (1 where absent)"""
    orientation: str = "Particles.MeshOrientation"
    """a quaternion attribute [x, y, z, w] (identity where absent)"""
    ATTRS: ClassVar = {**_Renderer.ATTRS, "scale": ("vec3", "Particles.Scale"),
                       "orientation": ("vec4", "Particles.MeshOrientation")}


class RibbonRenderer(_Renderer):
    """Line strips joining the particles of each RibbonID, oldest to newest."""

    type: Literal["ribbon"]
    ribbon_id: str = "Particles.RibbonID"
    """an int attribute (one ribbon where absent)"""
    width: Annotated[float, Field(gt=0)] = 1.0
    """ribbon width, cm"""
    ATTRS: ClassVar = {**_Renderer.ATTRS, "ribbon_id": ("int", "Particles.RibbonID")}


Renderer = Annotated[SphereRenderer | SpriteRenderer | MeshRenderer | RibbonRenderer,
                     Field(discriminator="type")]


class Emitter(_Strict):
    name: str
    capacity: PosInt
    """most particles alive at once; spawns beyond it are dropped and counted"""
    substeps: PosInt = 1
    """particle_update and the simulation stages run this many times a frame at
    Engine.DeltaTime = fixed_dt / substeps; spawning happens once a frame"""
    emitter_update: list[ModuleCall] = []
    particle_spawn: list[ModuleCall] = []
    particle_update: list[ModuleCall] = []
    simulation_stages: list[SimulationStage] = []
    data_interfaces: dict[str, DataInterface] = {}
    renderers: list[Renderer] = []


def _user_value(v: Any) -> Any:
    if isinstance(v, bool):
        return v
    if isinstance(v, (int, float)):
        return float(v)
    if isinstance(v, list) and len(v) in (3, 4) and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        return tuple(float(x) for x in v)
    raise PydanticCustomError("takifx", "a user parameter is a number, a bool, "
                              "[x, y, z] or [r, g, b, a]")


UserValue = Annotated[Any, PlainValidator(_user_value), WithJsonSchema(
    {"anyOf": [{"type": "number"}, {"type": "boolean"},
               {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 4}]})]


class SystemGraph(_Strict):
    schema_: str | None = Field(None, alias="$schema")
    """path or URL of the JSON Schema (`takifx schema`), for editors"""
    name: str
    seed: int = 0
    """random seed: same graph and seed give bitwise the same particles"""
    fixed_dt: Annotated[float, Field(gt=0)] = 1.0 / 60.0
    """seconds per frame"""
    user: dict[str, UserValue] = {}
    """user parameters, read as {"user": "Name"} or User.Name"""
    emitters: Annotated[list[Emitter], Field(min_length=1)]


STAGE_LISTS = ("emitter_update", "particle_spawn", "particle_update")
