"""The tracing slot's batch step against real Redis (database 13): one
BATCH_LUA round trip stores a batch's results and claims the next batch,
each claimed tile under its own lease; completion is reported exactly once;
a cancelled or expired render gives out no tiles.  And the batch sizing."""

from __future__ import annotations

import json

import numpy as np
import pytest

from service.store import RedisStore
from tests.worker.conftest import RUN_PREFIX, _redis_or_skip, drop_keys
from worker.tasks import BATCH_LUA, MAX_BATCH, STATE, _batch, batch_size

RID = "r1"
TILES = 5


@pytest.fixture
def env():
    redis = _redis_or_skip()
    keys = RedisStore(redis, f"{RUN_PREFIX}batch:", 60).render_keys(RID)
    redis.hset(keys["state"], mapping={"status": "queued", "tiles_total": TILES})
    redis.rpush(keys["todo"], *range(TILES))
    spec = {"keys": keys, "lease_s": 5.0, "result_ttl_s": 60, "tiles": TILES}
    yield redis, spec, keys, redis.register_script(BATCH_LUA)
    STATE.leases.release_prefix(keys["lease"])
    drop_keys(redis, f"{RUN_PREFIX}batch:*")


def result(index: int, trace_s: float = 0.25):
    rgb = np.full((2, 3, 3), index + 0.5, np.float32)
    return index, (3 * index, 0, 3 * index + 3, 2), rgb, {"rays": {"eye": index}}, trace_s


def running(redis, keys) -> set[int]:
    return {int(u) for u in redis.smembers(keys["running"])}


def test_claims_lease_each_tile_and_stores_results_in_one_call(env):
    redis, spec, keys, script = env
    done, status, completed, claimed = _batch(script, spec, "w", [], 2, False)
    assert (done, status, completed, claimed) == (0, "queued", False, [0, 1])
    assert running(redis, keys) == {0, 1} and redis.lrange(keys["todo"], 0, -1) == [b"2", b"3", b"4"]
    for t in (0, 1):
        assert redis.get(f"{keys['lease']}{t}") == b"w" and 0 < redis.pttl(f"{keys['lease']}{t}") <= 5000
    assert {f"{keys['lease']}0", f"{keys['lease']}1"} <= set(STATE.leases.held())  # renewed from now on
    assert redis.hget(keys["state"], "first_start") is not None

    # The accel is ready: the render becomes "tracing"; results stored, next batch claimed.
    done, status, completed, claimed = _batch(script, spec, "w", [result(0), result(1)], 3, True)
    assert (done, status, completed, claimed) == (2, "tracing", False, [2, 3, 4])
    assert running(redis, keys) == {2, 3, 4}
    assert not redis.exists(f"{keys['lease']}0", f"{keys['lease']}1")
    assert f"{keys['lease']}0" not in STATE.leases.held()
    tile = redis.hgetall(f"{keys['tile']}1")
    assert tile[b"rect"] == b"3,0,6,2" and tile[b"by"] == b"w"
    assert np.array_equal(np.frombuffer(tile[b"rgb"], "<f4").reshape(2, 3, 3), result(1)[2])
    assert json.loads(tile[b"stats"]) == {"rays": {"eye": 1}}
    assert 0 < redis.ttl(f"{keys['tile']}1") <= 60
    assert float(redis.hget(keys["state"], "trace_s")) == pytest.approx(0.5)
    # cache_hit is the accel's bookkeeping (worker.accels.OWNER_LUA), not a batch's.
    assert redis.hget(keys["state"], "cache_hit") is None


def test_completion_is_reported_once_even_when_a_tile_is_stored_twice(env):
    redis, spec, keys, script = env
    _, _, _, claimed = _batch(script, spec, "w", [], TILES, True)
    assert claimed == list(range(TILES))
    assert _batch(script, spec, "w", [result(t) for t in range(4)], 1, True)[:3] == (4, "tracing", False)
    assert _batch(script, spec, "w", [result(4)], 1, True)[:3] == (5, "tracing", True)
    # Tile 4 re-run (its lease lapsed while its worker lived): no second completion.
    assert _batch(script, spec, "v", [result(4)], 1, True)[:3] == (5, "tracing", False)
    assert running(redis, keys) == set()


@pytest.mark.parametrize("status", ["cancelled", "failed", "done", "stitching"])
def test_a_render_no_longer_tracing_gives_out_no_tiles(env, status):
    redis, spec, keys, script = env
    _batch(script, spec, "w", [], 1, True)
    redis.hset(keys["state"], "status", status)
    done, got, _, claimed = _batch(script, spec, "w", [result(0)], 4, True)
    assert (done, got, claimed) == (1, status, [])
    assert redis.llen(keys["todo"]) == TILES - 1 and running(redis, keys) == set()


def test_an_expired_render_is_left_alone(env):
    redis, spec, keys, script = env
    redis.delete(keys["state"])
    assert _batch(script, spec, "w", [result(0)], 2, True) == (0, None, False, [])
    assert not redis.exists(keys["state"], f"{keys['tile']}0", keys["done"])
    assert redis.llen(keys["todo"]) == TILES


def test_batch_size_aims_at_the_target_trace_time():
    assert batch_size(0.0, 0, 0.02) == 1  # nothing measured yet
    assert batch_size(0.5, 10, 0.02) == 1  # 50 ms tiles: one at a time, to spread over workers
    assert batch_size(0.025, 10, 0.02) == 8  # 2.5 ms tiles: 8 per 20 ms batch
    assert batch_size(1e-4, 10, 0.02) == MAX_BATCH
    assert batch_size(0.0, 3, 0.02) == MAX_BATCH
