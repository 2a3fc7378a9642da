"""worker.protocol, the one home of what service and worker agree on: statuses,
key names, the versioned job spec (a worker refuses another version's spec
and fails its render saying so, against real Redis), job options, tile
encoding, the camera's two spellings, metrics fields, the LRU; and core's
one stitcher."""

from __future__ import annotations

import json
from dataclasses import asdict
from typing import get_args

import numpy as np
import pytest

import worker.tasks as tasks
from core.render.tiles import stitch_tiles
from core.scene.model import Camera
from service import metrics
from service.schemas import RenderStatus
from service.store import RedisStore
from tests.worker.conftest import RUN_PREFIX, _redis_or_skip, drop_keys
from worker import protocol
from worker.protocol import (LIVE, LRU, SPEC_VERSION, STATUSES, TERMINAL, RedisKeys, SpecError, Status,
                             camera_fields, camera_from_dict, camera_public, decode_tile, encode_tile, job_options,
                             job_unit, spec_from_json, spec_to_json)


def _spec(keys: dict, **over) -> dict:
    spec = {k: 0 for k in protocol._REQUIRED}
    spec.update(version=SPEC_VERSION, render_id="r1", keys=keys, job_prefix="r1-", max_attempts=3,
                job_timeout_s=100, result_ttl_s=20)
    spec.update(over)
    return spec


def test_statuses_have_one_home():
    assert get_args(RenderStatus) == STATUSES == tuple(Status)
    assert set(LIVE) | set(TERMINAL) == set(STATUSES) and not set(LIVE) & set(TERMINAL)
    assert Status.DONE == "done" and json.dumps({"s": Status.DONE}) == '{"s": "done"}'


class _NoRedis:
    def register_script(self, text):
        return None


def test_the_store_names_keys_with_the_protocol():
    store, keys = RedisStore(_NoRedis(), "p:", 60), RedisKeys("p:")
    assert keys.render("r")["state"] == "p:render:r" and keys.render("r")["tile"] == "p:render:r:tile:"
    assert keys.accel("k")["accel_owners"] == "p:struct:k:owners"
    assert set(keys.render("r")) | set(keys.accel("k")) == set(protocol.RenderKeys.__annotations__)
    assert store.render_keys("r") == keys.render("r") and store.accel_keys("k") == keys.accel("k")
    assert (store.scene_key("s"), store.metrics_key(), store.batch_key("b")) == ("p:scene:s", "p:metrics", "p:batch:b")


def test_spec_round_trip_and_version_check():
    spec = _spec({"state": "s"})
    assert spec_from_json(spec_to_json(spec)) == spec
    with pytest.raises(SpecError, match=r"version 1, and this worker reads version 2: the API and the worker run "
                                        r"different versions of adagrid; upgrade one of them") as err:
        spec_from_json(spec_to_json(_spec({"state": "s"}, version=1)))
    assert err.value.spec["keys"] == {"state": "s"}
    with pytest.raises(SpecError, match="lacks camera"):
        spec_from_json(json.dumps({k: v for k, v in spec.items() if k != "camera"}))
    with pytest.raises(SpecError, match="version None"):
        spec_from_json("[1, 2]")


def test_job_options_and_ids():
    class Retry:
        def __init__(self, max):
            self.max = max

    opts = job_options(_spec({}), "slot", Retry)
    assert job_unit(opts["job_id"]) == ("r1", "slot")
    assert (opts["timeout"], opts["result_ttl"], opts["failure_ttl"], opts["ttl"], opts["retry"].max) == (100, 0, 20, 120, 2)
    assert opts["description"] == "adagrid render r1 slot"
    assert job_options(_spec({}, max_attempts=1), "stitch", Retry)["retry"] is None
    assert job_unit("not-a-job-id-at-all") is None


def test_camera_spellings():
    cam = Camera(eye=(1.0, 2.0, 3.0), at=(0.0, 0.0, 0.5), up=(0.0, 0.0, 1.0), angle=30.0, hither=0.1,
                 width=64, height=48)
    public = camera_public(asdict(cam))
    assert public["from"] == [1.0, 2.0, 3.0] and "eye" not in public
    assert camera_from_dict(public) == cam == camera_from_dict(asdict(cam))
    assert camera_fields(json.loads(json.dumps(public))) == asdict(cam)


def test_tile_encoding_and_stitch():
    rgb = np.arange(2 * 3 * 3, dtype=np.float32).reshape(2, 3, 3)
    rect, data = encode_tile((3, 1, 6, 3), rgb)
    got_rect, got = decode_tile(rect.encode(), data)
    assert got_rect == (3, 1, 6, 3) and np.array_equal(got, rgb)
    image = stitch_tiles(7, 4, [(got_rect, got), ((0, 0, 1, 1), np.ones((1, 1, 3), np.float32))])
    assert image.shape == (4, 7, 3) and image.dtype == np.float32
    assert np.array_equal(image[1:3, 3:6], rgb) and image[0, 0, 0] == 1 and image[3].sum() == 0
    out = np.full((4, 7, 3), 9, np.float32)
    assert stitch_tiles(7, 4, [(got_rect, got)], out=out) is out and out[0, 0, 0] == 9


