"""``GET /v1/renders/{id}/accel``: the boxes of the accel a render
used (core.accel.boxes over the cached accel), owner-checked, 409 once
the accel is no longer cached or has been built again for another
tenant; embedded, and in Redis mode with a real worker."""

from __future__ import annotations

import uuid

import numpy as np
import pytest
from fastapi.testclient import TestClient

from core.accel.boxes import accel_boxes
from core.accel.serialize import accel_from_bytes
from core.accel.factory import accel_params
from service.cache import accel_key
from service.main import create_app
from service.settings import Settings
from tests.service.conftest import OTHER_SCENE, SCENE, make_client, wait_done
from tests.worker.conftest import REDIS_URL, RUN_PREFIX, RUN_TAG, Workers, _redis_or_skip, drop_keys

K1, K2 = {"X-API-Key": "key-1"}, {"X-API-Key": "key-2"}
#: a scene of its own, so no other test's accel is in the way
FLAKE = SCENE.replace(b"s 1.2 0.5 0.5 0.5", b"s 1.2 0.5 0.5 0.47")


def render(c, data=SCENE, headers=None, body=None) -> dict:
    up = c.post("/v1/scenes?filename=scene.nff", content=data, headers=headers)
    assert up.status_code in (200, 201), up.text
    resp = c.post(f"/v1/scenes/{up.json()['scene_id']}/renders", json=body or {}, headers=headers)
    assert resp.status_code == 202, resp.text
    done = wait_done(c, resp.json()["render_id"], headers=headers)
    assert done["status"] == "done", done
    return dict(done, content_hash=up.json()["content_hash"])


def cached(c, r: dict):
    key = accel_key(r["content_hash"], r["accel"]["kind"], r["accel"]["params"])
    return c.app.state.executor.cache.get(key)


@pytest.mark.parametrize("kind", ["adaptive", "regular", "bvh"])
def test_the_boxes_are_those_of_the_accel_the_render_used(kind):
    with make_client() as c:
        r = render(c, body={"accel": {"kind": kind}, "camera": {"from": [1, -5, 3], "width": 24, "height": 20}})
        resp = c.get(f"/v1/renders/{r['render_id']}/accel")
        assert resp.status_code == 200, resp.text
        s = resp.json()
        b = accel_boxes(cached(c, r).arrays)
    assert s["kind"] == kind and s["params"] == r["accel"]["params"] and s["camera"] == r["camera"]
    assert s["box"] == b.box.tolist() and s["index"] == b.index.tolist() and s["depth"] == b.depth.tolist()
    assert s["level"] == b.level.tolist() and s["res"] == b.res.tolist() and s["total"] == b.total
    assert len(s["box"]) >= 1 and s["truncated"] is False and s["stats"]["build_s"] > 0
    assert s["counts"]["grids" if kind != "bvh" else "nodes"] >= 1


def test_max_boxes_bounds_the_answer_and_says_so():
    with make_client() as c:
        r = render(c, body={"accel": {"kind": "bvh", "params": {"leaf_size": 1}}})
        full = c.get(f"/v1/renders/{r['render_id']}/accel").json()
        few = c.get(f"/v1/renders/{r['render_id']}/accel?max_boxes=2").json()
        bad = c.get(f"/v1/renders/{r['render_id']}/accel?max_boxes=-1")
    assert full["total"] > 2 and not full["truncated"]
    assert few["truncated"] and few["total"] == full["total"] and few["box"] == full["box"][:2]
    assert bad.status_code == 422 and bad.json()["detail"][0]["field"] == "query.max_boxes"


def test_missing_renders_are_404_and_an_accel_no_longer_cached_is_409():
    with make_client(accel_cache_bytes=1) as c:  # the newest accel alone stays
        assert c.get(f"/v1/renders/{uuid.uuid4().hex}/accel").status_code == 404
        first = render(c, SCENE)
        assert c.get(f"/v1/renders/{first['render_id']}/accel").status_code == 200
        render(c, OTHER_SCENE)
        resp = c.get(f"/v1/renders/{first['render_id']}/accel")
    assert resp.status_code == 409 and resp.json()["error"] == "conflict"
    assert "render the scene again" in resp.json()["detail"]


