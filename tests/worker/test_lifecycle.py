"""A worker's life beside a failing Redis and a stopping machine (real Redis,
real ``adagrid worker`` processes): a SIGTERM while tracing hands the tiles
back and exits after the batch at hand; a worker whose record Redis lost
registers again; job records never live for ever."""

from __future__ import annotations

import io
import signal
import uuid

import pytest
from fastapi.testclient import TestClient
from rq import Queue, Worker

from core.scene.generators import sphereflake
from core.scene.nff import write_nff
from service.main import create_app
from service.settings import Settings
from tests.service.conftest import wait_done
from tests.worker.conftest import REDIS_URL, RUN_PREFIX, RUN_TAG, Workers, drop_keys, wait_for
from tests.worker.test_integration import reference

PREFIX = f"{RUN_PREFIX}life:"


@pytest.fixture
def stack(redis_db):
    """A service (Redis mode, watchdog on) and two workers of their own queue."""
    workers = Workers(redis_db, f"life-{RUN_TAG}-{uuid.uuid4().hex[:6]}")
    workers.start("l1")
    workers.start("l2")
    settings = Settings(redis_url=REDIS_URL, queue=workers.queue, key_prefix=PREFIX, lease_s=1.5,
                        watchdog_interval_s=0.25, worker_fresh_s=2.0)
    try:
        workers.wait_ready(["l1", "l2"])
        with TestClient(create_app(settings), raise_server_exceptions=False) as client:
            yield client, workers, redis_db
    finally:
        workers.stop_all()
        drop_keys(redis_db, f"{PREFIX}*", f"rq:*{workers.queue}*", f"rq:worker:*{RUN_TAG}*")


def _names(redis, queue: str) -> set[str]:
    return {w.name for w in Worker.all(queue=Queue(queue, connection=redis))}


def test_sigterm_while_tracing_hands_the_tiles_back_and_exits_before_the_render_ends(stack):
    client, workers, redis = stack
    buf = io.StringIO()
    write_nff(sphereflake(4), buf)  # 7k spheres on brute force: about 0.1 s a tile
    data = buf.getvalue().encode()
    sid = client.post("/v1/scenes?filename=flake.nff", content=data).json()["scene_id"]
    body = {"accel": {"kind": "brute"}, "tile_size": 16, "camera": {"width": 192, "height": 192}}
    rid = client.post(f"/v1/scenes/{sid}/renders", json=body).json()["render_id"]
    keys = {k: f"{PREFIX}render:{rid}{s}" for k, s in (("done", ":done"), ("attempts", ":attempts"))}
    total = 144
    assert wait_for(lambda: redis.scard(keys["done"]) >= 8, 120)

    # A started job's RQ record expires by itself (RQ persists it at the start).
    started = [j for j in Queue(workers.queue, connection=redis).started_job_registry.get_job_ids()
               if j.startswith(rid)]
    assert started and all(redis.ttl(f"rq:job:{j}") > 0 for j in started), started

    workers.procs["l1"].send_signal(signal.SIGTERM)
    assert wait_for(lambda: not workers.alive("l1"), 60)
    left_at = redis.scard(keys["done"])
    assert workers.procs["l1"].returncode == 0
    # It left after its batch at hand, long before the render's tiles ran out
    # (RQ alone waits for the slot job, which runs until none are left).
    assert left_at < total - 16, left_at

    final = wait_done(client, rid, timeout=180)
    assert final["status"] == "done" and final["tiles_done"] == total, final
    assert redis.hlen(keys["attempts"]) == 0  # handed back, not lost: no tile waited for a lease to lapse
    cam = final["camera"]
    from core.scene.model import Camera

    camera = Camera(eye=tuple(cam["from"]), at=tuple(cam["at"]), up=tuple(cam["up"]), angle=cam["angle"],
                    hither=cam["hither"], width=cam["width"], height=cam["height"])
    assert client.get(f"/v1/renders/{rid}/image.png").content == reference(data, "brute", camera)

    # An idle worker stops at once too.
    workers.procs["l2"].send_signal(signal.SIGTERM)
    assert wait_for(lambda: not workers.alive("l2"), 10)
    assert workers.procs["l2"].returncode == 0


def test_a_worker_whose_record_redis_lost_registers_again(stack):
    """As after a Redis restart without persistence: RQ's worker hash and
    registration sets are gone while the worker process lives on; its
    heartbeat restores them, so health counts it again."""
    client, workers, redis = stack
    name = Workers.name("l1")
    redis.delete(f"rq:worker:{name}")
    redis.srem("rq:workers", f"rq:worker:{name}")
    redis.srem(f"rq:workers:{workers.queue}", f"rq:worker:{name}")
    assert _names(redis, workers.queue) == {Workers.name("l2")}
    assert wait_for(lambda: _names(redis, workers.queue) == {name, Workers.name("l2")}, 30)
    assert redis.hget(f"rq:worker:{name}", "birth") is not None
    assert wait_for(lambda: client.get("/v1/health").json()["workers"].get("count") == 2, 30)
    assert workers.alive("l1")


def test_sigterm_during_a_build_stops_it_and_a_fresh_worker_finishes_the_render(stack):
    """A warm shutdown must not wait for a long build: the builder stops,
    stores nothing and releases the lock; a worker started later builds and
    finishes the render, which never failed meanwhile."""
    from tests.service.conftest import SLOW_BUILD, slow_build_nff

    client, workers, redis = stack
    sid = client.post("/v1/scenes?filename=pot.nff", content=slow_build_nff()).json()["scene_id"]
    rid = client.post(f"/v1/scenes/{sid}/renders", json={"accel": SLOW_BUILD, "camera": {"width": 48, "height": 48},
                                                          "tile_size": 16}).json()["render_id"]
    assert wait_for(lambda: client.get(f"/v1/renders/{rid}").json()["status"] == "building", 120)
    import json

    keys = json.loads(redis.get(f"{PREFIX}render:{rid}:spec"))["keys"]
    for name in ("l1", "l2"):
        workers.procs[name].send_signal(signal.SIGTERM)
    assert wait_for(lambda: not workers.alive("l1") and not workers.alive("l2"), 60)
    assert not redis.exists(keys["accel"]) and not redis.exists(keys["accel_lock"])
    assert client.get(f"/v1/renders/{rid}").json()["status"] == "building"  # waiting, not failed

    workers.start("l3")
    workers.wait_ready(["l3"])
    final = wait_done(client, rid, timeout=240)
    assert final["status"] == "done" and final["tiles_done"] == final["tiles_total"] == 9, final
