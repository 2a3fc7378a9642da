"""Request and response bodies, one family per resource (``...Create`` comes
in, ``...Public`` goes out), as in full-stack-fastapi-template."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from core import BUILDERS, DEFAULT_KIND, MAX_COORD, MAX_DEPTH_LIMIT, MAX_SAMPLES, MAX_SPACING, params_schema
from worker.protocol import STATUSES

Vec3 = tuple[float, float, float]
#: a point or direction a request may give: finite, within the scenes' bound (core.scene.model.MAX_COORD)
Coord = Annotated[float, Field(ge=-MAX_COORD, le=MAX_COORD)]
#: the most an image edge or a frame count may be in any request (a 32-bit
#: count); the service's settings bound them further (max_pixels,
#: max_batch_frames: a 422 limit_exceeded)
MAX_COUNT = 2**31 - 1

#: a render's status, for the OpenAPI schema: the values of worker.protocol.Status, their one home
RenderStatus = Literal[STATUSES]


class FieldProblem(BaseModel):
    """One request field that was refused."""

    field: str = Field(description="where, dotted from the request part: 'body.accel.params.bins', 'query.partial'")
    problem: str = Field(description="what is wrong and what to give instead")


class ErrorPublic(BaseModel):
    """Every error the service returns: what went wrong and how to fix it."""

    error: str = Field(description="short machine-readable kind, e.g. 'scene_error', 'limit_exceeded', 'not_found'")
    detail: str | list[FieldProblem] | dict = Field(description=(
        "what a person can act on: the fields refused ('invalid_request' from the schema or a build "
        "parameter's range), the line of a scene file ('scene_error'), the limit to raise ('limit_exceeded'), "
        "else a sentence"))


# -- scenes ------------------------------------------------------------------
class CameraPublic(BaseModel):
    """The NFF camera: ``from`` (eye), ``at``, ``up``, full field of view ``angle`` in degrees."""

    model_config = ConfigDict(populate_by_name=True)

    eye: Vec3 = Field(alias="from", serialization_alias="from")
    at: Vec3
    up: Vec3
    angle: float
    hither: float
    width: int
    height: int


class ScenePublic(BaseModel):
    scene_id: str = Field(description="the upload's id (SHA-256 of the scene's content hash and its camera): "
                                      "the same geometry with another camera is another scene id")
    content_hash: str = Field(description="canonical hash of everything an accel build reads (SHA-256): "
                                          "uploads that differ only in their camera share it, and one cached accel")
    filename: str
    n_prims: int = Field(description="primitives after triangulation")
    n_triangles: int
    n_spheres: int
    n_cones: int
    sources: dict[str, int] = Field(description="source primitives of the file by kind")
    bounds: list[float] = Field(description="lo x, y, z, hi x, y, z")
    camera: CameraPublic | None = Field(description="the file's camera, the default of every render")


# -- renders -------------------------------------------------------------------
class CameraCreate(BaseModel):
    """Any field left out comes from the scene file's camera (or NFF's defaults)."""

    model_config = ConfigDict(populate_by_name=True, extra="forbid")

    eye: tuple[Coord, Coord, Coord] | None = Field(None, alias="from")
    at: tuple[Coord, Coord, Coord] | None = None
    up: tuple[Coord, Coord, Coord] | None = None
    angle: float | None = Field(None, gt=0, lt=180, description="full field of view in degrees")
    hither: float | None = Field(None, ge=0, le=MAX_COORD, description="near clipping distance")
    width: int | None = Field(None, ge=1, le=MAX_COUNT, description="pixels; width x height at most the service's max_pixels "
                                                       "(ADAGRID_MAX_PIXELS, else a 422 limit_exceeded)")
    height: int | None = Field(None, ge=1, le=MAX_COUNT, description="pixels (see width)")


def _accel_schema(schema: dict) -> None:
    """AccelCreate as published: one variant per kind, each with its build
    parameters' ranges and defaults from core (core.accel.factory
    .params_schema), which checks the same specs when a render is asked for."""
    variants = [{"title": kind, "type": "object", "required": ["kind"], "additionalProperties": False,
                 "properties": {"kind": {"const": kind}, "params": params_schema(kind)}} for kind in sorted(BUILDERS)]
    variants.append({"title": f"the default kind ({DEFAULT_KIND})", "type": "object", "additionalProperties": False,
                     "properties": {"kind": {"type": "null"}, "params": params_schema(DEFAULT_KIND)}})
    description = schema.get("description")
    schema.clear()
    schema.update(title="AccelCreate", anyOf=variants, description=description)


class AccelCreate(BaseModel):
    """The acceleration structure and its build parameters; a parameter left
    out takes its default, one out of range is a 422 naming
    ``body.accel.params.NAME``."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=lambda schema, cls: _accel_schema(schema))

    kind: str | None = Field(None, description="acceleration structure; default: the library's default kind")
    params: dict[str, bool | int | float | str] = Field(default_factory=dict, description="build parameters of that kind, e.g. f, m, max_objects")


