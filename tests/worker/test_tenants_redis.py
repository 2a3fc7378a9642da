"""Tenants share built accels but learn nothing of each other's use of
the cache (issue 16, item 5), in Redis mode with real ``adagrid worker``
processes: the accel's owners and build seconds live beside it
(``struct:{key}:owners``, ``struct:{key}:build_s``), and ``cache_hit`` is
true only for an owner that has had the accel before."""

from __future__ import annotations

import threading

import pytest
from fastapi.testclient import TestClient

from core.accel.factory import accel_params
from core.scene.io import load_scene_bytes
from service.api.deps import get_owner
from service.cache import accel_key
from service.main import create_app
from service.settings import Settings
from tests.service.conftest import SCENE, render, upload, wait_done
from tests.worker.conftest import REDIS_URL, RUN_PREFIX

K1, K2 = {"X-API-Key": "key-1"}, {"X-API-Key": "key-2"}
PREFIX = f"{RUN_PREFIX}tenants:"
BODY = {"accel": {"kind": "regular"}, "tile_size": 16}


@pytest.fixture(scope="module")
def client(workers):
    settings = Settings(redis_url=REDIS_URL, queue=workers.queue, key_prefix=PREFIX, api_keys=["key-1", "key-2"],
                        lease_s=1.5, watchdog_interval_s=0.25, worker_fresh_s=2.0)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        yield c






def _keys(c, data: bytes) -> dict:
    content_hash = load_scene_bytes(data, "scene.nff").content_hash()
    return c.app.state.store.accel_keys(accel_key(content_hash, "regular", accel_params("regular")))


def _owner(headers) -> str:
    return get_owner(Settings(api_keys=["key-1", "key-2"]), headers["X-API-Key"])


def test_a_second_tenant_is_told_of_its_own_first_build_not_of_the_first_tenants(client, redis_db):
    data = SCENE.replace(b"s 0 0 0.6 0.6", b"s 0 0 0.6 0.58")  # a scene no other test builds
    keys = _keys(client, data)
    sid = upload(client, data, K1)
    first = render(client, sid, BODY, K1)
    assert first["cache_hit"] is False and first["timings"]["build_s"] > 0
    stored, ttl_ms = redis_db.get(keys["accel"]), redis_db.pttl(keys["accel"])
    assert stored is not None and float(redis_db.get(keys["accel_build_s"])) == first["timings"]["build_s"]
    assert redis_db.smembers(keys["accel_owners"]) == {_owner(K1).encode()}
    assert 0 < redis_db.pttl(keys["accel_owners"]) <= ttl_ms  # it goes with the accel

    assert upload(client, data, K2) == sid  # the same bytes: the same upload id, shared accel
    k2_first = render(client, sid, BODY, K2)
    # Served from k1's build, but told as k2's own build ...
    assert k2_first["cache_hit"] is False
    assert k2_first["timings"]["build_s"] == first["timings"]["build_s"]
    # ... and not rebuilt: the same bytes, a time to live still running down, both owners
    # kept (a build restarts the owners with its own).
    assert redis_db.get(keys["accel"]) == stored and redis_db.pttl(keys["accel"]) < ttl_ms
    assert redis_db.smembers(keys["accel_owners"]) == {_owner(K1).encode(), _owner(K2).encode()}
    k2_second = render(client, sid, BODY, K2)
    assert k2_second["cache_hit"] is True and k2_second["timings"]["build_s"] == 0

    # k1 is unaffected: its first render still reads as the build, its next as a hit.
    again = client.get(f"/v1/renders/{first['render_id']}", headers=K1).json()
    assert again["cache_hit"] is False and again["timings"]["build_s"] == first["timings"]["build_s"]
    k1_second = render(client, sid, BODY, K1)
    assert k1_second["cache_hit"] is True and k1_second["timings"]["build_s"] == 0
    assert redis_db.get(keys["accel"]) == stored


def test_concurrent_first_renders_look_the_same_whoever_built_the_accel(client, redis_db):
    """Three renders at once of an accel new to the tenant, each on both
    workers: one build and two hits, whether the tenant builds it or another
    tenant already had."""
    def three_at_once(sid, headers) -> list[dict]:
        ids, barrier = [], threading.Barrier(3)

        def post():
            barrier.wait()
            ids.append(client.post(f"/v1/scenes/{sid}/renders", json=BODY, headers=headers).json()["render_id"])

        threads = [threading.Thread(target=post) for _ in range(3)]
        [t.start() for t in threads]
        [t.join() for t in threads]
        return sorted((wait_done(client, rid, headers=headers) for rid in ids), key=lambda b: b["cache_hit"])

    data = SCENE.replace(b"s 0 0 0.6 0.6", b"s 0 0 0.6 0.57")
    keys = _keys(client, data)
    sid = upload(client, data, K1)
    alone = three_at_once(sid, K1)  # k1 builds it
    stored = redis_db.get(keys["accel"])
    assert upload(client, data, K2) == sid
    after = three_at_once(sid, K2)  # k2 finds it built
    for bodies in (alone, after):
        assert [b["status"] for b in bodies] == ["done"] * 3, bodies
        assert [b["cache_hit"] for b in bodies] == [False, True, True], bodies
        assert bodies[0]["timings"]["build_s"] > 0 and [b["timings"]["build_s"] for b in bodies[1:]] == [0, 0]
    assert after[0]["timings"]["build_s"] == alone[0]["timings"]["build_s"]
    assert redis_db.get(keys["accel"]) == stored
    assert redis_db.smembers(keys["accel_owners"]) == {_owner(K1).encode(), _owner(K2).encode()}


def test_a_build_restarts_the_owners_and_an_expired_render_gets_no_state(redis_db):
    from worker.accels import record_owner

    base = f"{PREFIX}unit:struct"
    keys = {"accel": base, "accel_owners": f"{base}:owners", "accel_build_s": f"{base}:build_s",
            "state": f"{PREFIX}unit:render"}
    spec = {"keys": keys, "accel_ttl_s": 60}
    redis_db.hset(keys["state"], "owner", "k1")
    redis_db.sadd(keys["accel_owners"], "k0")  # had the accel before it was built again
    pipe = redis_db.pipeline(transaction=True)
    pipe.set(keys["accel"], b"bytes", ex=60)
    record_owner(redis_db, spec, 1.25, client=pipe)
    pipe.execute()
    assert redis_db.smembers(keys["accel_owners"]) == {b"k1"} and redis_db.get(keys["accel_build_s"]) == b"1.25"
    assert redis_db.hmget(keys["state"], "cache_hit", "build_s", "owner_new") == [b"0", b"1.25", None]

    other = f"{PREFIX}unit:render2"
    redis_db.hset(other, "owner", "k2")
    assert record_owner(redis_db, dict(spec, keys=dict(keys, state=other))) == 1  # new to k2: told as its build
    assert redis_db.hmget(other, "cache_hit", "owner_new", "accel_build_s") == [b"1", b"1", b"1.25"]
    assert record_owner(redis_db, dict(spec, keys=dict(keys, state=other))) == 0

    gone = f"{PREFIX}unit:expired"
    assert record_owner(redis_db, dict(spec, keys=dict(keys, state=gone))) == 0
    assert not redis_db.exists(gone)  # no state hash without a time to live is made
