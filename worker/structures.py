"""The worker side of the structure cache.

A warm worker keeps recently used structures in memory (``ByteLRU``) and
neither fetches nor deserializes them per tile.  On a miss it reads the
serialized bytes from Redis (``core.accel.serialize``: header with version,
dtype/shape table, checksum); a corrupt or foreign entry is dropped and
rebuilt.  A missing structure is built by exactly one worker: the one that
takes the build lock (a key with a TTL, renewed while it builds); the others
poll until the bytes appear, or take the lock themselves if it expires
because its holder died.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from collections import OrderedDict

log = logging.getLogger("adagrid.worker")

#: KEYS[1] lock, ARGV[1] token: delete the lock only if we still hold it.
RELEASE_LUA = """
if redis.call('GET', KEYS[1]) == ARGV[1] then return redis.call('DEL', KEYS[1]) end
return 0
"""

_POLL_S = 0.05  #: how often a waiting worker looks for the structure another builds


class ByteLRU:
    """Least recently used cache holding at most ``max_bytes`` (by ``nbytes_of``),
    always keeping the newest entry."""

    def __init__(self, max_bytes: int, nbytes_of=lambda v: 1):
        self.max_bytes = int(max_bytes)
        self.nbytes_of = nbytes_of
        self._lock = threading.Lock()
        self._entries: OrderedDict = OrderedDict()

    def get(self, key):
        with self._lock:
            v = self._entries.get(key)
            if v is not None:
                self._entries.move_to_end(key)
            return v

    def put(self, key, value) -> None:
        with self._lock:
            self._entries[key] = value
            self._entries.move_to_end(key)
            total = sum(self.nbytes_of(v) for v in self._entries.values())
            while total > self.max_bytes and len(self._entries) > 1:
                _, old = self._entries.popitem(last=False)
                total -= self.nbytes_of(old)

    def __contains__(self, key) -> bool:
        return key in self._entries

    def __len__(self) -> int:
        return len(self._entries)


def fetch_or_build(redis, spec: dict, scene, cache: ByteLRU, leases, on_build=None):
    """The structure of ``spec`` -> ``(structure, built, build_s)``.

    ``on_build()`` is called by the one worker that builds, before it builds."""
    from core.accel.serialize import CorruptStructure, structure_from_bytes, structure_to_bytes
    from core.accel.structure import build_accel

    keys = spec["keys"]
    key, lock = keys["structure"], keys["structure_lock"]
    s = cache.get(key)
    if s is not None:
        return s, False, 0.0
    ttl_s = float(spec["lease_s"])
    token = secrets.token_hex(8)
    release = redis.register_script(RELEASE_LUA)
    while True:
        data = redis.get(key)
        if data is not None:
            try:
                s = structure_from_bytes(data)
                if s.scene_hash != spec["content_hash"] or s.kind != spec["kind"]:
                    raise CorruptStructure(f"entry holds {s.kind} of scene {s.scene_hash}")
                if s.params != spec["params"]:  # the header carries the build parameters
                    raise CorruptStructure(f"entry was built with {s.params}, not {spec['params']}")
            except CorruptStructure as err:
                log.warning("structure %s is corrupt or foreign (%s): dropping and rebuilding", key, err)
                redis.delete(key)
            else:
                cache.put(key, s)
                return s, False, 0.0
        if redis.set(lock, token, nx=True, px=max(1, int(ttl_s * 1000))):
            try:
                with leases.hold(redis, lock, ttl_s):
                    if redis.exists(key):  # written while we took the lock
                        continue
                    if on_build is not None:
                        on_build()
                    t0 = time.perf_counter()
                    s = build_accel(scene, spec["kind"], **spec["params"])
                    build_s = time.perf_counter() - t0
                    redis.set(key, structure_to_bytes(s), ex=int(spec["structure_ttl_s"]))
            finally:
                release(keys=[lock], args=[token])
            cache.put(key, s)
            return s, True, build_s
        time.sleep(_POLL_S)
