"""GET /metrics in Redis mode, with real ``adagrid worker`` processes: the
workers add their tiles, rays, builds and cache hits to the one hash
``keys["metrics"]`` (whose name and bucket bounds travel in the job spec),
the API process reads it at scrape time, and the same names as in embedded
mode move by exactly what a render did.  Cancels and watchdog failures are
counted by the service, once; a worker's failure by the worker, once."""

from __future__ import annotations

import json
import uuid

import pytest
from fastapi.testclient import TestClient
from rq import Queue

from service.main import create_app
from service.metrics import TILE_BUCKETS, spec_block
from service.settings import Settings
from tests.service.conftest import SCENE, render, upload, wait_done
from tests.service.test_metrics import check_first_render, delta, expected, scrape, value, without_seconds
from tests.worker.conftest import REDIS_URL, RUN_PREFIX, RUN_TAG, wait_for
from worker.tasks import _fail

PREFIX = f"{RUN_PREFIX}metrics:"
BODY = {"accel": {"kind": "regular"}, "tile_size": 8}


def _app(**overrides) -> TestClient:
    settings = Settings(**{"redis_url": REDIS_URL, "key_prefix": PREFIX, "watchdog_interval_s": 0.25,
                           "worker_fresh_s": 2.0, **overrides})
    return TestClient(create_app(settings), raise_server_exceptions=False)


@pytest.fixture(scope="module")
def client(workers):
    with _app(queue=workers.queue) as c:
        yield c


@pytest.fixture
def idle(redis_db):
    """An app of its own (prefix, metrics hash) on a queue no worker serves:
    its renders wait, queued, until the test cancels them or the watchdog fails them."""
    def make(**overrides):
        name = f"test-{RUN_TAG}-idle-{uuid.uuid4().hex[:8]}"
        queues.append(Queue(name, connection=redis_db))
        c = _app(queue=name, key_prefix=f"{PREFIX}{name}:", **overrides)
        c.__enter__()
        clients.append(c)
        return c

    queues, clients = [], []
    yield make
    for c in clients:
        c.__exit__(None, None, None)
    for q in queues:
        q.empty()  # the jobs no worker took, and their records (their ids carry no run tag)






def test_a_render_then_a_second_view_move_the_counters_by_exact_amounts(client, redis_db):
    sid = upload(client, SCENE.replace(b"s 0 0 0.6 0.6", b"s 0 0 0.6 0.57"))  # a scene no other test builds
    m0 = scrape(client)
    assert value(m0, "adagrid_workers_live") == 2  # the fresh workers, as /v1/health counts them
    assert value(m0, "adagrid_workers_live") == client.get("/v1/health").json()["workers"]["count"]

    first = render(client, sid, BODY)
    assert first["cache_hit"] is False
    m1 = scrape(client)
    check_first_render(m0, m1, first)
    # The hash the workers wrote is the one the spec named.
    store = client.app.state.store
    spec = json.loads(redis_db.get(store.render_keys(first["render_id"])["spec"]))
    assert spec["keys"]["metrics"] == store.metrics_key() == f"{PREFIX}metrics" and spec["metrics"] == spec_block()
    assert float(redis_db.hget(store.metrics_key(), "tiles")) == value(m1, "adagrid_tiles_traced_total")

    # Another view of the same accel, from whichever worker: no build, one cache hit.
    second = render(client, sid, dict(BODY, camera={"width": 24, "height": 16}))
    assert second["cache_hit"] is True
    m2 = scrape(client)
    assert without_seconds(delta(m2, m1)) == expected({"submitted": 1, "done": 1}, tiles=second["tiles_total"],
                                                      rays=second["stats"]["rays"]["total"], cache={"hit": 1})
    assert value(m2, "adagrid_queue_depth") == 0


