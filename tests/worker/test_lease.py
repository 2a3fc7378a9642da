"""Leases and the worker heartbeat against real Redis (database 13): a held
lease is renewed by the keeper's thread until released; the heartbeat
refreshes an RQ worker's ``last_heartbeat`` and never creates or revives the hash."""

from __future__ import annotations

import time
from types import SimpleNamespace

from rq.utils import utcparse

from tests.worker.conftest import _redis_or_skip
from worker.lease import Heartbeat, LeaseKeeper


def test_a_lease_taken_without_a_hold_block_is_renewed_until_released():
    """The tracing slot takes its tiles' leases with hold_forever only: that
    alone must start the renewals, or a tile traced longer than lease_s would
    be re-run while its worker lives."""
    redis = _redis_or_skip()
    redis.flushdb()
    keeper = LeaseKeeper()
    redis.set("t:lease:a", "w", px=600)
    redis.set("t:lease:b", "w", px=600)
    keeper.hold_forever(redis, "t:lease:a", 0.6)
    keeper.hold_forever(redis, "t:lease:b", 0.6)
    time.sleep(1.5)  # 2.5 lease lengths: only renewals keep the keys
    assert redis.exists("t:lease:a", "t:lease:b") == 2
    keeper.release("t:lease:a")
    keeper.release_prefix("t:lease:")
    time.sleep(0.9)
    assert redis.exists("t:lease:a", "t:lease:b") == 0 and keeper.held() == []
    redis.flushdb()


def test_heartbeat_refreshes_a_registered_worker_only():
    redis = _redis_or_skip()
    redis.flushdb()
    key = "rq:worker:hb-test"
    worker = SimpleNamespace(connection=redis, key=key, worker_ttl=40)
    beat = Heartbeat(worker, every_s=0.1)
    assert not beat.beat() and not redis.exists(key)  # not registered yet: RQ's birth would refuse a partial hash

    redis.hset(key, mapping={"birth": "2000-01-01T00:00:00.000000Z", "last_heartbeat": "2000-01-01T00:00:00.000000Z"})
    assert beat.beat()
    assert utcparse(redis.hget(key, "last_heartbeat").decode()).year > 2000
    assert 40 < redis.ttl(key) <= 100

    redis.hset(key, "death", "2001-01-01T00:00:00.000000Z")
    redis.hset(key, "last_heartbeat", "2000-01-01T00:00:00.000000Z")
    assert not beat.beat() and redis.hget(key, "last_heartbeat") == b"2000-01-01T00:00:00.000000Z"
    redis.flushdb()
