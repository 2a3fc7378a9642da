"""``GET /v1/renders/{id}/structure``: the boxes of the structure a render
used, for the viewer's overlay (core.accel.boxes), with the render's camera.

A tenant sees only a structure its own renders have had: the structure is
looked up by the render's structure key (service.cache.structure_key over the
scene's content hash and the render's accel) and served only while its owner
is among the structure's owners, so a structure dropped and built again by
another tenant is a 409 (render again), never a sign of that tenant."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Query
from pydantic import BaseModel, Field

from core.accel.boxes import BVH_DEPTH, MAX_BOXES, structure_boxes
from core.accel.layout import STACK
from service.api.deps import ExecutorDep, OwnerDep, StoreDep
from service.api.routes.renders import _state
from service.cache import structure_key
from service.schemas import CameraPublic, ErrorPublic

router = APIRouter(prefix="/v1", tags=["renders"])


class StructurePublic(BaseModel):
    """The boxes of a render's structure, shallowest first (core.accel.boxes)."""

    render_id: str
    kind: str = Field(description="the accel kind: adaptive and regular have grids, bvh nodes, brute nothing")
    params: dict = Field(description="its build parameters")
    camera: CameraPublic = Field(description="the render's camera, to project the boxes with")
    n_prims: int
    nbytes: int = Field(description="bytes of the structure's arrays")
    stats: dict = Field(description="the build's statistics (core.accel.structure.build_accel)")
    counts: dict[str, int] = Field(description="grids, local_grids, subvoxel_grids, voxels, items; or nodes, leaves")
    total: int = Field(description="boxes the structure has (grids; BVH nodes down to bvh_depth)")
    truncated: bool = Field(description="true when boxes past max_boxes were left out (the deepest)")
    box: list[list[float]] = Field(description="(n, 6): lo x, y, z, hi x, y, z of each box")
    index: list[int] = Field(description="the grid or BVH node of each box")
    depth: list[int] = Field(description="nesting below the root (0): parent grids above a grid, or tree depth")
    level: list[int] = Field(description="0 for a local grid, k for a subvoxel grid k levels below it; BVH: depth")
    res: list[list[int]] = Field(description="(n, 3) voxels per axis of each grid; zeros for BVH nodes")


def _load(store, executor, key: str, owner: str):
    """The structure ``key`` if ``owner``'s renders have had it, else None."""
    if executor.mode == "embedded":
        return executor.cache.owned(key, owner)
    from core.accel.serialize import CorruptStructure, structure_from_bytes

    keys = store.structure_keys(key)
    pipe = store.redis.pipeline(transaction=False)
    pipe.get(keys["structure"])
    pipe.sismember(keys["structure_owners"], owner)
    data, had = pipe.execute()
    if data is None or not had:
        return None
    try:
        return structure_from_bytes(data)
    except CorruptStructure:  # a worker rebuilds it for the next render
        return None


def _counts(accel) -> dict[str, int]:
    if len(accel.grid_res):
        return {"grids": len(accel.grid_res), "local_grids": int((accel.grid_level == 0).sum()),
                "subvoxel_grids": int((accel.grid_level > 0).sum()), "voxels": len(accel.cell_start) - 1,
                "items": len(accel.items)}
    if len(accel.node_box):
        return {"nodes": len(accel.node_box), "leaves": int((accel.node_info[:, 0] != -1).sum())}
    return {}


@router.get("/renders/{render_id}/structure", response_model=StructurePublic, responses={
    404: {"model": ErrorPublic}, 409: {"model": ErrorPublic, "description": "the structure is not built yet, "
                                                                            "or no longer cached: render again"}})
def get_structure(render_id: str, owner: OwnerDep, store: StoreDep, executor: ExecutorDep,
                  max_boxes: int = Query(MAX_BOXES, ge=0, le=200_000, description="most boxes to return"),
                  bvh_depth: int = Query(BVH_DEPTH, ge=0, le=STACK, description="deepest BVH nodes to return"),
                  ) -> StructurePublic:
    """The boxes of the structure this render used, with the render's camera."""
    state = _state(store, owner, render_id)
    meta = store.scene_meta(owner, state["scene_id"])
    if meta is None:
        raise HTTPException(409, f"the scene {state['scene_id']} of render {render_id} is gone: upload it "
                                 "again (POST /v1/scenes), render it and ask for that render's structure")
    accel = state["accel"]
    structure = _load(store, executor, structure_key(meta["content_hash"], accel["kind"], accel["params"]), owner)
    if structure is None:
        if state["status"] in ("queued", "building"):
            raise HTTPException(409, f"render {render_id} is {state['status']}: its structure is not built yet; "
                                     "ask again once it is tracing or done")
        raise HTTPException(409, f"the structure of render {render_id} is no longer cached: render the scene "
                                 "again (POST /v1/scenes/{id}/renders) and ask for the new render's structure")
    b = structure_boxes(structure.accel, max_boxes, bvh_depth)
    return StructurePublic(
        render_id=render_id, kind=structure.kind, params=structure.params,
        camera=CameraPublic.model_validate(state["camera"]), n_prims=structure.n_prims, nbytes=structure.nbytes,
        stats=structure.stats, counts=_counts(structure.accel), total=b.total, truncated=b.truncated,
        box=b.box.tolist(), index=b.index.tolist(), depth=b.depth.tolist(), level=b.level.tolist(),
        res=b.res.tolist(),
    )
