"""Parallel efficiency of the embedded service: the same render on an
embedded service with 1 thread and with N.

    python -m service.bench [--dir ../shared/spd] [--scenes teapot,balls] [--threads N] [--repeats 5]
    python -m service.bench --simulate [--dir ...] [--scenes ...] [--threads N]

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

``--simulate`` checks the executor's schedule (service.executor.work_units)
apart from the machine's noise: it times every tile of the same renders
alone on one thread (the best of BEST_OF), then hands the work units of 1
and of N threads, in order, to whichever simulated thread is free first,
each unit costing its tiles plus UNIT_S, and reports t(1) / t(N) of the
two finishing times.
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

#: Status polling interval.  A status request costs the service ~1-3 ms of CPU
#: on this 2-core VM (uvicorn, FastAPI, the state's model), which a render on
#: every core pays and a render on one core does not, and total_s does not
#: depend on it: polled every 50 ms, a 240 ms render on 2 threads would lose
#: ~2-3 % of its time to them (5 polls of ~2.5 ms, an estimate).
POLL_S = 0.2
#: Seconds a service is given to answer its first health check.
START_S = 60.0
#: ``--simulate``: the cost of one work unit beyond its tiles, in seconds (a
#: unit's Python under a contended interpreter lock, measured on 2 cores).
UNIT_S = 0.0004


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


def _finish_time(units, tile_s, threads: int) -> float:
    """When the last of ``units`` (lists of tile indices, handed out in order
    to whichever of ``threads`` is free first) is done, each costing its
    tiles' ``tile_s`` plus UNIT_S."""
    import heapq

    free = [0.0] * threads
    for unit in units:
        heapq.heappush(free, heapq.heappop(free) + sum(tile_s[i] for i in unit) + UNIT_S)
    return max(free)


def simulate_rows(name: str, path: Path, threads: int, tile: int) -> list[str]:
    """Table rows of the simulated schedule (``--simulate``) of one scene."""
    from core import RenderOptions, build_accel, load_scene, num_threads, render_tile, scene_camera, tile_rects
    from core.bench import BEST_OF, SAMPLINGS, seconds
    from service.executor import work_units

    scene = load_scene(path)
    accel = build_accel(scene, "adaptive")
    camera = scene_camera(scene)
    rects = tile_rects(camera.width, camera.height, tile)
    rows = []
    with num_threads(1):
        for sampling in SAMPLINGS:
            options = RenderOptions(sampling=sampling)
            render_tile(scene, accel, camera, *rects[0], options)  # compile
            tile_s = [min(seconds(lambda r=rect: render_tile(scene, accel, camera, *r, options))[0] for _ in range(BEST_OF))
                      for rect in rects]
            one, many = work_units(rects, 1), work_units(rects, threads)
            ratio = _finish_time(one, tile_s, 1) / _finish_time(many, tile_s, threads)
            rows.append(f"| {name} {sampling}, {tile}px tiles | {sum(tile_s) * 1e3:.0f} | {len(one)} / {len(many)} | "
                        f"{threads} | {ratio:.2f}x |")
    return rows


def main(argv=None) -> int:
    from core.bench import BEST_OF, SAMPLINGS, best_of_alternating, speedup_row, speedup_table

    ap = argparse.ArgumentParser(prog="python -m service.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--dir", default="../shared/spd")
    ap.add_argument("--scenes", default="teapot,balls,tetra")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--tile", type=int, default=64)
    ap.add_argument("--simulate", action="store_true", help="simulate the executor's schedule from tile costs timed "
                    "alone (no service, no noise from the machine's other work)")
    args = ap.parse_args(argv)
    if args.simulate:
        print("| render | trace on 1 thread (ms) | units on 1 / N threads | threads | simulated speedup |")
        print("| --- | --- | --- | --- | --- |")
        for name in args.scenes.split(","):
            print("\n".join(simulate_rows(name, Path(args.dir) / f"{name}.nff", args.threads, args.tile)), flush=True)
        return 0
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
