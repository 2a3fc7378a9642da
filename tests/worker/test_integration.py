"""End to end against a real Redis with real ``adagrid worker`` processes:
the service (TestClient, watchdog thread running) in Redis mode, two workers
sharing every render, one of them SIGKILLed in the middle of a render."""

from __future__ import annotations

import io
import time

import pytest
from fastapi.testclient import TestClient

from core.accel.factory import build_accel
from core.render.image import png_bytes
from core.render.options import RenderOptions
from core.render.tiles import render_image
from core.scene.generators import sphereflake
from core.scene.io import load_scene_bytes
from core.scene.nff import write_nff
from service.cache import accel_key
from service.main import create_app
from service.settings import Settings
from tests.service.conftest import OTHER_SCENE, SCENE, wait_done
from tests.worker.conftest import REDIS_URL, RUN_PREFIX, Workers

KEY_A, KEY_B = {"X-API-Key": "alpha"}, {"X-API-Key": "beta"}
PREFIX = f"{RUN_PREFIX}it:"
W1, W2, W3 = (Workers.name(n) for n in ("w1", "w2", "w3"))
FRESH_S = 2.0  #: Settings.worker_fresh_s of these tests: eight heartbeats of the test workers


@pytest.fixture(scope="module")
def client(workers):
    settings = Settings(redis_url=REDIS_URL, queue=workers.queue, key_prefix=PREFIX, api_keys=["alpha", "beta"],
                        lease_s=1.5, watchdog_interval_s=0.25, max_pixels=200_000, max_upload_bytes=100_000,
                        worker_fresh_s=FRESH_S)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        yield c


def upload(client, data=SCENE, headers=KEY_A):
    resp = client.post("/v1/scenes?filename=scene.nff", content=data, headers=headers)
    assert resp.status_code in (200, 201), resp.text
    return resp.json()["scene_id"]


def render(client, sid, body, headers=KEY_A, timeout=120.0) -> dict:
    resp = client.post(f"/v1/scenes/{sid}/renders", json=body, headers=headers)
    assert resp.status_code == 202, resp.text
    return wait_done(client, resp.json()["render_id"], headers=headers, timeout=timeout)


def reference(data: bytes, kind: str, camera=None, sampling="center") -> bytes:
    """`adagrid render` of the same scene, view and options (core, 64-pixel tiles)."""
    scene = load_scene_bytes(data, "scene.nff")
    rgb, _ = render_image(scene, build_accel(scene, kind), camera or scene.camera, RenderOptions(sampling=sampling))
    return png_bytes(rgb)


def test_health_sees_redis_and_both_workers(client):
    body = client.get("/v1/health").json()
    assert body["status"] == "ok" and body["mode"] == "redis"
    assert body["redis"]["reachable"] and body["workers"]["count"] >= 2
    assert {W1, W2} <= set(body["workers"]["names"]) and body["workers"]["stale"] == []


def test_health_stops_counting_a_sigkilled_worker_within_the_fresh_bound(client, workers, redis_db):
    from rq import Worker

    workers.start("w3")
    workers.wait_ready(["w3"])
    # Counted on a stamp more than the bound after its birth: only the heartbeat
    # thread stamps an idle worker that often (RQ: every worker_ttl - 15 = 405 s).
    # Polled, not one look after a sleep: a loaded machine may delay a beat.
    deadline = time.monotonic() + 60.0
    while True:
        w = Worker.find_by_key(f"rq:worker:{W3}", connection=redis_db)
        beaten = (w.last_heartbeat - w.birth_date).total_seconds() > FRESH_S
        body = client.get("/v1/health").json()["workers"]
        if beaten and W3 in body["names"]:
            break
        assert time.monotonic() < deadline, (w.birth_date, w.last_heartbeat, body)
        time.sleep(0.1)
    workers.kill("w3")
    killed = time.monotonic()
    while W3 in (body := client.get("/v1/health").json()["workers"])["names"]:
        assert time.monotonic() - killed < FRESH_S + 10.0, body  # RQ alone: worker_ttl + 60 = 480 s
        time.sleep(0.05)
    # RQ still lists it (its registry entry lives for worker_ttl + 60 s): stale, not alive.
    assert W3 in body["stale"] and redis_db.exists(f"rq:worker:{W3}"), body
    assert {W1, W2} <= set(body["names"]), body


