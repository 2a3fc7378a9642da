"""The upload flood of the reliability suite, as a process of its own (so
that its threads never delay the test's probes of health and liveness):

    python -m tests.reliability.flood API_URL UPLOADS VERTICES [FIRST_SEED]

uploads UPLOADS different scenes at once (seeds FIRST_SEED, FIRST_SEED + 1,
...), each one non-convex polygon of VERTICES vertices, each again after Retry-After while it answers 429 (as a
polite client does), and prints a JSON object: ``final``, the last status of
each upload, ``answers``, every status received (retries included), and
``seconds``, the flood's wall time."""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import httpx

GIVE_UP_S = 60.0  #: an upload still refused after this long counts as refused


def spiral_nff(k: int, seed: int) -> bytes:
    """A thick spiral, a non-convex polygon of ``k`` vertices (k even), in
    front of the camera; ``seed`` moves it a little so that every upload is
    another scene."""
    half, outer, inner = k // 2, [], []
    for j in range(half):
        t = 6 * math.pi * j / half
        r = 0.2 + 0.05 * t + 1e-6 * seed
        outer.append(f"{r * math.cos(t):.9f} {r * math.sin(t):.9f} 0")
        inner.append(f"{(r - 0.06) * math.cos(t):.9f} {(r - 0.06) * math.sin(t):.9f} 0")
    head = ["v", "from 0 0 5", "at 0 0 0", "up 0 1 0", "angle 40", "hither 0.01", "resolution 32 32",
            "b 0.1 0.2 0.3", "l 0 0 6", "f 0.8 0.8 0.8 0.7 0.3 20 0 1", f"p {2 * half}"]
    return ("\n".join(head + outer + inner[::-1]) + "\n").encode()


def flood(url: str, uploads: int, vertices: int, first_seed: int = 0) -> dict:
    scenes = [spiral_nff(vertices, first_seed + i) for i in range(uploads)]
    answers, lock = [], threading.Lock()
    start = threading.Barrier(uploads)

    def upload(data: bytes) -> int:
        with httpx.Client(base_url=url, timeout=GIVE_UP_S) as client:
            start.wait()
            deadline = time.monotonic() + GIVE_UP_S
            while True:
                status = client.post("/v1/scenes", params={"filename": "flood.nff"}, content=data)
                with lock:
                    answers.append(status.status_code)
                if status.status_code != 429 or time.monotonic() > deadline:
                    return status.status_code
                time.sleep(float(status.headers.get("Retry-After", "1")))

    t0 = time.monotonic()
    with ThreadPoolExecutor(uploads) as pool:
        final = list(pool.map(upload, scenes))
    return {"final": final, "answers": answers, "seconds": time.monotonic() - t0}


if __name__ == "__main__":
    url, uploads, vertices = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    print(json.dumps(flood(url, uploads, vertices, int(sys.argv[4]) if len(sys.argv) > 4 else 0)))
