from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request, Response

from service.api.deps import OwnerDep, SettingsDep, StoreDep
from service.scenes import read_upload, scene_meta
from service.schemas import ErrorPublic, ScenePublic

router = APIRouter(prefix="/v1/scenes", tags=["scenes"])

_UPLOAD_DOC = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {"schema": {"type": "object", "required": ["file"],
                                               "properties": {"file": {"type": "string", "format": "binary",
                                                                       "minLength": 1}}}},
            "application/octet-stream": {"schema": {"type": "string", "format": "binary", "minLength": 1}},
        },
        "description": "an NFF or OBJ file (or any mesh trimesh reads), as form field 'file' or as the raw body "
        "with ?filename=NAME.EXT telling the format",
    }
}


@router.post(
    "",
    response_model=ScenePublic,
    status_code=201,
    responses={200: {"model": ScenePublic, "description": "the same scene was uploaded before"},
               413: {"model": ErrorPublic}, 422: {"model": ErrorPublic},
               429: {"model": ErrorPublic, "description": "too many uploads at once: retry after Retry-After s"}},
    openapi_extra=_UPLOAD_DOC,
)
async def upload_scene(request: Request, response: Response, owner: OwnerDep, settings: SettingsDep,
                       store: StoreDep, filename: str | None = None) -> ScenePublic:
    """Upload a scene once; its id is the upload's (content hash and camera).
    429 with Retry-After while max_parallel_uploads uploads are being read."""
    gate = request.app.state.uploads
    gate.enter()
    try:  # the slot is held until the bytes are stored: at most max_parallel_uploads files in memory
        data, name = await read_upload(request, settings.max_upload_bytes, filename)
        meta, new = await gate.run(_accept, store, owner, data, name, settings)
    finally:
        gate.leave()
    if not new:
        response.status_code = 200
    return ScenePublic.model_validate(meta)


def _accept(store, owner: str, data: bytes, name: str, settings) -> tuple[dict, bool]:
    """Parse, describe and store an upload, on the parsing pool (hashing the
    scene and sending the bytes to Redis take a while too); the parsed arrays
    are freed before the store gets the bytes.  (meta, new to ``owner``)."""
    from service.scenes import load_scene  # looked up per call: tests slow it down

    scene = load_scene(data, name, settings.max_prims, settings.max_polygon_vertices)
    meta = scene_meta(scene, name)
    del scene
    return meta, store.add_scene(owner, meta["scene_id"], data, name, meta)


@router.get("/{scene_id}", response_model=ScenePublic, responses={404: {"model": ErrorPublic}})
def get_scene(scene_id: str, owner: OwnerDep, store: StoreDep) -> ScenePublic:
    meta = store.scene_meta(owner, scene_id)
    if meta is None:
        raise HTTPException(404, f"no scene {scene_id}: upload it with POST /v1/scenes")
    return ScenePublic.model_validate(meta)


@router.delete("/{scene_id}", status_code=204, response_class=Response, responses={404: {"model": ErrorPublic}})
def delete_scene(scene_id: str, owner: OwnerDep, store: StoreDep) -> Response:
    """Forget this upload (the scene's bytes go with its last owner; other
    keys' uploads of the same scene stay).  Renders already asked for finish;
    new ones need the scene uploaded again.  Scenes also expire by themselves
    ``ADAGRID_SCENE_TTL_S`` after their last upload or render request."""
    if not store.delete_scene(owner, scene_id):
        raise HTTPException(404, f"no scene {scene_id}: upload it with POST /v1/scenes")
    return Response(status_code=204)