def test_two_views_second_hits_the_cache_two_workers_share(client):
    sid = upload(client)
    first = render(client, sid, {"accel": {"kind": "regular"}, "tile_size": 8})
    assert first["status"] == "done", first
    assert first["cache_hit"] is False and first["timings"]["build_s"] > 0
    assert first["tiles_done"] == first["tiles_total"] == 20  # 40 x 30 in 8-pixel tiles
    assert set(first["workers"]) == {W1, W2} and sum(first["workers"].values()) == 20
    png = client.get(f"/v1/renders/{first['render_id']}/image.png", headers=KEY_A).content
    assert png == reference(SCENE, "regular")

    view = {"from": [2, -5, 3], "at": [0.5, 0, 0.5]}
    second = render(client, sid, {"accel": {"kind": "regular"}, "tile_size": 8, "camera": view, "sampling": "corners"})
    assert second["status"] == "done" and second["cache_hit"] is True and second["timings"]["build_s"] == 0
    from dataclasses import replace

    cam = replace(load_scene_bytes(SCENE, "s.nff").camera, eye=(2, -5, 3), at=(0.5, 0, 0.5))
    got = client.get(f"/v1/renders/{second['render_id']}/image.png", headers=KEY_A).content
    assert got == reference(SCENE, "regular", cam, "corners")


def test_concurrent_renders_of_a_new_scene_build_once(client):
    sid = upload(client, OTHER_SCENE)
    ids = [client.post(f"/v1/scenes/{sid}/renders", json={"accel": {"kind": "regular"}, "tile_size": 8},
                       headers=KEY_A).json()["render_id"] for _ in range(3)]
    bodies = [wait_done(client, rid, headers=KEY_A) for rid in ids]
    assert [b["status"] for b in bodies] == ["done"] * 3
    # Each build marks its render cache_hit False: exactly one build.
    assert sorted(b["cache_hit"] for b in bodies) == [False, True, True]


def test_corrupt_cached_accel_is_dropped_and_rebuilt(client, redis_db):
    data = SCENE.replace(b"s 0 0 0.6 0.6", b"s 0 0 0.6 0.55")
    sid = upload(client, data)
    from core.accel.factory import accel_params

    content_hash = load_scene_bytes(data, "scene.nff").content_hash()  # accels are keyed by it
    key = f"{PREFIX}struct:{accel_key(content_hash, 'regular', accel_params('regular'))}"
    redis_db.set(key, b"ADAGRID\x01\x00\x00\x00garbage")
    body = render(client, sid, {"accel": {"kind": "regular"}, "tile_size": 16})
    assert body["status"] == "done" and body["cache_hit"] is False, body
    assert client.get(f"/v1/renders/{body['render_id']}/image.png", headers=KEY_A).content == reference(data, "regular")
    assert redis_db.get(key)[:7] == b"ADAGRID" and len(redis_db.get(key)) > 64


def test_adaptive_render_on_workers_equals_the_library_with_its_sampling_stats(client):
    sid = upload(client)
    body = render(client, sid, {"accel": {"kind": "regular"}, "tile_size": 8,
                                "sampling": "adaptive", "threshold": 0.05, "spacing": 4})
    assert body["status"] == "done", body
    scene = load_scene_bytes(SCENE, "scene.nff")
    rgb, stats = render_image(scene, build_accel(scene, "regular"), scene.camera,
                              RenderOptions(sampling="adaptive", threshold=0.05, spacing=4))
    assert client.get(f"/v1/renders/{body['render_id']}/image.png", headers=KEY_A).content == png_bytes(rgb)
    assert body["stats"]["sampling"] == stats["sampling"] and body["stats"]["rays"] == stats["rays"]


