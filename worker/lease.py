"""Leases: keys with a TTL that this process renews while it works.

A worker leases each unit it runs (a tile, the stitch, an accel build
lock).  A thread renews every held lease every ``ttl / 3``; when the process
dies (SIGKILL, OOM) the renewals stop and the lease expires ``ttl`` later,
which is how the service's watchdog knows the unit must run again.  The
thread keeps renewing while the main thread is inside a numba kernel, since
the kernels release the GIL.
"""

from __future__ import annotations

import logging
import threading
from contextlib import contextmanager


class LeaseKeeper:
    """Renews the leases this process holds, on one daemon thread."""

    def __init__(self):
        self._lock = threading.Lock()
        self._held: dict[str, tuple[object, int]] = {}  # key -> (redis, ttl ms)
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None

    @contextmanager
    def hold(self, redis, keys, ttl_s: float):
        """Renew ``keys`` (a key or a list; the caller has set them with a TTL)
        until the block ends or ``release`` drops one early."""
        keys = [keys] if isinstance(keys, str) else list(keys)
        for key in keys:
            self.hold_forever(redis, key, ttl_s)
        try:
            yield
        finally:
            with self._lock:
                for key in keys:
                    self._held.pop(key, None)

    def hold_forever(self, redis, key: str, ttl_s: float) -> None:
        """Renew ``key`` (set with a TTL by the caller) until ``release`` or
        ``release_prefix`` drops it; starts the renewing thread if need be."""
        with self._lock:
            self._held[key] = (redis, max(1, int(ttl_s * 1000)))
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="adagrid-lease", daemon=True)
                self._thread.start()
        self._wake.set()

    def release_prefix(self, prefix: str) -> None:
        """Stop renewing every key starting with ``prefix``."""
        with self._lock:
            for key in [k for k in self._held if k.startswith(prefix)]:
                del self._held[key]

    def release(self, key: str) -> None:
        """Stop renewing ``key`` (its unit is finished)."""
        with self._lock:
            self._held.pop(key, None)

    def held(self) -> list[str]:
        with self._lock:
            return list(self._held)

    def _run(self) -> None:
        while True:
            with self._lock:
                held = list(self._held.items())
            period = min((ttl for _, (_, ttl) in held), default=3000) / 3000.0
            by_server: dict[int, list] = {}
            for key, (redis, ttl_ms) in held:
                by_server.setdefault(id(redis), []).append((redis, key, ttl_ms))
            for group in by_server.values():
                try:
                    pipe = group[0][0].pipeline(transaction=False)
                    for _, key, ttl_ms in group:
                        pipe.pexpire(key, ttl_ms)  # no-op on a deleted key: never revives a released lease
                    pipe.execute()
                except Exception:  # a Redis hiccup: the next renewal may succeed
                    pass
            self._wake.wait(period)
            self._wake.clear()


#: KEYS[1] the RQ worker hash, KEYS[2:] the registration sets RQ lists it in
#: (``rq:workers`` and one per queue), ARGV[1] timestamp, ARGV[2] ttl s.
#: Refresh ``last_heartbeat`` of a registered, living worker (1).  -1: the
#: hash records the worker's death (it has left: never revive it).  0: the
#: worker is not fully registered -- before RQ registers it at start, or
#: after Redis lost its record (a restart without persistence; RQ's own
#: heartbeat then leaves a hash without ``birth``) -- and nothing is written.
BEAT_LUA = """
if redis.call('HEXISTS', KEYS[1], 'death') == 1 then return -1 end
if redis.call('HEXISTS', KEYS[1], 'birth') == 0 then return 0 end
for i = 2, #KEYS do
  if redis.call('SISMEMBER', KEYS[i], KEYS[1]) == 0 then return 0 end
end
redis.call('HSET', KEYS[1], 'last_heartbeat', ARGV[1])
redis.call('EXPIRE', KEYS[1], ARGV[2])
return 1
"""


class Heartbeat:
    """Stamps an RQ worker's ``last_heartbeat`` every ``every_s`` seconds from
    a daemon thread, also while a job runs (RQ's SimpleWorker beats only
    between jobs, and idle only every ``worker_ttl - 15`` s), so the service's
    health check can tell a live worker from a dead one by the stamp's age
    (Settings.worker_fresh_s).

    It also registers the worker again when Redis has lost its record (a
    restart without persistence, or an eviction): a worker that was
    registered once and has not left is put back in RQ's worker sets within
    one beat, so health counts it again while it waits for jobs."""

    def __init__(self, worker, every_s: float):
        from rq.utils import utcformat
        from rq.worker_registration import REDIS_WORKER_KEYS, WORKERS_BY_QUEUE_KEY

        self._worker, self._every, self._format = worker, float(every_s), utcformat
        self._script = worker.connection.register_script(BEAT_LUA)
        self._sets = [REDIS_WORKER_KEYS, *(WORKERS_BY_QUEUE_KEY % q for q in worker.queue_names())]
        self.reregistered = 0  #: times the record was restored
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="adagrid-heartbeat", daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(timeout=5)

    def beat(self) -> bool:
        """One stamp now, or the worker's record restored when Redis lost it;
        False when the worker is not registered (yet) or has left."""
        from datetime import datetime, timezone

        ttl = int(self._worker.worker_ttl + 60)
        stamp = self._format(datetime.now(timezone.utc))
        state = int(self._script(keys=[self._worker.key, *self._sets], args=[stamp, ttl]))
        if state == 0 and self._worker.birth_date is not None:  # RQ registered it: the loss is Redis'
            self._restore()
            return True
        return state == 1

    def _restore(self) -> None:
        """RQ's ``register_birth`` without its refusal of a name whose record
        exists (a lost record can be half there: RQ's heartbeat re-creates the
        hash with ``last_heartbeat`` only)."""
        from rq.utils import now
        from rq.worker_registration import register

        w = self._worker
        with w.connection.pipeline() as pipe:
            pipe.delete(w.key)
            w.last_heartbeat = now()
            pipe.hset(w.key, mapping=w.serialize())
            register(w, pipe)
            pipe.expire(w.key, int(w.worker_ttl + 60))
            pipe.execute()
        self.reregistered += 1
        logging.getLogger("adagrid.worker").warning("worker %s: Redis had lost its record; registered again", w.name)

    def _run(self) -> None:
        while not self._stop.wait(self._every):
            try:
                self.beat()
            except Exception:  # a Redis hiccup: the next beat may succeed
                pass
