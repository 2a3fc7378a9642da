"""Fixtures for the service tests: a tiny NFF scene and an app on the embedded executor."""

from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient

from service.main import create_app
from service.settings import Settings

#: Two spheres (one a mirror), a ground polygon, a light, a 40 x 30 view.
SCENE = b"""\
v
from 0 -6 2
at 0 0 0.5
up 0 0 1
angle 40
hither 0.01
resolution 40 30
b 0.1 0.2 0.3
l 4 -4 6
f 1 0.2 0.2 0.7 0.3 20 0 1
s 0 0 0.6 0.6
f 0.8 0.8 0.8 0.3 0.7 50 0 1
s 1.2 0.5 0.5 0.5
f 0.3 0.8 0.3 0.9 0 1 0 1
p 4
-3 -3 0
3 -3 0
3 3 0
-3 3 0
"""

#: The same scene as an NFF with a different sphere, so its hash differs.
OTHER_SCENE = SCENE.replace(b"s 1.2 0.5 0.5 0.5", b"s -1.2 0.5 0.5 0.5")


def make_client(**overrides) -> TestClient:
    settings = Settings(**{"redis_url": None, "threads": 2, **overrides})
    return TestClient(create_app(settings), raise_server_exceptions=False)


@pytest.fixture
def client():
    with make_client() as c:
        yield c


def wait_done(client, render_id: str, headers=None, timeout: float = 120.0) -> dict:
    """Poll a render until it reaches a terminal status; its last status body."""
    return wait_finished(client, f"/v1/renders/{render_id}", headers, timeout)


def wait_finished(client, path: str, headers=None, timeout: float = 120.0) -> dict:
    """Poll ``path`` (a render or a batch) until its status is terminal; its last body."""
    deadline = time.monotonic() + timeout
    while True:
        body = client.get(path, headers=headers).json()
        if body["status"] in ("done", "failed", "cancelled"):
            return body
        if time.monotonic() > deadline:
            raise AssertionError(f"{path} still {body['status']} after {timeout} s: {body}")
        time.sleep(0.02)


def upload(client, data: bytes = SCENE, headers=None, filename: str = "scene.nff") -> str:
    """Upload ``data``; its scene id (the upload must be accepted)."""
    resp = client.post(f"/v1/scenes?filename={filename}", content=data, headers=headers)
    assert resp.status_code in (200, 201), resp.text
    return resp.json()["scene_id"]


def render(client, scene_id: str, body=None, headers=None, *, done: bool = True, timeout: float = 120.0) -> dict:
    """Request a render and wait for it; its last status body (``done``: which must say done)."""
    resp = client.post(f"/v1/scenes/{scene_id}/renders", json=body or {}, headers=headers)
    assert resp.status_code == 202, resp.text
    out = wait_done(client, resp.json()["render_id"], headers=headers, timeout=timeout)
    if done:
        assert out["status"] == "done", out
    return out


#: Adaptive grids with a subvoxel grid in every voxel, three levels deep, over
#: the 37k-triangle teapot of slow_build_nff: a build of several seconds (about
#: 5 s on one idle core), cut by the builder's checks into steps of under a
#: second (the build-cancel tests).
SLOW_BUILD = {"kind": "adaptive", "params": {"max_objects": 0, "max_levels": 3, "density": 8}}


def slow_build_nff() -> bytes:
    """The scene SLOW_BUILD takes seconds on: a generated teapot of 37k triangles."""
    import io

    from core.scene.generators import teapot
    from core.scene.nff import write_nff

    buf = io.StringIO()
    write_nff(teapot(24), buf)
    return buf.getvalue().encode()