#: every sampling mode of core.render.options.RenderOptions (SAMPLING_MODES; a test keeps them equal)
SamplingMode = Literal["center", "corners", "adaptive"]

# The render options a request may give, at the top level or in ``options``:
# core RenderOptions fields with its bounds (core.render.options), checked
# again there.
Sampling = Annotated[SamplingMode | None, Field(description=(
    "'center' (default): one eye ray through each pixel centre; 'corners': the SPD procedure, rays "
    "through the (W+1) x (H+1) pixel corners, each pixel the mean of its four; 'adaptive': adaptive "
    "area sampling on the corners lattice (see threshold and spacing)"))]
Samples = Annotated[int | None, Field(ge=1, le=MAX_SAMPLES, description=(
    "rays per pixel with 'center' or 'corners' (default 1; at most the service's max_samples, "
    "ADAGRID_MAX_SAMPLES, too): each pixel the mean of that many stratified points inside it; "
    "'adaptive' takes 1 only"))]
Threshold = Annotated[float | None, Field(ge=0, allow_inf_nan=False, description=(
    "'adaptive' only (default 0.02): a square of the coarse lattice is subdivided where its corner "
    "colours differ by this much or more (max abs per channel, linear RGB) or hit different primitives; "
    "0 traces every corner, i.e. the 'corners' image exactly"))]
Spacing = Annotated[int | None, Field(ge=1, le=MAX_SPACING, description=(
    "'adaptive' only (default 8): spacing in pixels of the coarse lattice traced first (powers of 2 "
    "subdivide evenly)"))]


class OptionsCreate(BaseModel):
    """Further render options, core RenderOptions fields; the sampling fields
    may be given here instead of at the top level (not both)."""

    model_config = ConfigDict(extra="forbid")

    max_depth: int | None = Field(None, ge=1, le=MAX_DEPTH_LIMIT, description=(
        "deepest level of the ray tree, the eye ray being 1 (default 5, the SPD's)"))
    ambient: float | None = Field(None, ge=0, allow_inf_nan=False, description=(
        "ambient light, added as ambient * Kd * colour at every hit (default 0.1)"))
    sampling: Sampling = None
    samples: Samples = None
    threshold: Threshold = None
    spacing: Spacing = None


