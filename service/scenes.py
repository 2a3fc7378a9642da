"""Scene uploads: reading the request body within the size limit, parsing
it with core's readers within the primitive limit, and the public summary."""

from __future__ import annotations

import hashlib
import json
from pathlib import PurePath
from tempfile import SpooledTemporaryFile

from fastapi import HTTPException, Request
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException

from core import LimitError
from worker.protocol import camera_public

DEFAULT_FILENAME = "scene.nff"


class UploadGate:
    """At most ``slots`` uploads read and parsed at once, parsed on a pool of
    their own: a flood of uploads answers 429 beyond that (with Retry-After)
    instead of queueing, and never occupies the request thread pool that
    health, status and cancel are answered on (45 concurrent uploads of a
    20k-vertex polygon once held /v1/health for 96 s)."""

    def __init__(self, slots: int):
        from concurrent.futures import ThreadPoolExecutor

        self.slots = int(slots)
        self.busy = 0  # touched on the event loop only
        self.pool = ThreadPoolExecutor(self.slots, thread_name_prefix="adagrid-parse")

    def enter(self) -> None:
        """Take a slot, or raise the 429 that tells the client when to retry."""
        if self.busy >= self.slots:
            raise HTTPException(429, f"{self.busy} uploads are being read already (max_parallel_uploads = "
                                     f"{self.slots}): retry in a moment, or raise ADAGRID_MAX_PARALLEL_UPLOADS",
                                headers={"Retry-After": "1"})
        self.busy += 1

    def leave(self) -> None:
        self.busy -= 1

    async def run(self, fn, *args):
        """``fn(*args)`` on the parsing pool."""
        import asyncio

        return await asyncio.get_running_loop().run_in_executor(self.pool, fn, *args)

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)


#: Bytes a multipart body may carry beyond ``max_upload_bytes``: its boundaries and part headers.
_FRAMING = 64 * 1024
#: A raw body past this many bytes spools to disk while it arrives (Starlette
#: spools multipart file parts likewise, past 1 MiB).
_SPOOL_BYTES = 1 << 20


async def read_upload(request: Request, max_bytes: int, filename: str | None) -> tuple[bytes, str]:
    """The uploaded file's bytes and name, from a multipart field ``file`` or the
    raw body.  413 past ``max_bytes``, before more than that is read.

    The body is read once, as it arrives: a multipart body straight through
    Starlette's parser, whose file parts spool to temporary files, a raw body
    into one of ours; the file's bytes are then read back as the one bytes
    object that is parsed and stored (the whole body in memory, then the file
    again, cost ~4x the file per upload)."""
    too_big = HTTPException(413, f"the upload is over the limit max_upload_bytes = {max_bytes}: "
                                 "send a smaller scene or raise ADAGRID_MAX_UPLOAD_BYTES")
    multipart = request.headers.get("content-type", "").startswith("multipart/form-data")
    cap = max_bytes + (_FRAMING if multipart else 0)
    length = request.headers.get("content-length")
    if length and length.isdigit() and int(length) > cap:
        raise too_big
    body = _capped(request, cap, too_big)

    if multipart:
        try:
            form = await body.form(max_part_size=max_bytes + 1)
        except StarletteHTTPException as err:  # starlette's parser: a missing boundary, garbage
            if err is too_big:
                raise
            raise HTTPException(400, f"the multipart body cannot be read ({err.detail}): send the scene as "
                                     "form field 'file', or as the raw body with ?filename=NAME.EXT") from None
        try:
            upload = form.get("file")
            if upload is None or isinstance(upload, str):
                raise HTTPException(422, "multipart upload without a file: send the scene as form field 'file'")
            if upload.size is not None and upload.size > max_bytes:
                raise too_big
            data = await upload.read()
        finally:
            await form.close()
        name = filename or upload.filename or DEFAULT_FILENAME
    else:
        with SpooledTemporaryFile(max_size=_SPOOL_BYTES) as spool:
            async for chunk in body.stream():
                spool.write(chunk)
            spool.seek(0)
            data = await run_in_threadpool(spool.read)
        name = filename or DEFAULT_FILENAME
    if not data:
        raise HTTPException(422, "the upload is empty: send an NFF or OBJ file")
    return data, PurePath(name).name or DEFAULT_FILENAME


def _capped(request: Request, cap: int, too_big: HTTPException) -> Request:
    """``request`` with a body stream that raises ``too_big`` as soon as more
    than ``cap`` bytes have arrived (a missing or false Content-Length included)."""
    seen = 0

    async def receive():
        nonlocal seen
        message = await request.receive()
        if message["type"] == "http.request":
            seen += len(message.get("body", b""))
            if seen > cap:
                raise too_big
        return message

    return Request(request.scope, receive)


def load_scene(data: bytes, filename: str, max_prims: int, max_polygon_vertices: int = 4096):
    """Parse an upload with core's readers; LimitError past ``max_prims`` or
    ``max_polygon_vertices``."""
    from core import ReadLimits, load_scene_bytes

    limits = ReadLimits(max_prims=max_prims, max_bytes=max(1, len(data)), max_polygon_vertices=max_polygon_vertices)
    scene = load_scene_bytes(data, filename, limits=limits)
    if scene.n_prims > max_prims:
        raise LimitError(f"{filename} has {scene.n_prims} primitives, over the limit max_prims = {max_prims}: "
                         "upload a smaller scene or raise ADAGRID_MAX_PRIMS", limit="max_prims")
    return scene


def upload_id(scene) -> str:
    """The id of an upload: its scene's content hash and its camera.  Two files
    with the same geometry and other cameras are two uploads, each rendering
    from its own camera by default; they share one content hash, and so one
    cached accel."""
    cam = scene.camera
    view = None if cam is None else [list(cam.eye), list(cam.at), list(cam.up), cam.angle, cam.hither,
                                     cam.width, cam.height]
    canon = json.dumps([scene.content_hash(), view], separators=(",", ":"), default=float)
    return hashlib.sha256(b"adagrid-upload-v1" + canon.encode()).hexdigest()


def scene_meta(scene, filename: str) -> dict:
    """The ScenePublic fields of a parsed scene (JSON-ready)."""
    from dataclasses import asdict

    camera = None if scene.camera is None else camera_public(asdict(scene.camera))
    return {
        "scene_id": upload_id(scene),
        "content_hash": scene.content_hash(),
        "filename": filename,
        "n_prims": scene.n_prims,
        "n_triangles": scene.n_triangles,
        "n_spheres": scene.n_spheres,
        "n_cones": scene.n_cones,
        "sources": scene.source_counts(),
        "bounds": [float(v) for v in scene.bounds()],
        "camera": camera,
    }
