"""The Redis-mode executor without workers: what it enqueues, and the
watchdog's decisions on leases, lost jobs and units lost too often (real
Redis, database 13; no worker runs, so the tests drive every step)."""

from __future__ import annotations

import json
import time
import uuid
import zlib

import pytest
from fastapi.testclient import TestClient

from service.main import create_app
from service.settings import Settings
from tests.service.conftest import SCENE
from tests.worker.conftest import REDIS_URL, RUN_PREFIX, RUN_TAG, _redis_or_skip, drop_keys

PREFIX = f"{RUN_PREFIX}wd:"


@pytest.fixture
def setup():
    redis = _redis_or_skip()
    settings = Settings(redis_url=REDIS_URL, queue=f"wd-{RUN_TAG}-{uuid.uuid4().hex[:6]}", key_prefix=PREFIX,
                        lease_s=1.0, watchdog_interval_s=0.05, max_attempts=2, slots_per_render=3)
    app = create_app(settings)  # no lifespan: the watchdog thread is not started, scan() is called by hand
    client = TestClient(app, raise_server_exceptions=False)
    sid = client.post("/v1/scenes?filename=s.nff", content=SCENE).json()["scene_id"]
    resp = client.post(f"/v1/scenes/{sid}/renders", json={"accel": {"kind": "regular"}, "tile_size": 8})
    assert resp.status_code == 202, resp.text
    rid = resp.json()["render_id"]
    keys = json.loads(redis.get(f"{PREFIX}render:{rid}:spec"))["keys"]
    yield redis, app.state.executor, client, rid, keys
    drop_keys(redis, f"{PREFIX}*", f"rq:*{settings.queue}*")


def _slots(executor, rid) -> int:
    return sum(1 for j in executor.queue.get_job_ids() if j.startswith(f"{rid}-slot-"))


def _todo(redis, keys) -> list[int]:
    return [int(i) for i in redis.lrange(keys["todo"], 0, -1)]


def test_submit_queues_every_tile_once_and_a_few_slot_jobs_with_json_args(setup):
    redis, ex, client, rid, keys = setup
    total = client.get(f"/v1/renders/{rid}").json()["tiles_total"]  # 40 x 30 in 8-pixel tiles: 20
    assert total == 20 and _todo(redis, keys) == list(range(20))
    ids = ex.queue.get_job_ids()
    assert len(ids) == 3 == _slots(ex, rid)
    job = ex.queue.fetch_job(ids[0])
    assert job.func_name == "worker.tasks.trace_tiles" and job.args == [keys["spec"]]
    # The payload in Redis is JSON, never pickle.
    raw = redis.hget(f"rq:job:{ids[0]}", "data")
    assert json.loads(zlib.decompress(raw))[0] == "worker.tasks.trace_tiles"
    spec = json.loads(redis.get(keys["spec"]))
    assert spec["tiles"] == total and spec["keys"]["state"] == f"{PREFIX}render:{rid}"


def test_expired_lease_puts_the_tile_back_first_and_live_leases_are_left_alone(setup):
    redis, ex, _, rid, keys = setup
    redis.delete(keys["todo"])  # as if workers claimed every tile
    redis.sadd(keys["running"], "5", "6")
    redis.set(f"{keys['lease']}6", "alive-worker", px=10_000)  # 5 has no lease: its worker died
    assert ex.scan() == 1
    assert _todo(redis, keys) == [5] and _slots(ex, rid) == 4
    assert redis.hget(keys["attempts"], "5") == b"1"
    assert redis.smembers(keys["running"]) == {b"6"}


def test_stalled_render_gets_jobs_for_whatever_has_none(setup):
    redis, ex, _, rid, keys = setup
    redis.delete(ex.queue.key)  # the slots were dequeued by workers that died before they started
    redis.lrem(keys["todo"], 0, 3)  # and tile 3 is in none of todo, running, done
    redis.sadd(keys["done"], 4)
    redis.lrem(keys["todo"], 0, 4)
    assert ex.scan() == 0  # not stalled yet: progress is recent
    time.sleep(0.06)  # the scan lock expires
    assert ex.scan(now=time.time() + 5) == 2  # tile 3 back in todo, one slot
    assert sorted(_todo(redis, keys)) == sorted(set(range(20)) - {4}) and _slots(ex, rid) == 1
    assert redis.hget(keys["attempts"], "3") == b"1"

    # Every tile done but no stitch queued: the stitch is enqueued.
    redis.delete(keys["todo"], ex.queue.key)
    redis.sadd(keys["done"], *range(20))
    time.sleep(0.06)
    assert ex.scan(now=time.time() + 10) == 1
    assert [j.split("-")[1] for j in ex.queue.get_job_ids()] == ["stitch"]


