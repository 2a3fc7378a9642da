"""Scenario 4: Redis SIGKILLed in the middle of a render and restarted on its
port WITHOUT persistence (it comes back empty): health says 503 while Redis
is down, the workers stay alive and register again (health ok with every
worker within a bound), the lost render reads "failed" with a reason saying
Redis lost it from the API process that accepted it (never a 404), and a
render asked for afterwards (the scene uploaded again: it went with Redis)
finishes byte-identical to ``adagrid render``."""

from __future__ import annotations

import time

from tests.reliability.conftest import RECOVER_S, SLOW, flake_nff, record, render_body, rounds

APPENDONLY = False
DATA = flake_nff(3)
BODY = render_body(**SLOW)
FAULT = "Redis SIGKILLed mid-render, restarted empty (no persistence)"


def test_a_redis_restart_without_persistence_fails_the_lost_render_and_serves_the_next(stack, reference):
    ref = reference(DATA, SLOW["accel"], SLOW["width"], SLOW["height"])
    for _ in rounds(1):
        sid = stack.upload(DATA)
        rid = stack.submit(sid, BODY)
        stack.wait_progress(rid)
        killed = stack.redis_outage(rid, FAULT)

        lost = stack.wait_final(rid, RECOVER_S)  # from the API that accepted it; never a 404
        record(FAULT, "lost render reads failed", time.monotonic() - killed)
        assert lost["status"] == "failed", lost
        assert "redis" in (lost["error"] or "").lower() and "lost" in lost["error"].lower(), lost

        stack.wait_health("ok", RECOVER_S, workers=stack.names)
        record(FAULT, "health ok, every worker registered again", time.monotonic() - killed)
        assert all(stack.workers.alive(n) for n in stack.names), "a worker died of the outage"

        assert stack.upload(DATA) == sid  # the same id: the scene's bytes and camera
        again = stack.submit(sid, BODY)
        final = stack.wait_final(again, RECOVER_S)
        record(FAULT, "next render done", time.monotonic() - killed)
        assert final["status"] == "done" and final["tiles_done"] == final["tiles_total"], final
        assert stack.png(again) == ref