class RenderCreate(BaseModel):
    """A render of an uploaded scene.  The sampling fields are core's
    RenderOptions fields of the same names (each may instead be given in
    ``options``, not both); left out, they take RenderOptions' defaults."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"camera": {"width": 512, "height": 512}, "tile_size": 64},
        {"sampling": "corners", "samples": 16},
        {"sampling": "adaptive", "threshold": 0.02, "spacing": 8, "accel": {"kind": "adaptive"}},
    ]})

    camera: CameraCreate = Field(default_factory=CameraCreate)
    sampling: Sampling = None
    samples: Samples = None
    threshold: Threshold = None
    spacing: Spacing = None
    options: OptionsCreate = Field(default_factory=OptionsCreate)
    accel: AccelCreate = Field(default_factory=AccelCreate)
    tile_size: int = Field(64, ge=8, le=1024, description="tile edge in pixels; one tile is one unit of work")


class Timings(BaseModel):
    queue_wait_s: float | None = Field(None, description="from submission until the first tile started")
    build_s: float = Field(0.0, description="accel build for this render; 0 on a cache hit")
    trace_s: float = Field(0.0, description="tracing time summed over tiles")
    stitch_s: float = 0.0
    total_s: float | None = Field(None, description="from submission until done (or until now)")


class RenderPublic(BaseModel):
    render_id: str
    scene_id: str
    status: RenderStatus
    tiles_done: int
    tiles_total: int
    cache_hit: bool | None = Field(description="the accel came from the cache (None until known)")
    width: int
    height: int
    tile_size: int
    accel: dict
    camera: CameraPublic
    timings: Timings
    stats: dict | None = Field(description="ray statistics summed over tiles (when done)")
    workers: dict[str, int] | None = Field(None, description="tiles traced by each worker (when done)")
    error: str | None = Field(description="why the render failed, in words a person can act on")


class LivePublic(BaseModel):
    status: Literal["alive"]


class HealthPublic(BaseModel):
    status: Literal["ok", "degraded"]
    mode: Literal["embedded", "redis"]
    redis: dict
    workers: dict


# -- batches: many views of one scene --------------------------------------------
class OrbitCreate(BaseModel):
    """A turntable (core.render.camera.orbit_cameras): ``frames`` views on a
    circle about the camera's up axis, each looking at the centre.  Left out,
    centre, radius and elevation come from the batch's camera (its ``at``, its
    eye's distance and height), and frame 0 is that camera's own view."""

    model_config = ConfigDict(extra="forbid")

    frames: int = Field(ge=1, le=MAX_COUNT, description="views of a full turn (at most the service's max_batch_frames)")
    centre: tuple[Coord, Coord, Coord] | None = None
    radius: float | None = Field(None, gt=0, le=MAX_COORD)
    elevation: float | None = Field(None, gt=-90, lt=90, description="degrees above the plane perpendicular to up")


class BatchCreate(RenderCreate):
    """Many views of one scene in one request: ``cameras`` (each filled in
    from ``camera``, then the scene's) or an ``orbit``, one of the two; every
    other field as for one render, the same for every view.  All views share
    one accel, built once, and their tiles go through the same queue.
    Every view is checked before any is queued: the 422 names each bad one
    by its index (``body.cameras.3``)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"orbit": {"frames": 36}, "camera": {"width": 256, "height": 256}},
        {"cameras": [{"from": [0, -6, 2]}, {"from": [6, 0, 2]}], "sampling": "corners"},
    ]})

    cameras: list[CameraCreate] | None = Field(None, min_length=1)
    orbit: OrbitCreate | None = None
    fps: float = Field(12.0, gt=0, le=100, description="frames per second of the batch's animation")


BatchStatus = Literal["queued", "running", "done", "failed", "cancelled"]


class FramePublic(BaseModel):
    index: int
    render_id: str = Field(description="the frame's render: GET /v1/renders/{render_id} has its full status")
    status: RenderStatus
    tiles_done: int
    tiles_total: int
    cache_hit: bool | None


class BatchPublic(BaseModel):
    batch_id: str
    scene_id: str
    status: BatchStatus = Field(description="done when every frame is; failed or cancelled when one is; "
                                            "running once a frame has started")
    frames_done: int
    frames_total: int
    builds: int = Field(description="frames whose accel was built for them (1 for a new scene, 0 when "
                                    "it was cached): the whole batch shares one accel")
    fps: float
    frames: list[FramePublic]
    error: str | None = Field(None, description="the first failed frame's reason")
