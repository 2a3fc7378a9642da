"""Turn a render request into a plan: the resolved camera, render options,
accel kind with every build parameter, and the tiles.  Every limit is checked
here, before any work is queued; violations raise ``LimitError`` (422 naming
the setting) or ``AdagridError`` (422 saying what to change)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from core import DEFAULT_KIND, AdagridError, Camera, LimitError, resolve_params
from service.cache import accel_key
from service.schemas import RenderCreate
from service.settings import Settings
from worker.protocol import Status, camera_fields, camera_from_dict


#: RenderCreate fields that are RenderOptions fields of the same name
SAMPLING_FIELDS = ("sampling", "samples", "threshold", "spacing")


@dataclass(frozen=True)
class RenderPlan:
    camera: dict  #: core Camera fields (eye, at, up, angle, hither, width, height)
    options: dict  #: RenderOptions.to_dict()
    kind: str
    params: dict  #: every build parameter of ``kind``, defaults filled
    tile_size: int
    rects: list  #: [(x0, y0, x1, y1), ...] row-major: core.render.tiles.tile_rects
    accel_key: str
    content_hash: str  #: the scene's (core Scene.content_hash): what the accel must be built from


def plan_render(settings: Settings, content_hash: str, file_camera: dict | None, body: RenderCreate) -> RenderPlan:
    """``content_hash``: the scene's (core Scene.content_hash), which keys the
    accel; ``file_camera``: the upload's camera, the default view."""
    # The renderer's modules, loaded on the first render rather than at start-up.
    from core import RenderOptions, camera_frame, tile_rects

    base = camera_fields(file_camera) if file_camera else asdict(Camera())
    given = body.camera.model_dump(exclude_none=True)
    camera = {**base, **given}
    camera = camera_from_dict(camera)
    camera_frame(camera)  # AdagridError naming the fix for a degenerate view
    camera = asdict(camera)
    w, h = camera["width"], camera["height"]
    if w * h > settings.max_pixels:
        raise LimitError(
            f"{w} x {h} = {w * h} pixels is over the limit max_pixels = {settings.max_pixels}: "
            "render a smaller image or raise ADAGRID_MAX_PIXELS",
            limit="max_pixels",
        )

    raw = body.options.model_dump(exclude_none=True)
    for name in SAMPLING_FIELDS:
        value = getattr(body, name)
        if value is None:
            continue
        if name in raw and raw[name] != value:
            raise AdagridError(f"render option {name} is given twice ({value!r} and options.{name}={raw[name]!r}): "
                               "give it once")
        raw[name] = value
    try:
        options = RenderOptions.from_dict(raw)
    except AdagridError:
        raise
    except (TypeError, ValueError) as err:
        raise AdagridError(f"render options: {err}") from None
    options = options.to_dict()
    samples = int(options.get("samples", 1) or 1)
    if samples > settings.max_samples:
        raise LimitError(
            f"samples = {samples} is over the limit max_samples = {settings.max_samples}: "
            "ask for fewer samples or raise ADAGRID_MAX_SAMPLES",
            limit="max_samples",
        )

    kind = body.accel.kind or DEFAULT_KIND
    params = resolve_params(kind, body.accel.params)  # AdagridError -> 422 naming the parameter

    rects = tile_rects(w, h, body.tile_size)
    if len(rects) > settings.max_tiles:
        raise LimitError(
            f"{w} x {h} in {body.tile_size}-pixel tiles is {len(rects)} tiles, over the limit "
            f"max_tiles = {settings.max_tiles}: use a larger tile_size or raise ADAGRID_MAX_TILES",
            limit="max_tiles",
        )
    return RenderPlan(camera, options, kind, params, body.tile_size, rects, accel_key(content_hash, kind, params), content_hash)


def initial_state(owner: str, scene_id: str, plan: RenderPlan, now: float) -> dict:
    """The state a new render of ``plan`` starts in (what the stores keep)."""
    return {
        "owner": owner, "scene_id": scene_id, "status": Status.QUEUED, "tiles_total": len(plan.rects),
        "width": plan.camera["width"], "height": plan.camera["height"], "tile_size": plan.tile_size,
        "accel": {"kind": plan.kind, "params": plan.params}, "camera": plan.camera, "created": now,
    }