def test_metrics_fields_match_both_sides():
    fields = metrics.tile_fields([0.0001, 0.2, 0.2], 30)
    assert fields == {"tiles": 3, "rays": 30, "tile_s:sum": sum([0.0001, 0.2, 0.2]), "tile_s:0": 1, "tile_s:8": 2}
    results = [(i, None, None, {"rays": {"total": 10}}, s) for i, s in enumerate((0.0001, 0.2, 0.2))]
    flat = tasks._tile_metrics({"metrics": metrics.spec_block()}, results)
    assert dict(zip(flat[::2], flat[1::2])) == fields
    assert tasks._build_metrics({"metrics": metrics.spec_block()}, 3.0) == metrics.build_fields(3.0)


def test_lru():
    lru = LRU(10, lambda v: len(v))
    assert lru.put("a", "xxxx") == [] and lru.put("b", "yyyy") == []
    assert lru.get("a") == "xxxx"  # a is now the newest
    assert lru.put("c", "zzzz") == [("b", "yyyy")]
    assert "b" not in lru and len(lru) == 2
    assert lru.peek("c") == "zzzz" and lru.put("d", "w" * 20) == [("a", "xxxx"), ("c", "zzzz")]
    assert lru.get("d") == "w" * 20 and len(lru) == 1  # the newest stays, even alone over
    counted = LRU(2)
    counted.put(1, "x"), counted.put(2, "y"), counted.peek(1)  # peek leaves 1 the oldest
    assert counted.put(3, "z") == [(1, "x")]


@pytest.fixture
def redis():
    r = _redis_or_skip()
    yield r
    drop_keys(r, f"{RUN_PREFIX}proto:*")


@pytest.mark.parametrize("job", [tasks.trace_tiles, tasks.stitch])
def test_a_worker_refuses_another_versions_spec(redis, monkeypatch, job):
    keys = {**RedisKeys(f"{RUN_PREFIX}proto:").render(job.__name__), "metrics": f"{RUN_PREFIX}proto:metrics"}
    redis.hset(keys["state"], mapping={"status": "tracing", "owner": "-"})
    redis.sadd(keys["active"], job.__name__)
    redis.set(keys["spec"], json.dumps(_spec(keys, version=SPEC_VERSION + 1, render_id=job.__name__)))
    monkeypatch.setattr(tasks, "_redis", lambda: redis)
    out = job(keys["spec"])
    assert "upgrade one of them" in out["failed"]
    status, error = redis.hmget(keys["state"], "status", "error")
    assert status == b"failed" and b"the API and the worker run different versions" in error
    assert not redis.sismember(keys["active"], job.__name__)
    assert redis.llen(keys["todo"]) == 0  # nothing was traced or claimed


def test_a_status_change_writes_its_fields_in_the_same_step(redis):
    """TRANSITION_LUA sets the status and its fields together (a render is
    never seen ``failed`` without its ``error``), and neither when the status
    may not change; the in-memory store does the same."""
    from service.store import MemoryStore

    keys = RedisKeys(f"{RUN_PREFIX}proto:").render("atomic")
    script = redis.register_script(protocol.TRANSITION_LUA)
    redis.hset(keys["state"], mapping={"status": "tracing"})
    args = protocol.transition_args(Status.FAILED, LIVE, {"error": "why", "finished": 12.5})
    assert script(keys=[keys["state"]], args=args) == 1
    assert redis.hmget(keys["state"], "status", "error", "finished") == [b"failed", b"why", b"12.5"]
    # From a terminal status: nothing changes, the fields included.
    again = protocol.transition_args(Status.CANCELLED, LIVE, {"error": "other", "finished": 99})
    assert script(keys=[keys["state"]], args=again) == 0
    assert redis.hmget(keys["state"], "status", "error", "finished") == [b"failed", b"why", b"12.5"]
    # No fields: the status alone, as before.
    redis.hset(keys["state"], mapping={"status": "queued"})
    assert script(keys=[keys["state"]], args=protocol.transition_args(Status.BUILDING, (Status.QUEUED,))) == 1
    assert redis.hget(keys["state"], "status") == b"building"

    store = RedisStore(redis, f"{RUN_PREFIX}proto:", result_ttl_s=60)
    redis.hset(store.render_key("atomic2"), mapping={"status": "tracing", "owner": "-"})
    assert store.transition("atomic2", Status.FAILED, LIVE, error="stranded", finished=3.0)
    assert redis.hmget(store.render_key("atomic2"), "status", "error") == [b"failed", b"stranded"]
    memory = MemoryStore()
    memory.create_render("m", {"status": "tracing", "owner": "-"})
    assert not memory.transition("m", Status.DONE, (Status.STITCHING,), finished=1.0)
    assert memory.render_state(None, "m").get("finished") is None
    assert memory.transition("m", Status.FAILED, LIVE, error="e", finished=2.0)
    state = memory.render_state(None, "m")
    assert (state["status"], state["error"], state["finished"]) == ("failed", "e", 2.0)
