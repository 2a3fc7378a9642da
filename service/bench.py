"""Parallel efficiency of the embedded service: the same render on an
embedded service with 1 thread and with N.

    python -m service.bench [--dir ../shared/spd] [--scenes teapot,balls] [--threads N] [--repeats 5]

Two ``adagrid serve`` processes (no Redis: the embedded executor,
``ADAGRID_THREADS`` 1 and N, each on a free port of 127.0.0.1) get the same
upload over HTTP; after a first render that builds the accel in each, every
pair renders the scene's own 512 x 512 view (64-pixel tiles, ``center`` and
``corners``) on both, alternating ``core.bench``'s BEST_OF times, and takes
each side's fastest render (``timings.total_s``: request to stitched PNG,
as the service measures it; core.bench.best_of_alternating).  The table
gives the median of t(1) / t(N) over the pairs (core.bench.speedup_table).
The client is this process, not the services': a client in the service's
process (FastAPI's TestClient) spends ~3 ms of CPU per request, which a
render on every core pays and a render on one core does not.  It lives
beside the service because it runs one (core may not import service).
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import time
from contextlib import ExitStack
from pathlib import Path

#: Status polling interval: a poll takes CPU from the tracing (at 2 ms it cost
#: 2 threads a fifth of their speedup), and total_s does not depend on it.
POLL_S = 0.05
#: Seconds a service is given to answer its first health check.
START_S = 60.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _service(stack: ExitStack, threads: int):
    """An ``adagrid serve`` process with ``threads`` tracing threads, and an
    httpx client for it; both closed with ``stack``."""
    import httpx

    port = _free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("ADAGRID_")}
    env["ADAGRID_THREADS"] = str(threads)
    proc = subprocess.Popen([sys.executable, "-m", "core.cli", "serve", "--port", str(port)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    stack.callback(proc.wait, 30)
    stack.callback(proc.terminate)
    client = stack.enter_context(httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=600))
    deadline = time.monotonic() + START_S
    while True:
        try:
            if client.get("/v1/live").status_code == 200:
                return client
        except httpx.TransportError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"adagrid serve with {threads} threads did not start (exit code {proc.poll()})")
        time.sleep(0.2)


def _render(client, sid: str, body: dict) -> float:
    rid = client.post(f"/v1/scenes/{sid}/renders", json=body).json()["render_id"]
    while True:
        time.sleep(POLL_S)
        state = client.get(f"/v1/renders/{rid}").json()
        if state["status"] in ("done", "failed", "cancelled"):
            if state["status"] != "done":
                raise RuntimeError(f"render {rid} {state['status']}: {state.get('error')}")
            return float(state["timings"]["total_s"])  # created -> finished: not the polling's


def main(argv=None) -> int:
    from core.bench import BEST_OF, SAMPLINGS, best_of_alternating, speedup_row, speedup_table

    ap = argparse.ArgumentParser(prog="python -m service.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--dir", default="../shared/spd")
    ap.add_argument("--scenes", default="teapot,balls,tetra")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--tile", type=int, default=64)
    args = ap.parse_args(argv)
    rows = []
    with ExitStack() as stack:
        clients = {n: _service(stack, n) for n in (1, args.threads)}
        for name in args.scenes.split(","):
            data = (Path(args.dir) / f"{name}.nff").read_bytes()
            sids = {n: c.post(f"/v1/scenes?filename={name}.nff", content=data).json()["scene_id"]
                    for n, c in clients.items()}
            for sampling in SAMPLINGS:
                body = {"sampling": sampling, "tile_size": args.tile}
                for n, c in clients.items():
                    _render(c, sids[n], body)  # build the accel, compile the kernels
                runs = {n: (lambda c=c, sid=sids[n]: _render(c, sid, body)) for n, c in clients.items()}
                pairs = [(took[1], took[args.threads]) for took in best_of_alternating(runs, args.repeats, BEST_OF)]
                rows.append(speedup_row(f"embedded service {name} {sampling}, {args.tile}px tiles", pairs, args.threads))
                print(f"  {name} {sampling}: done", file=sys.stderr, flush=True)
    print(speedup_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
