"""Scenarios 5 and 6, load without faults: 50 concurrent small renders of
several scenes, views and accels, twice, every one byte-identical to
``adagrid render`` with the API's memory flat from the first round to the
second; and a flood of concurrent uploads of big non-convex polygons, during
which health and liveness answer each request within 1 s and nothing
answers 5xx (429 with Retry-After is the flood's answer)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import httpx

from tests.reliability.conftest import RECOVER_S, flake_nff, note, render_body, rounds
from tests.service.conftest import OTHER_SCENE, SCENE

#: Scenes (two views of one of them: two scene ids) and the accel each renders with.
VIEWS = [
    (SCENE, "adaptive"),
    (SCENE.replace(b"from 0 -6 2", b"from 3 -5 2.5"), "bvh"),
    (OTHER_SCENE, "regular"),
    (flake_nff(1), "adaptive"),
    (flake_nff(2), "regular"),
]
SIZE, TILE = 64, 16  #: 16 tiles a render
CONCURRENT = 50
RSS_GROWTH_KB = 16 * 1024  #: "flat": later rounds of 50 add less than this to the API's VmRSS after the first

FLOOD = 45  #: concurrent uploads
POLYGON = 4000  #: vertices of each upload's polygon: under ADAGRID_MAX_POLYGON_VERTICES (4,096)
RESPONSE_S = 1.0  #: health and live answer each request within this, whatever the uploads do


def test_fifty_concurrent_renders_twice_identical_with_the_api_memory_flat(stack, reference):
    refs = [reference(data, accel, SIZE, SIZE) for data, accel in VIEWS]
    sids = [stack.upload(data) for data, _ in VIEWS]
    which = [i % len(VIEWS) for i in range(CONCURRENT)]

    def one_round() -> float:
        t0 = time.monotonic()
        with ThreadPoolExecutor(10) as pool:  # the 50 requests arrive together
            rids = list(pool.map(lambda k: stack.submit(sids[k], render_body(VIEWS[k][1], SIZE, SIZE, TILE)), which))
        finals = [stack.wait_final(rid, RECOVER_S) for rid in rids]
        took = time.monotonic() - t0
        for k, rid, final in zip(which, rids, finals):
            assert final["status"] == "done" and final["tiles_done"] == final["tiles_total"] == 16, final
            assert stack.png(rid) == refs[k], f"render {rid} of view {k} differs from adagrid render"
        return took

    rss = [stack.api.rss_kb()]
    for _ in rounds(2):
        took = one_round()
        rss.append(stack.api.rss_kb())
        note(f"{CONCURRENT} concurrent {SIZE}x{SIZE} renders all done and identical in {took:.2f} s")
    note(f"API VmRSS before, then after each round of {CONCURRENT} (MiB): {[round(r / 1024, 1) for r in rss]}")
    assert max(rss[2:]) - rss[1] < RSS_GROWTH_KB, f"API memory grows from round to round (kB): {rss}"


def test_an_upload_flood_never_holds_health_or_liveness(stack):
    """The flood runs in a process of its own (tests/reliability/flood.py);
    this process only probes, each probe timed on its own."""
    for i in rounds(1):
        probes: list[tuple[str, int, float]] = []  # (path, status, seconds)
        cmd = [sys.executable, "-m", "tests.reliability.flood", stack.api.url, str(FLOOD), str(POLYGON), str(i * FLOOD)]
        flood = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
        with httpx.Client(base_url=stack.api.url, timeout=30) as client:
            while flood.poll() is None:
                for path in ("/v1/health", "/v1/live"):
                    t0 = time.monotonic()
                    status = client.get(path).status_code
                    probes.append((path, status, time.monotonic() - t0))
                time.sleep(0.05)
        out, _ = flood.communicate(timeout=30)
        assert flood.returncode == 0, f"the flood process failed: {out}"
        result = json.loads(out)

        answers = result["answers"]
        assert result["final"] == [201] * FLOOD, f"every upload ends accepted (new scenes): {result['final']}"
        assert not [s for s in answers if s >= 500], f"5xx answers to uploads: {sorted(set(answers))}"
        slowest = {path: max((s for p, _, s in probes if p == path), default=0.0)
                   for path in ("/v1/health", "/v1/live")}
        note(f"{FLOOD} concurrent uploads of {POLYGON}-vertex polygons all accepted in {result['seconds']:.2f} s "
             f"({answers.count(429)} answers 429 on the way); {len(probes)} probes, slowest health "
             f"{slowest['/v1/health']:.3f} s, slowest live {slowest['/v1/live']:.3f} s")
        assert len(probes) >= 10, f"the probes did not overlap the flood: {probes}"
        for path, status, seconds in probes:
            assert status == 200, f"{path} answered {status} during the flood (the workers were idle and alive)"
            assert seconds < RESPONSE_S, f"{path} took {seconds:.2f} s during the flood"
