"""``adagrid serve`` stops within seconds of SIGTERM, exit code 0: idle, and
while an upload triangulates a huge polygon and an embedded render traces
(issue 16, item 11: it ignored SIGTERM during a triangulation)."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import httpx
import pytest

from tests.service.conftest import SCENE
from tests.worker.conftest import WORKER_START_S, wait_for

EXIT_WITHIN_S = 10.0  #: SIGTERM to exit, the bound asserted (grace 3 s, the default)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _star(k: int) -> bytes:
    """NFF of one non-convex polygon of k vertices (a star): ear clipping takes ~k^2."""
    lines = ["v", "from 0 -4 0", "at 0 0 0", "up 0 0 1", "angle 40", "hither 0.01", "resolution 16 16",
             "l 0 -4 4", "f 0.8 0.8 0.8 1 0 0 0 1", f"p {k}"]
    for i in range(k):
        r = 1.0 if i % 2 == 0 else 0.5
        a = 2.0 * math.pi * i / k
        lines.append(f"{r * math.cos(a):.9f} 0 {r * math.sin(a):.9f}")
    return ("\n".join(lines) + "\n").encode()


@pytest.fixture
def serve(tmp_path):
    """Start ``adagrid serve`` (embedded, one tile thread, one upload at a time,
    polygons of any size); yields (process, base URL)."""
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("ADAGRID_")}
    env.update(ADAGRID_THREADS="1", ADAGRID_MAX_PARALLEL_UPLOADS="1", ADAGRID_MAX_POLYGON_VERTICES="1000000")
    log = open(tmp_path / "serve.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "core.cli", "serve", "--port", str(port)], env=env,
                            stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"

    def up():
        try:
            return httpx.get(f"{base}/v1/live", timeout=1.0).status_code == 200
        except httpx.HTTPError:
            assert proc.poll() is None, (tmp_path / "serve.log").read_text()
            return False

    try:
        assert wait_for(up, WORKER_START_S, every_s=0.1), (tmp_path / "serve.log").read_text()
        yield proc, base
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        log.close()


def _stop(proc) -> tuple[int, float]:
    """SIGTERM; (exit code, seconds to exit).  A process still running past
    the bound is killed, and the test fails on the -9."""
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    try:
        code = proc.wait(EXIT_WITHIN_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        code = proc.wait(10)
    return code, time.monotonic() - t0


def test_an_idle_server_exits_at_once_with_code_0(serve):
    proc, _ = serve
    code, seconds = _stop(proc)
    assert code == 0, code  # uvicorn re-raised SIGTERM under the default handler: -15
    assert seconds < EXIT_WITHIN_S, seconds


def test_sigterm_during_a_triangulation_and_a_render_exits_within_the_bound(serve):
    proc, base = serve
    with httpx.Client(base_url=base, timeout=30.0) as http:
        sid = http.post("/v1/scenes?filename=s.nff", content=SCENE).json()["scene_id"]
        # A render that traces for minutes on one thread (its kernels may compile first).
        resp = http.post(f"/v1/scenes/{sid}/renders", json={"camera": {"width": 4000, "height": 4000},
                                                            "sampling": "corners", "samples": 16})
        assert resp.status_code == 202, resp.text
        rid = resp.json()["render_id"]
        assert wait_for(lambda: http.get(f"/v1/renders/{rid}").json()["status"] == "tracing", WORKER_START_S,
                        every_s=0.1)

    # An upload whose 60,000-vertex polygon triangulates for minutes; it holds
    # the only upload slot, so a small upload answers 429 while it is read and parsed.
    star = _star(60_000)
    outcome = {}

    def upload():
        try:
            # A probe below may hold the slot for a moment when the big upload
            # arrives: it then answers 429 too, and tries again.
            while True:
                outcome["status"] = httpx.post(f"{base}/v1/scenes?filename=star.nff", content=star,
                                               timeout=600.0).status_code
                if outcome["status"] != 429:
                    break
                time.sleep(0.05)
        except httpx.HTTPError as err:
            outcome["error"] = err

    threading.Thread(target=upload, daemon=True).start()
    busy = lambda: httpx.post(f"{base}/v1/scenes?filename=s.nff", content=SCENE, timeout=10.0).status_code == 429
    assert wait_for(busy, 60.0, every_s=0.1), outcome
    with httpx.Client(base_url=base, timeout=10.0) as http:
        assert http.get(f"/v1/renders/{rid}").json()["status"] == "tracing"  # both still running

    code, seconds = _stop(proc)
    assert code == 0, code
    assert seconds < EXIT_WITHIN_S, seconds
    # The triangulation never finished: uvicorn cut the request off after the grace
    # (its own plain 500 when the app had not answered yet) or the exit closed the connection.
    assert outcome.get("status") not in (200, 201), outcome