def test_sigkilled_worker_mid_render_still_gives_the_identical_image(client, workers, redis_db):
    # Brute force on 820 spheres: a 32-pixel tile traces for longer than a batch
    # aims at (Settings.tile_batch_s), so each worker claims one tile at a time
    # and w1 holds some tile's lease most of the render. (With tiles much faster
    # than a batch, one worker may claim every tile left at once.)
    buf = io.StringIO()
    write_nff(sphereflake(3), buf)
    data = buf.getvalue().encode()
    sid = upload(client, data)
    body = {"accel": {"kind": "brute"}, "tile_size": 32, "camera": {"width": 256, "height": 256}}
    rid = client.post(f"/v1/scenes/{sid}/renders", json=body, headers=KEY_A).json()["render_id"]
    base = f"{PREFIX}render:{rid}"

    # Once some tiles are done, kill w1 while it holds the lease of a tile, i.e. in the middle of tracing it.
    deadline, victim = time.monotonic() + 60, None
    while victim is None and time.monotonic() < deadline:
        done, running = redis_db.pipeline().scard(f"{base}:done").smembers(f"{base}:running").execute()
        tiles = sorted(u.decode() for u in running if u != b"stitch")
        if done >= 6 and tiles:
            holders = redis_db.mget([f"{base}:lease:{t}" for t in tiles])
            victim = next((t for t, h in zip(tiles, holders) if h == W1.encode()), None)
            if victim is not None:
                workers.kill("w1")
        time.sleep(0.002)
    assert victim is not None, "w1 never took a tile"
    was_done = redis_db.sismember(f"{PREFIX}render:{rid}:done", victim)

    final = wait_done(client, rid, headers=KEY_A, timeout=120)
    assert final["status"] == "done", final
    assert final["tiles_done"] == final["tiles_total"] == 64
    if not was_done:  # the usual case: the kill caught the tile half traced, so the watchdog re-ran it
        assert int(redis_db.hget(f"{PREFIX}render:{rid}:attempts", victim) or 0) >= 1
    scene = load_scene_bytes(data, "scene.nff")
    cam = scene.camera.with_size(256, 256)
    got = client.get(f"/v1/renders/{rid}/image.png", headers=KEY_A).content
    assert got == reference(data, "brute", cam)


def test_errors_limits_and_keys_in_redis_mode(client):
    bad = SCENE.replace(b"resolution 40 30", b"resolution 40")
    line = bad.splitlines().index(b"resolution 40") + 1
    resp = client.post("/v1/scenes?filename=bad.nff", content=bad, headers=KEY_A)
    assert resp.status_code == 422 and resp.json()["error"] == "scene_error"
    assert resp.json()["detail"]["line"] == line and f"bad.nff:{line}" in resp.json()["detail"]["message"]

    resp = client.post("/v1/scenes?filename=big.nff", content=SCENE + b"#" * 100_000, headers=KEY_A)
    assert resp.status_code == 413 and resp.json()["error"] == "payload_too_large"
    sid = upload(client)
    resp = client.post(f"/v1/scenes/{sid}/renders", json={"camera": {"width": 1000, "height": 1000}}, headers=KEY_A)
    assert resp.status_code == 422 and resp.json()["detail"]["limit"] == "max_pixels"

    done = render(client, sid, {"accel": {"kind": "regular"}, "tile_size": 16})
    rid = done["render_id"]
    for path in (f"/v1/renders/{rid}", f"/v1/renders/{rid}/image.png", f"/v1/scenes/{sid}"):
        other = client.get(path, headers=KEY_B)
        assert other.status_code == 404 and other.json()["error"] == "not_found", path
    assert client.get(f"/v1/renders/{rid}", headers={}).status_code == 401


