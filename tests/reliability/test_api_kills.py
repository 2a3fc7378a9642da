"""Scenario 2: the API SIGKILLed in the middle of a render and restarted (on
its port, as a supervisor would): the render finishes and reads done, with
the CLI's PNG, from the new API process; in every other round a worker dies
in the tile it holds while the API is down, so that the new process's
watchdog has to find the lost tile."""

from __future__ import annotations

import time

import httpx

from tests.reliability.conftest import RECOVER_S, SLOW, flake_nff, record, render_body, rounds

DATA = flake_nff(3)
BODY = render_body(**SLOW)


def test_the_api_killed_mid_render_and_restarted_serves_the_finished_render(stack, reference):
    sid = stack.upload(DATA)
    ref = reference(DATA, SLOW["accel"], SLOW["width"], SLOW["height"])
    for i in rounds(2):
        rid = stack.submit(sid, BODY)
        stack.wait_progress(rid)
        stack.api.kill()
        killed = time.monotonic()
        try:
            stack.get("/v1/live", timeout=2)
            raise AssertionError("the killed API still answers")
        except httpx.TransportError:
            pass
        fault = "API SIGKILLed mid-render, restarted"
        if i % 2 == 1:
            stack.kill_holding_a_tile(rid, "w1")  # while no watchdog runs
            stack.workers.start("w1")
            fault = "API and a tile's worker SIGKILLed mid-render, both restarted"
        stack.api.start()
        record(fault, "API answers again", time.monotonic() - killed)
        final = stack.wait_final(rid)
        record(fault, "render done, read from the new API", time.monotonic() - killed)
        assert final["status"] == "done" and final["tiles_done"] == final["tiles_total"], final
        assert stack.png(rid) == ref
        stack.workers.wait_ready(["w1", "w2"])
        stack.wait_health("ok", RECOVER_S, workers=("w1", "w2"))
