from __future__ import annotations

import time
import uuid
from typing import Literal

from fastapi import APIRouter, HTTPException, Response
from fastapi.concurrency import run_in_threadpool

from service.api.deps import ExecutorDep, OwnerDep, SettingsDep, StoreDep
from service.batches import animation, batch_public, live_frames, plan_batch
from service.plan import initial_state
from service.schemas import BatchCreate, BatchPublic, ErrorPublic

router = APIRouter(prefix="/v1", tags=["batches"])
_ERRORS = {404: {"model": ErrorPublic}, 422: {"model": ErrorPublic}}
_MEDIA = {"png": "image/apng", "gif": "image/gif"}


@router.post("/scenes/{scene_id}/batches", response_model=BatchPublic, status_code=202, responses=_ERRORS)
def create_batch(scene_id: str, body: BatchCreate, response: Response, owner: OwnerDep, settings: SettingsDep,
                 store: StoreDep, executor: ExecutorDep) -> BatchPublic:
    """Queue many views of an uploaded scene (a list of cameras, or an orbit);
    poll the ``Location`` it returns.  Nothing is queued unless every view is good."""
    meta = store.scene_meta(owner, scene_id, touch=True)
    if meta is None:
        raise HTTPException(404, f"no scene {scene_id}: upload it with POST /v1/scenes")
    plans = plan_batch(settings, meta, body)
    bid, now = uuid.uuid4().hex, time.time()
    rids = [uuid.uuid4().hex for _ in plans]
    store.create_batch(bid, {"owner": owner, "scene_id": scene_id, "renders": rids, "fps": body.fps, "created": now})
    for rid, plan in zip(rids, plans):
        executor.submit(rid, scene_id, plan, initial_state(owner, scene_id, plan, now))
    response.headers["Location"] = f"/v1/batches/{bid}"
    return batch_public(store, owner, bid, store.batch(owner, bid))


def _record(store, owner: str, batch_id: str) -> dict:
    record = store.batch(owner, batch_id)
    if record is None:
        raise HTTPException(404, f"no batch {batch_id}")
    return record


@router.get("/batches/{batch_id}", response_model=BatchPublic, responses=_ERRORS)
def get_batch(batch_id: str, owner: OwnerDep, store: StoreDep) -> BatchPublic:
    return batch_public(store, owner, batch_id, _record(store, owner, batch_id))


@router.get("/batches/{batch_id}/frames/{index}.png", response_class=Response, responses={
    200: {"content": {"image/png": {}}}, 404: {"model": ErrorPublic}})
def get_frame(batch_id: str, index: int, owner: OwnerDep, store: StoreDep) -> Response:
    """Frame ``index``'s PNG once it is done (its render's image)."""
    record = _record(store, owner, batch_id)
    if not 0 <= index < len(record["renders"]):
        raise HTTPException(404, f"batch {batch_id} has frames 0 to {len(record['renders']) - 1}, not {index}")
    rid = record["renders"][index]
    state = store.render_state(owner, rid)
    png = store.png(rid) if state is not None and state["status"] == "done" else None
    if png is None:
        raise HTTPException(404, f"frame {index} is {state['status'] if state else 'gone'}, not done: "
                                 f"poll GET /v1/batches/{batch_id}")
    return Response(png, media_type="image/png")


@router.get("/batches/{batch_id}/animation.{fmt}", response_class=Response, responses={
    200: {"content": {"image/apng": {}, "image/gif": {}}}, 404: {"model": ErrorPublic}})
async def get_animation(batch_id: str, fmt: Literal["png", "gif"], owner: OwnerDep, store: StoreDep) -> Response:
    """Every frame as one looping animation, once all are done: ``animation.png``
    (animated PNG: each frame exactly its render's pixels) or ``animation.gif``."""
    record = _record(store, owner, batch_id)
    status = (await run_in_threadpool(batch_public, store, owner, batch_id, record)).status
    if status != "done":
        raise HTTPException(404, f"batch {batch_id} is {status}, not done: poll GET /v1/batches/{batch_id}")
    data = await run_in_threadpool(animation, store, record, fmt)
    return Response(data, media_type=_MEDIA[fmt])


@router.delete("/batches/{batch_id}", response_model=BatchPublic, responses={**_ERRORS, 409: {"model": ErrorPublic}})
def cancel_batch(batch_id: str, owner: OwnerDep, store: StoreDep, executor: ExecutorDep) -> BatchPublic:
    """Cancel every frame not finished yet."""
    record = _record(store, owner, batch_id)
    live = live_frames(store, owner, record)
    if not live:
        raise HTTPException(409, f"batch {batch_id} has no frame left to cancel")
    for rid in live:
        executor.cancel(rid)
    return batch_public(store, owner, batch_id, record)