def test_a_cancelled_render_counts_once_and_its_tiles_leave_the_queue_depth(idle):
    c = idle()
    sid = upload(c)
    m0 = scrape(c)
    assert value(m0, "adagrid_workers_live") == 0
    resp = c.post(f"/v1/scenes/{sid}/renders", json=BODY)
    rid, tiles = resp.json()["render_id"], resp.json()["tiles_total"]
    assert value(scrape(c), "adagrid_queue_depth") == tiles  # all in todo: no worker serves the queue
    assert c.delete(f"/v1/renders/{rid}").status_code == 200
    assert c.delete(f"/v1/renders/{rid}").status_code == 409  # nothing more to count
    m1 = scrape(c)
    assert without_seconds(delta(m1, m0)) == expected({"submitted": 1, "cancelled": 1})
    assert value(m1, "adagrid_queue_depth") == 0


def test_a_render_the_watchdog_fails_counts_once(idle):
    c = idle(no_worker_timeout_s=0.5)
    sid = upload(c)
    m0 = scrape(c)
    resp = c.post(f"/v1/scenes/{sid}/renders", json=BODY)
    body = wait_done(c, resp.json()["render_id"], timeout=60)
    assert body["status"] == "failed" and "no worker" in body["error"]
    assert wait_for(lambda: value(scrape(c), "adagrid_queue_depth") == 0, 30.0)  # the render left the active set
    assert without_seconds(delta(scrape(c), m0)) == expected({"submitted": 1, "failed": 1})


def test_a_worker_counts_a_failure_only_when_it_made_the_render_fail(redis_db):
    keys = {"state": f"{PREFIX}fail:render", "active": f"{PREFIX}fail:active", "metrics": f"{PREFIX}fail:metrics"}
    redis_db.hset(keys["state"], mapping={"status": "tracing"})
    spec = {"render_id": "r", "keys": keys, "metrics": spec_block()}
    _fail(redis_db, spec, "the first failure")
    _fail(redis_db, spec, "the second: the render is failed already")
    assert redis_db.hget(keys["state"], "error") == b"the first failure"
    assert redis_db.hgetall(keys["metrics"]) == {b"renders:failed": b"1"}
    # A spec without a metrics block (an older service) counts nothing.
    redis_db.hset(keys["state"], "status", "tracing")
    _fail(redis_db, {"render_id": "r", "keys": keys}, "uncounted")
    assert redis_db.hgetall(keys["metrics"]) == {b"renders:failed": b"1"}


def test_a_batch_adds_its_tiles_rays_and_buckets_in_its_one_script_call(redis_db):
    import numpy as np

    from service.store import RedisStore
    from worker.tasks import BATCH_LUA, STATE, _batch

    keys = RedisStore(redis_db, f"{PREFIX}batch:", 60).render_keys("r")
    redis_db.hset(keys["state"], mapping={"status": "tracing", "tiles_total": 3})
    spec = {"keys": keys, "lease_s": 5.0, "result_ttl_s": 60, "tiles": 3, "metrics": spec_block()}
    script = redis_db.register_script(BATCH_LUA)
    rgb = np.zeros((1, 1, 3), np.float32)
    results = [(i, (i, 0, i + 1, 1), rgb, {"rays": {"total": 10 * (i + 1)}}, s)
               for i, s in enumerate((0.0002, 0.003, 0.003))]
    assert _batch(script, spec, "w", results, 0, True)[:3] == (3, "tracing", True)
    fields = {k.decode(): float(v) for k, v in redis_db.hgetall(keys["metrics"]).items()}
    small, mid = TILE_BUCKETS.index(0.0005), TILE_BUCKETS.index(0.005)  # the first bounds >= 0.0002 and 0.003
    assert fields == {"tiles": 3, "rays": 60, "tile_s:sum": pytest.approx(0.0062),
                      f"tile_s:{small}": 1, f"tile_s:{mid}": 2}
    # A batch that stores nothing counts nothing, and neither does a spec without the block.
    _batch(script, spec, "w", [], 1, True)
    _batch(script, {k: v for k, v in spec.items() if k != "metrics"}, "w", results[:1], 0, True)
    assert float(redis_db.hget(keys["metrics"], "tiles")) == 3
    STATE.leases.release_prefix(keys["lease"])
