"""The embedded executor: an accel build that every waiting render has
cancelled stops and caches nothing; one that another render still waits for
goes on and serves it (issue 16, item 10)."""

from __future__ import annotations


import pytest

from core.accel.factory import resolve_params
from service.cache import accel_key
from tests.service.conftest import SCENE, SLOW_BUILD, make_client, slow_build_nff, wait_done
from tests.worker.conftest import wait_for



@pytest.fixture(scope="module")
def slow_scene() -> bytes:
    return slow_build_nff()


@pytest.fixture
def client():
    with make_client(threads=1) as c:
        yield c


def _status(client, rid):
    return client.get(f"/v1/renders/{rid}").json()["status"]


def _two_slow_renders(client, slow_scene):
    """Two renders of one accel (two views): the first builds it, the
    second waits.  Returns (render ids, the accel's cache key)."""
    scene = client.post("/v1/scenes?filename=teapot.nff", content=slow_scene).json()
    sid = scene["scene_id"]
    key = accel_key(scene["content_hash"], SLOW_BUILD["kind"], resolve_params(SLOW_BUILD["kind"], SLOW_BUILD["params"]))
    rids = []
    for width in (24, 32):
        resp = client.post(f"/v1/scenes/{sid}/renders", json={"camera": {"width": width, "height": 24}, "accel": SLOW_BUILD})
        assert resp.status_code == 202, resp.text
        rids.append(resp.json()["render_id"])
    assert wait_for(lambda: all(_status(client, r) == "building" for r in rids), 120.0), [_status(client, r) for r in rids]
    return rids, key


def test_a_build_every_render_cancelled_stops_and_caches_nothing(client, slow_scene):
    executor = client.app.state.executor
    rids, key = _two_slow_renders(client, slow_scene)
    assert client.app.state.executor.cache.busy(key) >= 1
    for rid in rids:
        assert client.delete(f"/v1/renders/{rid}").status_code in (200, 202)
    assert wait_for(lambda: executor.cache.busy(key) == 0, 120.0)
    assert executor.cache.get(key) is None and executor.cache.builds == 0
    assert [_status(client, r) for r in rids] == ["cancelled", "cancelled"]
    # Both render threads are free again: a new render runs.
    sid = client.post("/v1/scenes?filename=s.nff", content=SCENE).json()["scene_id"]
    resp = client.post(f"/v1/scenes/{sid}/renders", json={"accel": {"kind": "regular"}})
    assert wait_done(client, resp.json()["render_id"])["status"] == "done"


def test_a_build_another_render_waits_for_goes_on(client, slow_scene):
    executor = client.app.state.executor
    (first, second), key = _two_slow_renders(client, slow_scene)
    assert client.delete(f"/v1/renders/{first}").status_code in (200, 202)
    body = wait_done(client, second, timeout=300.0)
    assert body["status"] == "done", body
    assert _status(client, first) == "cancelled"
    assert executor.cache.builds == 1 and executor.cache.get(key) is not None
