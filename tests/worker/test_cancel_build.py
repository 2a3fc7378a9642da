"""Cancel during an accel build, against real Redis and a real ``adagrid
worker``: the build stops (the accel is never stored, the build lock is
released), the render stays cancelled, and the worker is free for the next
render (issue 16, item 10)."""

from __future__ import annotations

import json
import uuid

import pytest
from fastapi.testclient import TestClient

from service.main import create_app
from service.settings import Settings
from tests.service.conftest import SCENE, SLOW_BUILD, slow_build_nff, wait_done
from tests.worker.conftest import REDIS_URL, RUN_PREFIX, RUN_TAG, Workers, wait_for
from worker.accels import render_gone
from worker.tasks import LIVE

PREFIX = f"{RUN_PREFIX}cb:"


@pytest.fixture(scope="module")
def slow_scene() -> bytes:
    return slow_build_nff()


@pytest.fixture(scope="module")
def worker(redis_db):
    # One worker: the next render can only finish once the cancelled build let it go.
    w = Workers(redis_db, f"test-{RUN_TAG}-{uuid.uuid4().hex[:8]}")
    w.start("cb1")
    try:
        w.wait_ready(["cb1"])
        yield w
    finally:
        w.stop_all()


@pytest.fixture(scope="module")
def client(worker):
    settings = Settings(redis_url=REDIS_URL, queue=worker.queue, key_prefix=PREFIX, lease_s=3.0,
                        watchdog_interval_s=0.5, max_upload_bytes=32 * 2**20, worker_fresh_s=5.0)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        yield c


def _spec(client, rid: str) -> dict:
    raw = client.app.state.store.redis.get(client.app.state.store.render_keys(rid)["spec"])
    return json.loads(raw)


def test_cancel_stops_a_running_build_and_frees_the_worker(client, redis_db, worker, slow_scene):
    resp = client.post("/v1/scenes?filename=teapot.nff", content=slow_scene)
    assert resp.status_code in (200, 201), resp.text
    sid = resp.json()["scene_id"]
    resp = client.post(f"/v1/scenes/{sid}/renders", json={"camera": {"width": 32, "height": 32}, "accel": SLOW_BUILD})
    assert resp.status_code == 202, resp.text
    rid = resp.json()["render_id"]
    keys = _spec(client, rid)["keys"]

    # The worker sets "building" just before it builds (after parsing the scene).
    assert wait_for(lambda: client.get(f"/v1/renders/{rid}").json()["status"] == "building", 120.0), \
        client.get(f"/v1/renders/{rid}").json()
    assert redis_db.exists(keys["accel_lock"]), "the worker should hold the build lock while it builds"
    resp = client.delete(f"/v1/renders/{rid}")
    assert resp.status_code in (200, 202), resp.text

    # The only worker renders the next render once the cancelled build has stopped.
    resp = client.post("/v1/scenes?filename=small.nff", content=SCENE)
    small = resp.json()["scene_id"]
    resp = client.post(f"/v1/scenes/{small}/renders", json={"accel": {"kind": "regular"}})
    assert resp.status_code == 202, resp.text
    nxt = wait_done(client, resp.json()["render_id"], timeout=120.0)
    assert nxt["status"] == "done", nxt

    # Nothing stored for the cancelled build, its lock released, the render still cancelled, not failed.
    assert not redis_db.exists(keys["accel"]), "a cancelled build stored its accel"
    assert not redis_db.exists(keys["accel_lock"])
    body = client.get(f"/v1/renders/{rid}").json()
    assert body["status"] == "cancelled" and not body.get("error"), body
    assert worker.alive("cb1")
    log = open(worker.log_path("cb1"), encoding="utf-8", errors="replace").read()
    assert "cancelled during" in log, log[-2000:]


def test_render_gone_reads_the_status_at_most_every_interval(redis_db):
    key = f"{PREFIX}gone-{uuid.uuid4().hex[:6]}"
    try:
        redis_db.hset(key, "status", "building")
        cancelled = render_gone(redis_db, key, LIVE, every_s=3600.0)
        assert cancelled() is False
        redis_db.hset(key, "status", "cancelled")
        assert cancelled() is False  # within the interval: the last read stands, no round trip
        assert render_gone(redis_db, key, LIVE)() is True
        redis_db.hset(key, "status", "failed")
        assert render_gone(redis_db, key, LIVE)() is True
        redis_db.delete(key)
        assert render_gone(redis_db, key, LIVE)() is True  # expired: nobody wants the build
        redis_db.hset(key, "status", "tracing")
        watch = render_gone(redis_db, key, LIVE, every_s=0.0)
        assert watch() is False
        redis_db.hset(key, "status", "cancelled")
        assert watch() is True
        redis_db.hset(key, "status", "tracing")
        assert watch() is True  # once gone, gone
    finally:
        redis_db.delete(key)
