"""``GET /v1/renders/{id}/accel``: the boxes of the accel a render
used, for the viewer's overlay (core.accel.boxes), with the render's camera.

A tenant sees only an accel its own renders have had: the accel is
looked up by the render's accel key (service.cache.accel_key over the
scene's content hash and the render's accel) and served only while its owner
is among the accel's owners, so an accel dropped and built again by
another tenant is a 409 (render again), never a sign of that tenant."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Query
from pydantic import BaseModel, Field

from core import BVH_DEPTH, MAX_BOXES, MAX_BVH_DEPTH, accel_boxes
from service.api.deps import ExecutorDep, OwnerDep, StoreDep
from service.api.routes.renders import _state
from service.cache import accel_key
from service.schemas import CameraPublic, ErrorPublic

router = APIRouter(prefix="/v1", tags=["renders"])


class AccelPublic(BaseModel):
    """The boxes of a render's accel, shallowest first (core.accel.boxes)."""

    render_id: str
    kind: str = Field(description="the accel kind: adaptive and regular have grids, bvh nodes, brute nothing")
    params: dict = Field(description="its build parameters")
    camera: CameraPublic = Field(description="the render's camera, to project the boxes with")
    n_prims: int
    nbytes: int = Field(description="bytes of the accel's arrays")
    stats: dict = Field(description="the build's statistics (core.accel.factory.build_accel)")
    counts: dict[str, int] = Field(description="grids, local_grids, subvoxel_grids, voxels, items; or nodes, leaves")
    total: int = Field(description="boxes the accel has (grids; BVH nodes down to bvh_depth)")
    truncated: bool = Field(description="true when boxes past max_boxes were left out (the deepest)")
    box: list[list[float]] = Field(description="(n, 6): lo x, y, z, hi x, y, z of each box")
    index: list[int] = Field(description="the grid or BVH node of each box")
    depth: list[int] = Field(description="nesting below the root (0): parent grids above a grid, or tree depth")
    level: list[int] = Field(description="0 for a local grid, k for a subvoxel grid k levels below it; BVH: depth")
    res: list[list[int]] = Field(description="(n, 3) voxels per axis of each grid; zeros for BVH nodes")


def _load(store, executor, key: str, owner: str):
    """The accel ``key`` if ``owner``'s renders have had it, else None."""
    if executor.mode == "embedded":
        return executor.cache.owned(key, owner)
    from core import CorruptAccel, accel_from_bytes

    keys = store.accel_keys(key)
    pipe = store.redis.pipeline(transaction=False)
    pipe.get(keys["accel"])
    pipe.sismember(keys["accel_owners"], owner)
    data, had = pipe.execute()
    if data is None or not had:
        return None
    try:
        return accel_from_bytes(data)
    except CorruptAccel:  # a worker rebuilds it for the next render
        return None


def _counts(accel) -> dict[str, int]:
    if len(accel.grid_res):
        return {"grids": len(accel.grid_res), "local_grids": int((accel.grid_level == 0).sum()),
                "subvoxel_grids": int((accel.grid_level > 0).sum()), "voxels": len(accel.cell_start) - 1,
                "items": len(accel.items)}
    if len(accel.node_box):
        return {"nodes": len(accel.node_box), "leaves": int((accel.node_info[:, 0] != -1).sum())}
    return {}


@router.get("/renders/{render_id}/accel", response_model=AccelPublic, responses={
    404: {"model": ErrorPublic}, 409: {"model": ErrorPublic, "description": "the accel is not built yet, "
                                                                            "or no longer cached: render again"}})
def get_accel(render_id: str, owner: OwnerDep, store: StoreDep, executor: ExecutorDep,
              max_boxes: int = Query(MAX_BOXES, ge=0, le=200_000, description="most boxes to return"),
              bvh_depth: int = Query(BVH_DEPTH, ge=0, le=MAX_BVH_DEPTH, description="deepest BVH nodes to return"),
              ) -> AccelPublic:
    """The boxes of the accel this render used, with the render's camera."""
    state = _state(store, owner, render_id)
    meta = store.scene_meta(owner, state["scene_id"])
    if meta is None:
        raise HTTPException(409, f"the scene {state['scene_id']} of render {render_id} is gone: upload it "
                                 "again (POST /v1/scenes), render it and ask for that render's accel")
    spec = state["accel"]
    accel = _load(store, executor, accel_key(meta["content_hash"], spec["kind"], spec["params"]), owner)
    if accel is None:
        if state["status"] in ("queued", "building"):
            raise HTTPException(409, f"render {render_id} is {state['status']}: its accel is not built yet; "
                                     "ask again once it is tracing or done")
        raise HTTPException(409, f"the accel of render {render_id} is no longer cached: render the scene "
                                 "again (POST /v1/scenes/{id}/renders) and ask for the new render's accel")
    b = accel_boxes(accel.arrays, max_boxes, bvh_depth)
    return AccelPublic(
        render_id=render_id, kind=accel.kind, params=accel.params,
        camera=CameraPublic.model_validate(state["camera"]), n_prims=accel.n_prims, nbytes=accel.nbytes,
        stats=accel.stats, counts=_counts(accel.arrays), total=b.total, truncated=b.truncated,
        box=b.box.tolist(), index=b.index.tolist(), depth=b.depth.tolist(), level=b.level.tolist(),
        res=b.res.tolist(),
    )
