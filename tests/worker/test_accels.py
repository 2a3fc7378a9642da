"""The worker's accel cache against real Redis: one build per key across
workers, warm hits from memory, corrupt entries dropped and rebuilt."""

from __future__ import annotations

import threading

import pytest

import core
from core.accel.serialize import accel_from_bytes
from core.accel.factory import accel_params
from core.scene.io import load_scene_bytes
from tests.service.conftest import SCENE
from tests.worker.conftest import RUN_PREFIX, _redis_or_skip, drop_keys
from worker.lease import LeaseKeeper
from worker.protocol import LRU
from worker.accels import fetch_or_build

STRUCT = f"{RUN_PREFIX}struct"  #: this run's accel key


@pytest.fixture
def env(monkeypatch):
    redis = _redis_or_skip()
    scene = load_scene_bytes(SCENE, "s.nff")
    spec = {"scene_id": "upload-id", "content_hash": scene.content_hash(), "kind": "regular", "params": accel_params("regular"),
            "lease_s": 2.0, "accel_ttl_s": 60,
            "keys": {"accel": STRUCT, "accel_lock": f"{STRUCT}:lock"}}
    builds = []
    real = core.build_accel

    def counting_build(*args, **kwargs):
        builds.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(core, "build_accel", counting_build)  # the name worker.accels imports
    yield redis, scene, spec, builds
    drop_keys(redis, f"{STRUCT}*")


def test_concurrent_workers_build_once_and_share_the_bytes(env):
    redis, scene, spec, builds = env
    results = []
    barrier = threading.Barrier(4)

    def worker():  # each thread plays a worker with its own memory cache
        barrier.wait()
        results.append(fetch_or_build(redis, spec, scene, LRU(2**30, lambda s: s.nbytes), LeaseKeeper()))

    threads = [threading.Thread(target=worker) for _ in range(4)]
    [t.start() for t in threads]
    [t.join() for t in threads]
    assert len(builds) == 1
    assert sorted(built for _, built, _ in results) == [False, False, False, True]
    stored = accel_from_bytes(redis.get(STRUCT))
    assert stored.kind == "regular" and stored.scene_hash == spec["content_hash"]
    assert not redis.exists(f"{STRUCT}:lock")


def test_warm_worker_answers_from_memory_without_redis(env, monkeypatch):
    redis, scene, spec, builds = env
    cache = LRU(2**30, lambda s: s.nbytes)
    first, built, _ = fetch_or_build(redis, spec, scene, cache, LeaseKeeper())
    assert built

    def no_redis(*args, **kwargs):
        raise AssertionError("a warm worker must not go to Redis")

    monkeypatch.setattr(redis, "get", no_redis)
    second, built, build_s = fetch_or_build(redis, spec, scene, cache, LeaseKeeper())
    assert second is first and not built and build_s == 0.0


@pytest.mark.parametrize("blob", [b"not an accel", b"ADAGRID" + b"\x00" * 64])
def test_corrupt_entry_is_dropped_and_rebuilt(env, blob):
    redis, scene, spec, builds = env
    redis.set(STRUCT, blob)
    s, built, _ = fetch_or_build(redis, spec, scene, LRU(2**30, lambda s: s.nbytes), LeaseKeeper())
    assert built and len(builds) == 1 and s.kind == "regular"
    assert accel_from_bytes(redis.get(STRUCT)).scene_hash == spec["content_hash"]


def test_an_entry_built_with_other_parameters_is_rebuilt(env):
    """An accel copied over the key of another parameter set (say max_cells
    one more) is caught by the parameters its header carries, and rebuilt."""
    from core.accel.serialize import accel_to_bytes
    from core.accel.factory import build_accel as build

    redis, scene, spec, builds = env
    other = build(scene, "regular", **{**spec["params"], "max_cells": spec["params"]["max_cells"] + 1})
    redis.set(STRUCT, accel_to_bytes(other))
    before = len(builds)
    s, built, _ = fetch_or_build(redis, spec, scene, LRU(2**30, lambda s: s.nbytes), LeaseKeeper())
    assert built and len(builds) == before + 1 and s.params == spec["params"]
    assert accel_from_bytes(redis.get(STRUCT)).params == spec["params"]
