"""The accel cache: built acceleration structures by scene hash, accel
kind, build parameters and accel format version.

``accel_key`` names an entry (the same name in memory and in Redis, where
workers keep the serialized bytes: ``core.accel.serialize``, a header with
version, dtype/shape table and checksum; never pickle).  ``AccelCache``
is the embedded executor's in-memory cache: least recently used entries are
dropped past a byte budget, and concurrent renders of a new scene wait for
one build instead of building it each; the build stops once none of them
wants it any more (every one cancelled).
"""

from __future__ import annotations

import hashlib
import json
import threading
import time

from core import FORMAT_VERSION, Cancelled
from worker.protocol import LRU


def accel_key(scene_id: str, kind: str, params: dict) -> str:
    """``{scene_id}-{kind}-{hash of params}-v{FORMAT_VERSION}``.  ``params``
    must be complete (defaults filled), so leaving a default out and giving it
    explicitly name the same accel."""
    canon = json.dumps({k: params[k] for k in sorted(params)}, separators=(",", ":"), default=float)
    digest = hashlib.sha256(canon.encode()).hexdigest()[:16]
    return f"{scene_id}-{kind}-{digest}-v{FORMAT_VERSION}"


class AccelCache:
    """In-memory LRU of built accels, at most ``max_bytes`` of arrays.

    ``get_or_build(key, build)`` returns ``(accel, built, build_s)``: the
    cached accel (built False, 0.0), or the result of ``build(cancelled)``
    run by exactly one caller per key while other callers for that key wait.
    A caller may say whether it still wants the accel (``wanted``, a
    callable taking nothing): the build's ``cancelled()`` is true once no
    caller waiting on the key wants it, and a caller that no longer wants it
    gets core.errors.Cancelled rather than building it anew.

    Beside each accel it keeps the seconds its build took and the owners
    that have had it (``own``): the bookkeeping from which
    ``service.store.render_public`` tells each tenant only about its own use
    of the cache (issue 16, item 5).  An entry dropped and built again starts
    with its builder's owner alone."""

    def __init__(self, max_bytes: int):
        self.max_bytes = int(max_bytes)
        self._lock = threading.Lock()
        self._entries = LRU(self.max_bytes, lambda s: s.nbytes)  #: key -> accel
        self._building: dict[str, threading.Lock] = {}
        self._wanted: dict[str, list] = {}  # key -> ``wanted`` of every caller waiting on it, the builder's too
        self._paid: dict[str, tuple[float, set[str]]] = {}  # key -> (build seconds, owners that had it)
        self.builds = 0  #: builds run, for tests and health

    def get(self, key: str):
        return self._entries.get(key)

    def put(self, key: str, accel, build_s: float = 0.0, owner: str | None = None) -> None:
        """Cache an accel that took ``build_s`` seconds to build for ``owner``."""
        with self._lock:
            self._paid[key] = (float(build_s), set() if owner is None else {owner})
            for old_key, _ in self._entries.put(key, accel):  # the newest stays, even alone over budget
                self._paid.pop(old_key, None)

    def own(self, key: str, owner: str) -> tuple[bool, float]:
        """Record that ``owner`` has had the accel ``key``: ``(new, build_s)``,
        new when ``owner`` had not had it before, build_s the seconds its build
        took (an entry dropped meanwhile is new to everyone, at 0.0 s)."""
        with self._lock:
            build_s, owners = self._paid.get(key, (0.0, set()))
            new = owner not in owners
            owners.add(owner)
            return new, build_s

    def owned(self, key: str, owner: str):
        """The cached accel ``key`` if ``owner`` has had it, else None: a
        look that records nothing (the accel route's, which must not tell
        a tenant that another tenant built an accel again after it was dropped)."""
        with self._lock:
            paid = self._paid.get(key)
            return self._entries.peek(key) if paid is not None and owner in paid[1] else None

    def get_or_build(self, key: str, build, owner: str | None = None, wanted=lambda: True):
        # ``owner``: whose render builds, recorded as the accel appears
        # (a waiter of the same owner must not count as its first use).
        s = self.get(key)
        if s is not None:
            return s, False, 0.0
        with self._lock:
            key_lock = self._building.setdefault(key, threading.Lock())
            self._wanted.setdefault(key, []).append(wanted)
        try:
            with key_lock:
                s = self.get(key)
                if s is not None:  # built by the caller we waited for
                    return s, False, 0.0
                if not wanted():  # the build waited for stopped, and this caller is cancelled too
                    raise Cancelled(f"cancelled while waiting for accel {key}")
                t0 = time.perf_counter()
                s = build(lambda: self._unwanted(key))
                seconds = time.perf_counter() - t0
                self.put(key, s, seconds, owner)
                with self._lock:
                    self.builds += 1
                    self._building.pop(key, None)
                return s, True, seconds
        finally:
            with self._lock:
                waiting = self._wanted[key]
                waiting.remove(wanted)
                if not waiting:
                    del self._wanted[key]

    def busy(self, key: str) -> int:
        """Callers building ``key`` or waiting for its build."""
        with self._lock:
            return len(self._wanted.get(key, ()))

    def _unwanted(self, key: str) -> bool:
        """No caller waiting on ``key``, the builder included, still wants it."""
        with self._lock:
            waiting = list(self._wanted.get(key, ()))
        return not any(w() for w in waiting)

    def __len__(self) -> int:
        return len(self._entries)
