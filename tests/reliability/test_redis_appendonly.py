"""Scenario 3: Redis SIGKILLed in the middle of a render and restarted on its
port WITH its append-only file (fsynced on every write, so it loses
nothing): health says 503 while Redis is down, the workers ride the outage
out (same processes, registered again) and the render finishes, byte-identical
to ``adagrid render``."""

from __future__ import annotations

import time

from tests.reliability.conftest import RECOVER_S, SLOW, flake_nff, record, render_body, rounds

APPENDONLY = True  #: the module's Redis: --appendonly yes --appendfsync always
DATA = flake_nff(3)
BODY = render_body(**SLOW)
FAULT = "Redis SIGKILLed mid-render, restarted with its append-only file"


def test_a_redis_restart_with_appendonly_loses_no_render(stack, reference):
    sid = stack.upload(DATA)
    ref = reference(DATA, SLOW["accel"], SLOW["width"], SLOW["height"])
    for _ in rounds(1):
        rid = stack.submit(sid, BODY)
        stack.wait_progress(rid)
        killed = stack.redis_outage(rid, FAULT)
        stack.wait_health("ok", RECOVER_S, workers=stack.names)
        record(FAULT, "health ok, every worker listed", time.monotonic() - killed)
        final = stack.wait_final(rid, RECOVER_S)
        record(FAULT, "render done", time.monotonic() - killed)
        assert final["status"] == "done" and final["tiles_done"] == final["tiles_total"], final
        assert stack.png(rid) == ref
        assert all(stack.workers.alive(n) for n in stack.names), "a worker died of the outage"
