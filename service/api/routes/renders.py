from __future__ import annotations

import time
import uuid

import numpy as np
from fastapi import APIRouter, HTTPException, Response
from fastapi.concurrency import run_in_threadpool

from service.api.deps import ExecutorDep, OwnerDep, SettingsDep, StoreDep
from service.plan import initial_state, plan_render
from service.schemas import ErrorPublic, RenderCreate, RenderPublic
from service.store import render_public
from worker.protocol import TERMINAL, Status

router = APIRouter(prefix="/v1", tags=["renders"])
_ERRORS = {404: {"model": ErrorPublic}, 422: {"model": ErrorPublic}}


@router.post("/scenes/{scene_id}/renders", response_model=RenderPublic, status_code=202, responses=_ERRORS)
def create_render(scene_id: str, body: RenderCreate, response: Response, owner: OwnerDep,
                  settings: SettingsDep, store: StoreDep, executor: ExecutorDep) -> RenderPublic:
    """Queue a render of an uploaded scene; poll the ``Location`` it returns."""
    meta = store.scene_meta(owner, scene_id, touch=True)  # a scene in use stays
    if meta is None:
        raise HTTPException(404, f"no scene {scene_id}: upload it with POST /v1/scenes")
    plan = plan_render(settings, meta["content_hash"], meta["camera"], body)
    rid = uuid.uuid4().hex
    state = initial_state(owner, scene_id, plan, time.time())
    executor.submit(rid, scene_id, plan, state)
    response.headers["Location"] = f"/v1/renders/{rid}"
    return render_public(rid, dict(state, tiles_done=0))


def _state(store, owner: str, render_id: str) -> dict:
    state = store.render_state(owner, render_id)
    if state is None:
        raise HTTPException(404, f"no render {render_id}")
    return state


@router.get("/renders/{render_id}", response_model=RenderPublic, responses=_ERRORS)
def get_render(render_id: str, owner: OwnerDep, store: StoreDep) -> RenderPublic:
    return render_public(render_id, _state(store, owner, render_id))


@router.get("/renders/{render_id}/image.png", response_class=Response, responses={
    200: {"content": {"image/png": {}}}, 404: {"model": ErrorPublic}})
async def get_image(render_id: str, owner: OwnerDep, store: StoreDep, partial: bool = False) -> Response:
    """The stitched PNG once the render is done; ``?partial=1`` gives the tiles finished so far."""
    state = _state(store, owner, render_id)
    png = store.png(render_id) if state["status"] == Status.DONE else None
    if png is None:
        if not partial:
            raise HTTPException(404, f"render {render_id} is {state['status']}, not done: "
                                     "poll GET /v1/renders/{id}, or ask for ?partial=1")
        png = await run_in_threadpool(_partial_png, store, render_id, state)
    return Response(png, media_type="image/png")


def _partial_png(store, render_id: str, state: dict) -> bytes:
    from core import png_bytes, stitch_tiles

    image = stitch_tiles(state["width"], state["height"], store.partial_tiles(render_id))
    return png_bytes(np.ascontiguousarray(image))


@router.delete("/renders/{render_id}", response_model=RenderPublic, responses={**_ERRORS, 409: {"model": ErrorPublic}})
def cancel_render(render_id: str, owner: OwnerDep, store: StoreDep, executor: ExecutorDep) -> RenderPublic:
    state = _state(store, owner, render_id)
    if state["status"] in TERMINAL or not executor.cancel(render_id):
        state = _state(store, owner, render_id)
        raise HTTPException(409, f"render {render_id} is already {state['status']}; nothing to cancel")
    return render_public(render_id, _state(store, owner, render_id))
