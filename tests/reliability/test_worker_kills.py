"""Scenario 1: workers SIGKILLed while renders run, in the middle of a tile,
and restarted under the same ``--name``, round after round: every render
finishes byte-identical to ``adagrid render``, and health says ok while a
worker is left and 503 while none is."""

from __future__ import annotations

import time

from tests.reliability.conftest import (FRESH_S, NO_WORKER_S, RECOVER_S, SLOW, TERMINAL, flake_nff, record, render_body,
                                       rounds)
from tests.worker.conftest import Workers, wait_for

DATA = flake_nff(3)
BODY = render_body(**SLOW)


def test_a_worker_killed_mid_tile_and_restarted_under_its_name_each_round(stack, reference):
    sid = stack.upload(DATA)
    ref = reference(DATA, SLOW["accel"], SLOW["width"], SLOW["height"])
    redis = stack.redis.client()
    for i in rounds(3):
        victim, other = ("w1", "w2") if i % 2 == 0 else ("w2", "w1")
        rid = stack.submit(sid, BODY)
        stack.wait_progress(rid)
        tile = stack.kill_holding_a_tile(rid, victim)
        killed = time.monotonic()
        was_done = redis.sismember(stack.key("render", rid, "done"), tile)
        code, health = stack.health()  # the other worker can still finish it
        assert code == 200 and Workers.name(other) in health["workers"]["names"], health

        stack.workers.start(victim)  # the same --name takes over from the killed worker's record
        if not was_done:
            assert wait_for(lambda: redis.sismember(stack.key("render", rid, "done"), tile), RECOVER_S, 0.01)
            record("worker SIGKILLed mid-tile, restarted under its --name", "its tile traced again",
                   time.monotonic() - killed)
        final = stack.wait_final(rid)
        record("worker SIGKILLed mid-tile, restarted under its --name", "render done", time.monotonic() - killed)
        assert final["status"] == "done" and final["tiles_done"] == final["tiles_total"] == 256, final
        if not was_done:  # the kill caught the tile half traced: the watchdog ran it again
            assert int(redis.hget(stack.key("render", rid, "attempts"), tile) or 0) >= 1
        assert stack.png(rid) == ref
        stack.workers.wait_ready([victim])  # (its start loads the kernels: bounded by WORKER_START_S)
        stack.wait_health("ok", RECOVER_S, workers=("w1", "w2"))
        record("worker SIGKILLed mid-tile, restarted under its --name", "health lists it again",
               time.monotonic() - killed)
        assert stack.workers.alive(victim) and stack.workers.alive(other)


def test_every_worker_killed_health_says_so_and_the_render_waits_for_their_restart(stack, reference):
    sid = stack.upload(DATA)
    ref = reference(DATA, SLOW["accel"], SLOW["width"], SLOW["height"])
    for _ in rounds(1):
        rid = stack.submit(sid, BODY)
        stack.wait_progress(rid)
        stack.workers.kill("w1")
        stack.workers.kill("w2")
        killed = time.monotonic()
        # Nothing can render now: 503 once the heartbeats are older than ADAGRID_WORKER_FRESH_S.
        degraded = stack.wait_health("degraded", FRESH_S + 10)
        record("every worker SIGKILLed", "health 503", degraded)
        _, health = stack.health()
        assert health["workers"]["count"] == 0 and health["redis"]["reachable"], health
        body = stack.status(rid)
        assert body["status"] not in TERMINAL or time.monotonic() - killed > NO_WORKER_S, body  # it waits

        stack.workers.start("w1")
        stack.workers.start("w2")
        stack.workers.wait_ready(["w1", "w2"])
        final = stack.wait_final(rid)
        record("every worker SIGKILLed, both restarted at once", "render done", time.monotonic() - killed)
        assert final["status"] == "done", final
        assert stack.png(rid) == ref
        stack.wait_health("ok", RECOVER_S, workers=("w1", "w2"))
