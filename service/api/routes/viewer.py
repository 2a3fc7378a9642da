"""The viewer: a static page at ``/`` and its assets under ``/static/``
(service/static, shipped as package data; no build step, nothing fetched
from elsewhere).  The page talks to the public API only."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse

router = APIRouter(include_in_schema=False)

STATIC = Path(__file__).resolve().parents[2] / "static"
#: the files served, and their media types: nothing else under STATIC is
ASSETS = {"viewer.js": "text/javascript", "viewer.css": "text/css", "index.html": "text/html"}
#: the page is small and changes with the package: revalidate rather than cache stale JavaScript
_HEADERS = {"Cache-Control": "no-cache"}


@router.get("/")
def index() -> FileResponse:
    return FileResponse(STATIC / "index.html", media_type="text/html", headers=_HEADERS)


@router.get("/static/{name}")
def asset(name: str) -> FileResponse:
    if name not in ASSETS:
        raise HTTPException(404, f"no asset {name}: the viewer's are {', '.join(sorted(ASSETS))}")
    return FileResponse(STATIC / name, media_type=ASSETS[name], headers=_HEADERS)
