"""The accel cache's key and the embedded in-memory LRU."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import pytest

from core.accel.layout import FORMAT_VERSION
from core.errors import Cancelled
from service.cache import AccelCache, accel_key
from tests.worker.conftest import wait_for


def test_key_is_canonical_in_params_and_names_what_it_must():
    a = accel_key("abc", "adaptive", {"f": 2.0, "m": 0.1})
    assert a == accel_key("abc", "adaptive", {"m": 0.1, "f": 2.0})
    assert a != accel_key("abc", "adaptive", {"f": 1.5, "m": 0.1})
    assert a != accel_key("abd", "adaptive", {"f": 2.0, "m": 0.1})
    assert a != accel_key("abc", "regular", {"f": 2.0, "m": 0.1})
    assert a.startswith("abc-adaptive-") and a.endswith(f"-v{FORMAT_VERSION}")


def _s(nbytes):
    return SimpleNamespace(nbytes=nbytes)


def test_lru_drops_least_recently_used_past_the_byte_budget():
    cache = AccelCache(max_bytes=250)
    for key in "abc":
        cache.put(key, _s(100))
    assert cache.get("a") is None and cache.get("b") is not None  # a dropped; b now most recent
    cache.put("d", _s(100))
    assert cache.get("c") is None and cache.get("b") is not None and cache.get("d") is not None
    cache.put("huge", _s(10_000))  # over budget alone: kept, everything else dropped
    assert len(cache) == 1 and cache.get("huge") is not None


def test_concurrent_misses_build_once():
    cache = AccelCache(max_bytes=10**9)
    calls = []

    def build(cancelled):
        calls.append(1)
        time.sleep(0.05)
        return _s(1)

    results = []
    threads = [threading.Thread(target=lambda: results.append(cache.get_or_build("k", build))) for _ in range(8)]
    [t.start() for t in threads]
    [t.join() for t in threads]
    assert len(calls) == 1 and cache.builds == 1
    assert sorted(built for _, built, _ in results) == [False] * 7 + [True]
    assert len({id(s) for s, _, _ in results}) == 1


def test_a_build_stops_only_when_no_waiting_caller_wants_it():
    cache = AccelCache(max_bytes=10**9)
    started, release = threading.Event(), threading.Event()
    want = {"a": True, "b": True}
    seen = []

    def build(cancelled):
        started.set()
        release.wait(30)
        seen.append(cancelled())
        want["b"] = False
        seen.append(cancelled())
        if cancelled():
            raise Cancelled("stopped")
        return _s(1)

    out = {}

    def call(name):
        try:
            out[name] = cache.get_or_build("k", build, wanted=lambda: want[name])
        except Cancelled as err:
            out[name] = err

    a = threading.Thread(target=call, args=("a",))
    a.start()
    assert started.wait(30)
    b = threading.Thread(target=call, args=("b",))
    b.start()
    assert wait_for(lambda: cache.busy("k") == 2, 30.0)
    want["a"] = False  # the builder's own caller is cancelled; b still waits for the accel
    release.set()
    a.join(30)
    b.join(30)
    assert seen == [False, True]  # b wanted it, then nobody did
    assert isinstance(out["a"], Cancelled)
    assert isinstance(out["b"], Cancelled)  # b, cancelled too, does not build it anew
    assert cache.get("k") is None and cache.builds == 0 and cache.busy("k") == 0


def test_a_waiter_that_still_wants_it_builds_after_a_stopped_build():
    cache = AccelCache(max_bytes=10**9)
    calls = []

    def stopped(cancelled):
        calls.append("stopped")
        raise Cancelled("stopped")

    with pytest.raises(Cancelled):
        cache.get_or_build("k", stopped, wanted=lambda: True)
    s, built, _ = cache.get_or_build("k", lambda cancelled: calls.append("built") or _s(1))
    assert built and cache.get("k") is s and calls == ["stopped", "built"] and cache.busy("k") == 0