def test_a_tenant_sees_only_accels_its_own_renders_had():
    with make_client(api_keys=["key-1", "key-2"], accel_cache_bytes=1) as c:
        mine = render(c, FLAKE, K1)
        assert c.get(f"/v1/renders/{mine['render_id']}/accel", headers=K2).status_code == 404
        assert c.get(f"/v1/renders/{mine['render_id']}/accel").status_code == 401
        render(c, OTHER_SCENE, K2)  # drops FLAKE's accel
        theirs = render(c, FLAKE, K2)  # built again, for key-2
        assert theirs["cache_hit"] is False
        # Equal accel under the same key, but key-1's render must not learn that key-2 built it again.
        resp = c.get(f"/v1/renders/{mine['render_id']}/accel", headers=K1)
        assert resp.status_code == 409, resp.text
        assert c.get(f"/v1/renders/{theirs['render_id']}/accel", headers=K2).status_code == 200
        again = render(c, FLAKE, K1)  # key-1 has it now too
        assert c.get(f"/v1/renders/{again['render_id']}/accel", headers=K1).status_code == 200


def test_a_render_still_queued_or_building_is_409_saying_so():
    with make_client() as c:
        done = render(c, SCENE.replace(b"0.6 0.6", b"0.6 0.61"), body={"accel": {"kind": "bvh"}})
        state = c.app.state.store.render_state(None, done["render_id"])
        for status in ("queued", "building"):  # a render of an accel not in the cache yet
            rid = uuid.uuid4().hex
            c.app.state.store.create_render(rid, dict(state, status=status, accel={"kind": "regular", "params": {}}))
            resp = c.get(f"/v1/renders/{rid}/accel")
            assert resp.status_code == 409 and f"is {status}: its accel is not built yet" in resp.json()["detail"]


# -- Redis mode --------------------------------------------------------------------------------
PREFIX = f"{RUN_PREFIX}viewer:"


@pytest.fixture(scope="module")
def redis_client():
    redis = _redis_or_skip()
    w = Workers(redis, f"test-{RUN_TAG}-viewer")
    w.start("viewer")
    try:
        w.wait_ready(["viewer"])
        settings = Settings(redis_url=REDIS_URL, queue=w.queue, key_prefix=PREFIX, api_keys=["key-1", "key-2"])
        with TestClient(create_app(settings), raise_server_exceptions=False) as c:
            yield c, redis
    finally:
        w.stop_all()
        drop_keys(redis, f"{PREFIX}*")


def test_redis_mode_serves_the_accel_the_workers_stored(redis_client):
    c, redis = redis_client
    data = SCENE.replace(b"s 0 0 0.6 0.6", b"s 0 0 0.6 0.59")
    r = render(c, data, K1, {"accel": {"kind": "regular"}, "tile_size": 16})
    resp = c.get(f"/v1/renders/{r['render_id']}/accel", headers=K1)
    assert resp.status_code == 200, resp.text
    keys = c.app.state.store.accel_keys(accel_key(r["content_hash"], "regular", accel_params("regular")))
    stored = accel_from_bytes(redis.get(keys["accel"]))
    b = accel_boxes(stored.arrays)
    assert resp.json()["box"] == b.box.tolist() and resp.json()["res"] == b.res.tolist()
    assert np.array(resp.json()["box"]).shape == (b.total, 6)
    assert c.get(f"/v1/renders/{r['render_id']}/accel", headers=K2).status_code == 404
    # Lost from Redis (expired, evicted): render again.
    redis.delete(keys["accel"])
    gone = c.get(f"/v1/renders/{r['render_id']}/accel", headers=K1)
    assert gone.status_code == 409 and "no longer cached" in gone.json()["detail"]
