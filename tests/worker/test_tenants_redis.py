"""Tenants share built structures but learn nothing of each other's use of
the cache (issue 16, item 5), in Redis mode with real ``adagrid worker``
processes: the structure's owners and build seconds live beside it
(``struct:{key}:owners``, ``struct:{key}:build_s``), and ``cache_hit`` is
true only for an owner that has had the structure before."""

from __future__ import annotations

import threading

import pytest
from fastapi.testclient import TestClient

from core.accel.structure import accel_params
from core.scene.io import load_scene_bytes
from service.api.deps import get_owner
from service.cache import structure_key
from service.main import create_app
from service.settings import Settings
from tests.service.conftest import SCENE, wait_done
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


def _upload(c, headers, data) -> str:
    resp = c.post("/v1/scenes?filename=scene.nff", content=data, headers=headers)
    assert resp.status_code in (200, 201), resp.text
    return resp.json()["scene_id"]


def _render(c, sid, headers) -> dict:
    resp = c.post(f"/v1/scenes/{sid}/renders", json=BODY, headers=headers)
    assert resp.status_code == 202, resp.text
    body = wait_done(c, resp.json()["render_id"], headers=headers)
    assert body["status"] == "done", body
    return body


def _keys(c, data: bytes) -> dict:
    content_hash = load_scene_bytes(data, "scene.nff").content_hash()
    return c.app.state.store.structure_keys(structure_key(content_hash, "regular", accel_params("regular")))


def _owner(headers) -> str:
    return get_owner(Settings(api_keys=["key-1", "key-2"]), headers["X-API-Key"])


def test_a_second_tenant_is_told_of_its_own_first_build_not_of_the_first_tenants(client, redis_db):
    data = SCENE.replace(b"s 0 0 0.6 0.6", b"s 0 0 0.6 0.58")  # a scene no other test builds
    keys = _keys(client, data)
    sid = _upload(client, K1, data)
    first = _render(client, sid, K1)
    assert first["cache_hit"] is False and first["timings"]["build_s"] > 0
    stored, ttl_ms = redis_db.get(keys["structure"]), redis_db.pttl(keys["structure"])
    assert stored is not None and float(redis_db.get(keys["structure_build_s"])) == first["timings"]["build_s"]
    assert redis_db.smembers(keys["structure_owners"]) == {_owner(K1).encode()}
    assert 0 < redis_db.pttl(keys["structure_owners"]) <= ttl_ms  # it goes with the structure

    assert _upload(client, K2, data) == sid  # the same bytes: the same upload id, shared structure
    k2_first = _render(client, sid, K2)
    # Served from k1's build, but told as k2's own build ...
    assert k2_first["cache_hit"] is False
    assert k2_first["timings"]["build_s"] == first["timings"]["build_s"]
    # ... and not rebuilt: the same bytes, a time to live still running down, both owners
    # kept (a build restarts the owners with its own).
    assert redis_db.get(keys["structure"]) == stored and redis_db.pttl(keys["structure"]) < ttl_ms
    assert redis_db.smembers(keys["structure_owners"]) == {_owner(K1).encode(), _owner(K2).encode()}
    k2_second = _render(client, sid, K2)
    assert k2_second["cache_hit"] is True and k2_second["timings"]["build_s"] == 0

    # k1 is unaffected: its first render still reads as the build, its next as a hit.
    again = client.get(f"/v1/renders/{first['render_id']}", headers=K1).json()
    assert again["cache_hit"] is False and again["timings"]["build_s"] == first["timings"]["build_s"]
    k1_second = _render(client, sid, K1)
    assert k1_second["cache_hit"] is True and k1_second["timings"]["build_s"] == 0
    assert redis_db.get(keys["structure"]) == stored


def test_concurrent_first_renders_look_the_same_whoever_built_the_structure(client, redis_db):
    """Three renders at once of a structure new to the tenant, each on both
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
    sid = _upload(client, K1, data)
    alone = three_at_once(sid, K1)  # k1 builds it
    stored = redis_db.get(keys["structure"])
    assert _upload(client, K2, data) == sid
    after = three_at_once(sid, K2)  # k2 finds it built
    for bodies in (alone, after):
        assert [b["status"] for b in bodies] == ["done"] * 3, bodies
        assert [b["cache_hit"] for b in bodies] == [False, True, True], bodies
        assert bodies[0]["timings"]["build_s"] > 0 and [b["timings"]["build_s"] for b in bodies[1:]] == [0, 0]
    assert after[0]["timings"]["build_s"] == alone[0]["timings"]["build_s"]
    assert redis_db.get(keys["structure"]) == stored
    assert redis_db.smembers(keys["structure_owners"]) == {_owner(K1).encode(), _owner(K2).encode()}


def test_a_build_restarts_the_owners_and_an_expired_render_gets_no_state(redis_db):
    from worker.structures import record_owner

    base = f"{PREFIX}unit:struct"
    keys = {"structure": base, "structure_owners": f"{base}:owners", "structure_build_s": f"{base}:build_s",
            "state": f"{PREFIX}unit:render"}
    spec = {"keys": keys, "structure_ttl_s": 60}
    redis_db.hset(keys["state"], "owner", "k1")
    redis_db.sadd(keys["structure_owners"], "k0")  # had the structure before it was built again
    pipe = redis_db.pipeline(transaction=True)
    pipe.set(keys["structure"], b"bytes", ex=60)
    record_owner(redis_db, spec, 1.25, client=pipe)
    pipe.execute()
    assert redis_db.smembers(keys["structure_owners"]) == {b"k1"} and redis_db.get(keys["structure_build_s"]) == b"1.25"
    assert redis_db.hmget(keys["state"], "cache_hit", "build_s", "owner_new") == [b"0", b"1.25", None]

    other = f"{PREFIX}unit:render2"
    redis_db.hset(other, "owner", "k2")
    assert record_owner(redis_db, dict(spec, keys=dict(keys, state=other))) == 1  # new to k2: told as its build
    assert redis_db.hmget(other, "cache_hit", "owner_new", "structure_build_s") == [b"1", b"1", b"1.25"]
    assert record_owner(redis_db, dict(spec, keys=dict(keys, state=other))) == 0

    gone = f"{PREFIX}unit:expired"
    assert record_owner(redis_db, dict(spec, keys=dict(keys, state=gone))) == 0
    assert not redis_db.exists(gone)  # no state hash without a time to live is made
