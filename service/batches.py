"""Batches: many views of one scene from one request.

A batch is a list of ordinary renders -- one per view, each with its own
render id, state and tiles -- submitted together, so they share the one
cached accel (the executors build an accel once however many renders
wait for it) and their tiles go through the same queue.  The batch record
(``batch_id -> owner, scene, render ids, fps``) is kept by the store; the
batch's status, frames and animation are read from its renders."""

from __future__ import annotations

import io

import numpy as np
from fastapi.exceptions import RequestValidationError

from core import AdagridError, LimitError
from service.plan import RenderPlan, plan_render
from service.schemas import BatchCreate, BatchPublic, CameraCreate, FramePublic
from service.settings import Settings
from service.store import render_public
from worker.protocol import TERMINAL, camera_from_dict


def plan_batch(settings: Settings, meta: dict, body: BatchCreate) -> list[RenderPlan]:
    """One plan per view, each checked as a render's would be.  Every bad view
    is reported at once: a 422 (RequestValidationError) with one problem per
    view, named by its index."""
    from core import orbit_cameras

    if (body.cameras is None) == (body.orbit is None):
        raise AdagridError("a batch gives either cameras (a list of views) or orbit (a turntable), one of the two")
    views = body.cameras
    if body.orbit is not None:
        o = body.orbit
        base = camera_from_dict(plan_render(settings, meta["content_hash"], meta["camera"], body).camera)
        views = [CameraCreate(eye=c.eye, at=c.at, up=c.up, angle=c.angle, hither=c.hither, width=c.width,
                              height=c.height)
                 for c in orbit_cameras(base, o.frames, centre=o.centre, radius=o.radius, elevation=o.elevation)]
    if len(views) > settings.max_batch_frames:
        raise LimitError(f"{len(views)} views are over the limit max_batch_frames = {settings.max_batch_frames}: "
                         "ask for fewer or raise ADAGRID_MAX_BATCH_FRAMES", limit="max_batch_frames")
    given = body.camera.model_dump(exclude_none=True)
    plans, problems = [], []
    for i, view in enumerate(views):
        camera = CameraCreate(**{**given, **view.model_dump(exclude_none=True)})
        try:
            plans.append(plan_render(settings, meta["content_hash"], meta["camera"],
                                     body.model_copy(update={"camera": camera})))
        except AdagridError as err:  # LimitError too
            where = ("body", "cameras", i) if body.cameras is not None else ("body", "orbit", "frame", i)
            problems.append({"loc": where, "msg": str(err), "type": "value_error"})
    if problems:
        raise RequestValidationError(problems)
    return plans


def batch_public(store, owner: str, batch_id: str, record: dict) -> BatchPublic:
    """The batch's status, read from its frames' renders."""
    frames, error = [], None
    for i, rid in enumerate(record["renders"]):
        state = store.render_state(owner, rid)
        if state is None:  # expired with its render
            frames.append(FramePublic(index=i, render_id=rid, status="failed", tiles_done=0, tiles_total=0,
                                      cache_hit=None))
            error = error or f"frame {i}: its render {rid} has expired"
            continue
        pub = render_public(rid, state)
        frames.append(FramePublic(index=i, render_id=rid, status=pub.status, tiles_done=pub.tiles_done,
                                  tiles_total=pub.tiles_total, cache_hit=pub.cache_hit))
        if pub.status == "failed" and error is None:
            error = f"frame {i}: {pub.error}"
    statuses = [f.status for f in frames]
    if all(s == "done" for s in statuses):
        status = "done"
    elif "failed" in statuses:
        status = "failed"
    elif "cancelled" in statuses:
        status = "cancelled"
    elif all(s == "queued" for s in statuses):
        status = "queued"
    else:
        status = "running"
    return BatchPublic(batch_id=batch_id, scene_id=record["scene_id"], status=status,
                       frames_done=statuses.count("done"), frames_total=len(frames),
                       builds=sum(1 for f in frames if f.cache_hit is False), fps=record["fps"],
                       frames=frames, error=error)


def live_frames(store, owner: str, record: dict) -> list[str]:
    """Render ids of the batch's frames not finished yet."""
    out = []
    for rid in record["renders"]:
        state = store.render_state(owner, rid)
        if state is not None and state["status"] not in TERMINAL:
            out.append(rid)
    return out


def animation(store, record: dict, fmt: str) -> bytes:
    """The batch's frames as one looping animation (APNG or GIF)."""
    from PIL import Image

    from core import animation_bytes

    frames = []
    for rid in record["renders"]:
        png = store.png(rid)
        if png is None:
            raise AdagridError(f"frame render {rid} has no image any more: render the batch again")
        frames.append(np.asarray(Image.open(io.BytesIO(png)).convert("RGB")))
    return animation_bytes(frames, fmt, record["fps"])