def test_a_tile_lost_too_often_fails_the_render_with_the_reason(setup):
    redis, ex, client, rid, keys = setup
    for _ in range(3):  # max_attempts = 2
        redis.sadd(keys["running"], "7")
        ex.scan(now=time.time())
        time.sleep(0.06)  # the scan lock expires
    body = client.get(f"/v1/renders/{rid}").json()
    assert body["status"] == "failed"
    assert "tile 7 was lost 3 times" in body["error"] and "memory" in body["error"]
    assert not redis.sismember(keys["active"], rid)


def test_health_reports_unreachable_redis_without_failing():
    client = TestClient(create_app(Settings(redis_url="redis://127.0.0.1:1/0")), raise_server_exceptions=False)
    resp = client.get("/v1/health")
    body = resp.json()
    assert resp.status_code == 503  # not ready: nothing can render
    assert body["status"] == "degraded" and body["redis"]["reachable"] is False
    assert body["workers"]["reachable"] is False
    assert client.get("/v1/live").json() == {"status": "alive"}  # the process itself is up
    resp = client.post("/v1/scenes?filename=s.nff", content=SCENE)
    assert resp.status_code == 503 and resp.json()["error"] == "unavailable"


def test_health_is_503_while_no_worker_can_render(setup):
    """Redis answers but no worker serves the queue: the service cannot finish
    a render, so readiness says so (503) while liveness stays 200."""
    redis, executor, client, rid, keys = setup
    resp = client.get("/v1/health")
    assert resp.status_code == 503, resp.text
    body = resp.json()
    assert body["status"] == "degraded" and body["redis"]["reachable"] and body["workers"]["count"] == 0
    assert client.get("/v1/live").status_code == 200


def test_a_live_render_keeps_its_keys_past_the_result_ttl(setup):
    """A render that outlives result_ttl_s must not vanish mid-trace: the
    watchdog restarts its keys' time to live once half of it is gone."""
    redis, executor, client, rid, keys = setup
    ttl = executor.store.ttl
    redis.hset(f"{keys['tile']}0", "rect", "0,0,8,8")
    for name in ("state", "spec", "todo"):
        redis.expire(keys[name], 2)
    redis.expire(f"{keys['tile']}0", 2)
    executor.scan()
    for key in (keys["state"], keys["spec"], keys["todo"], f"{keys['tile']}0"):
        assert redis.ttl(key) > ttl // 2, key
    assert client.get(f"/v1/renders/{rid}").status_code == 200


def test_a_render_without_any_live_worker_fails_after_the_bound_saying_why(setup):
    """No worker serves the queue: the render waits (health says 503) until
    no_worker_timeout_s has passed with none, then fails with the fix."""
    redis, ex, client, rid, keys = setup
    bound = ex.settings.no_worker_timeout_s
    t0 = time.time()
    ex.scan(now=t0)
    time.sleep(0.06)  # the scan lock expires
    ex.scan(now=t0 + bound / 2)
    assert client.get(f"/v1/renders/{rid}").json()["status"] == "queued"
    time.sleep(0.06)
    ex.scan(now=t0 + bound + 1)
    body = client.get(f"/v1/renders/{rid}").json()
    assert body["status"] == "failed", body
    assert "no worker has been alive" in body["error"] and "adagrid worker" in body["error"]
    assert not redis.sismember(keys["active"], rid)


def test_a_render_redis_lost_reads_as_failed_not_missing(setup):
    """Redis restarted without persistence (here: the render's keys deleted):
    the API that accepted the render reports it failed, with the reason, to
    its owner only; a render id it never accepted stays a 404."""
    redis, ex, client, rid, keys = setup
    redis.delete(keys["state"], keys["spec"], keys["todo"])
    body = client.get(f"/v1/renders/{rid}").json()
    assert body["status"] == "failed" and "Redis lost this render" in body["error"], body
    assert client.get(f"/v1/renders/{rid}/image.png").status_code == 404
    assert client.delete(f"/v1/renders/{rid}").status_code == 409  # nothing left to cancel
    assert client.get(f"/v1/renders/{uuid.uuid4().hex}").status_code == 404
    # Another tenant never learns of it.
    assert ex.store.render_state("someone-else", rid) is None
