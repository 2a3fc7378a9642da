"""Leases: keys with a TTL that this process renews while it works.

A worker leases each unit it runs (a tile, the stitch, a structure build
lock).  A thread renews every held lease every ``ttl / 3``; when the process
dies (SIGKILL, OOM) the renewals stop and the lease expires ``ttl`` later,
which is how the service's watchdog knows the unit must run again.  The
thread keeps renewing while the main thread is inside a numba kernel, since
the kernels release the GIL.
"""

from __future__ import annotations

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


#: KEYS[1] the RQ worker hash, ARGV[1] timestamp, ARGV[2] ttl s: refresh
#: ``last_heartbeat`` only while the hash exists and records no death, so a
#: beat never creates the hash before RQ registers the worker or after it left.
BEAT_LUA = """
if redis.call('EXISTS', KEYS[1]) == 0 or redis.call('HEXISTS', KEYS[1], 'death') == 1 then return 0 end
redis.call('HSET', KEYS[1], 'last_heartbeat', ARGV[1])
redis.call('EXPIRE', KEYS[1], ARGV[2])
return 1
"""


class Heartbeat:
    """Stamps an RQ worker's ``last_heartbeat`` every ``every_s`` seconds from
    a daemon thread, also while a job runs (RQ's SimpleWorker beats only
    between jobs, and idle only every ``worker_ttl - 15`` s), so the service's
    health check can tell a live worker from a dead one by the stamp's age
    (Settings.worker_fresh_s)."""

    def __init__(self, worker, every_s: float):
        from rq.utils import utcformat

        self._worker, self._every, self._format = worker, float(every_s), utcformat
        self._script = worker.connection.register_script(BEAT_LUA)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="adagrid-heartbeat", daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(timeout=5)

    def beat(self) -> bool:
        """One stamp now; False when the worker hash is absent or dead."""
        from datetime import datetime, timezone

        ttl = int(self._worker.worker_ttl + 60)
        stamp = self._format(datetime.now(timezone.utc))
        return bool(self._script(keys=[self._worker.key], args=[stamp, ttl]))

    def _run(self) -> None:
        while not self._stop.wait(self._every):
            try:
                self.beat()
            except Exception:  # a Redis hiccup: the next beat may succeed
                pass
