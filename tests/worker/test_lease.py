"""The worker heartbeat against real Redis (database 13): it refreshes an
RQ worker's ``last_heartbeat`` and never creates or revives the hash."""

from __future__ import annotations

from types import SimpleNamespace

from rq.utils import utcparse

from tests.worker.conftest import _redis_or_skip
from worker.lease import Heartbeat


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