def test_cancel_stops_a_render(client, redis_db):
    sid = upload(client)
    resp = client.post(f"/v1/scenes/{sid}/renders", headers=KEY_A,
                       json={"accel": {"kind": "regular"}, "tile_size": 8, "camera": {"width": 320, "height": 240}})
    rid = resp.json()["render_id"]
    cancel = client.delete(f"/v1/renders/{rid}", headers=KEY_A)
    assert cancel.status_code == 200 and cancel.json()["status"] == "cancelled"
    time.sleep(0.5)
    body = client.get(f"/v1/renders/{rid}", headers=KEY_A).json()
    assert body["status"] == "cancelled" and body["tiles_done"] < body["tiles_total"]
    assert client.get(f"/v1/renders/{rid}/image.png", headers=KEY_A).status_code == 404
    partial = client.get(f"/v1/renders/{rid}/image.png?partial=1", headers=KEY_A)
    assert partial.status_code == 200 and partial.content[:4] == b"\x89PNG"


def test_redis_work_per_tile_does_not_grow_with_the_tile_count(client, redis_db):
    """Completion is an idempotent SADD + SCARD per tile, not RQ's many-parent
    depends_on: Redis commands per tile stay flat from 16 to 256 tiles (a
    per-finish re-check of every parent would make them grow 16-fold)."""
    sid = upload(client)

    def commands_per_tile(side: int) -> float:
        before = sum(int(v["calls"]) for v in redis_db.info("commandstats").values())
        body = render(client, sid, {"accel": {"kind": "regular"}, "tile_size": 8,
                                    "camera": {"width": side, "height": side}})
        assert body["status"] == "done"
        after = sum(int(v["calls"]) for v in redis_db.info("commandstats").values())
        return (after - before) / body["tiles_total"]

    small, large = commands_per_tile(32), commands_per_tile(128)
    assert large < 1.5 * small, (small, large)


def test_scenes_in_redis_expire_and_go_with_their_last_owner(client, redis_db):
    data = SCENE.replace(b"s 0 0 0.6 0.6", b"s 0 0 0.6 0.58")  # a scene of this test alone
    sid = upload(client, data)
    key = f"{PREFIX}scene:{sid}"
    ttl = client.app.state.settings.scene_ttl_s
    assert 0 < redis_db.ttl(key) <= ttl
    redis_db.expire(key, 100)
    render(client, sid, {"accel": {"kind": "regular"}, "tile_size": 16})
    assert redis_db.ttl(key) > 100  # a render request restarts the time to live
    assert upload(client, data, headers=KEY_B) == sid
    assert client.delete(f"/v1/scenes/{sid}", headers=KEY_A).status_code == 204
    assert redis_db.exists(key) and client.get(f"/v1/scenes/{sid}", headers=KEY_A).status_code == 404
    assert client.delete(f"/v1/scenes/{sid}", headers=KEY_B).status_code == 204
    assert not redis_db.exists(key)
    assert client.delete(f"/v1/scenes/{sid}", headers=KEY_B).status_code == 404

    # Each key's upload lives by its own use: B's expires while A keeps rendering.
    assert upload(client, data, headers=KEY_A) == sid and upload(client, data, headers=KEY_B) == sid
    owners = [f.decode()[6:] for f in redis_db.hkeys(key) if f.startswith(b"until:")]
    assert len(owners) == 2
    render(client, sid, {"accel": {"kind": "regular"}, "tile_size": 16})  # A's request
    fresh = {o: float(redis_db.hget(key, f"until:{o}")) for o in owners}
    b_owner = min(fresh, key=fresh.get)  # the one A's render did not touch
    redis_db.hset(key, f"until:{b_owner}", time.time() - 1)
    assert client.get(f"/v1/scenes/{sid}", headers=KEY_B).status_code == 404
    assert client.get(f"/v1/scenes/{sid}", headers=KEY_A).status_code == 200
    assert client.delete(f"/v1/scenes/{sid}", headers=KEY_A).status_code == 204
    assert not redis_db.exists(key)  # A was the last owner whose upload had not expired
