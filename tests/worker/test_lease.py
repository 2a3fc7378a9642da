"""Leases and the worker heartbeat against real Redis (tests.worker.conftest): a held
lease is renewed by the keeper's thread until released; the heartbeat
refreshes an RQ worker's ``last_heartbeat``, registers it again when Redis lost
its record, and never creates the record before RQ's birth or revives a dead worker's."""

from __future__ import annotations

import time

from rq.utils import utcparse

from tests.worker.conftest import RUN_PREFIX, RUN_TAG, _redis_or_skip, drop_keys, wait_for
from worker.lease import Heartbeat, LeaseKeeper


LEASE_S = 3.0  #: long enough that a loaded machine's scheduling delays (~1 s) do not lapse a lease


def test_a_lease_taken_without_a_hold_block_is_renewed_until_released():
    """The tracing slot takes its tiles' leases with hold_forever only: that
    alone must start the renewals, or a tile traced longer than lease_s would
    be re-run while its worker lives.  Renewals are seen as the key's TTL
    going back up; no fixed sleep decides the outcome."""
    redis = _redis_or_skip()
    a, b = f"{RUN_PREFIX}lease:a", f"{RUN_PREFIX}lease:b"
    keeper = LeaseKeeper()
    try:
        for key in (a, b):
            redis.set(key, "w", px=int(LEASE_S * 1000))
            keeper.hold_forever(redis, key, LEASE_S)
        renewals, last = 0, redis.pttl(a)
        start = time.monotonic()
        while time.monotonic() - start < 2 * LEASE_S:  # two lease lengths: only renewals keep the keys
            assert redis.exists(a, b) == 2, "a held lease lapsed"
            now = redis.pttl(a)
            renewals += now > last + 50
            last = now
            time.sleep(0.02)
        assert renewals >= 2, f"{renewals} renewals in two lease lengths"
        keeper.release(a)
        keeper.release_prefix(f"{RUN_PREFIX}lease:")
        assert keeper.held() == []
        assert wait_for(lambda: redis.exists(a, b) == 0, 2 * LEASE_S), "released leases must lapse within lease_s"
    finally:
        keeper.release_prefix(f"{RUN_PREFIX}lease:")
        drop_keys(redis, f"{RUN_PREFIX}lease:*")


def test_heartbeat_refreshes_a_registered_worker_restores_a_lost_one_and_never_a_dead_one():
    from rq import Queue, SimpleWorker

    redis = _redis_or_skip()
    queue = f"hb-{RUN_TAG}"
    worker = SimpleWorker([Queue(queue, connection=redis)], connection=redis, name=f"hb-{RUN_TAG}")
    key, sets = worker.key, ("rq:workers", f"rq:workers:{queue}")
    beat = Heartbeat(worker, every_s=0.1)
    try:
        assert not beat.beat() and not redis.exists(key)  # not registered yet: RQ's birth would refuse a partial hash

        worker.register_birth()
        redis.hset(key, "last_heartbeat", "2000-01-01T00:00:00.000000Z")
        assert beat.beat()
        assert utcparse(redis.hget(key, "last_heartbeat").decode()).year > 2000
        assert worker.worker_ttl < redis.ttl(key) <= worker.worker_ttl + 60

        # Redis lost the record (a restart without persistence): the beat registers it again.
        redis.delete(key)
        for s in sets:
            redis.srem(s, key)
        assert beat.beat() and beat.reregistered == 1
        assert redis.hget(key, "birth") is not None and all(redis.sismember(s, key) for s in sets)

        worker.register_death()
        redis.hset(key, "last_heartbeat", "2000-01-01T00:00:00.000000Z")
        assert not beat.beat() and redis.hget(key, "last_heartbeat") == b"2000-01-01T00:00:00.000000Z"
        assert not any(redis.sismember(s, key) for s in sets)  # the dead stay dead
    finally:
        redis.delete(key)
        for s in sets:
            redis.srem(s, key)
