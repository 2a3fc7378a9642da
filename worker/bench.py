"""Measure the queue's cost: per-tile overhead against trace time, and Redis
work per tile as the tile count grows.

    python -m worker.bench [--redis redis://127.0.0.1:6379/14] [--scenes DIR] [--tile 64] [--size 512]

Starts the service in-process (Redis mode) and one ``adagrid worker``
subprocess, on a database it flushes (default 14: use a spare one).

1. Overhead: every SPD scene found in --scenes is rendered 1 + --repeat
   times at size x size in tile x tile tiles (--accel, default the library
   default); the renders after the first (structure warm in the worker) are
   measured and the median reported.  With one
   worker the tiles run back to back, so the wall time from the first tile's
   start to the last tile's end minus the summed trace time is everything the
   queue adds: dequeue, job bookkeeping, spec/status reads, result write.
2. Linearity: a tiny scene rendered into 64 .. 4096 tiles; Redis commands
   (INFO commandstats) per tile must stay flat.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path


def _commands(redis) -> int:
    return sum(int(v["calls"]) for v in redis.info("commandstats").values())


def _wait(client, rid: str, timeout: float = 1800) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        body = client.get(f"/v1/renders/{rid}").json()
        if body["status"] in ("done", "failed", "cancelled"):
            return body
        if time.monotonic() > deadline:
            raise SystemExit(f"render {rid} did not finish in {timeout} s")
        time.sleep(0.05)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--redis", default="redis://127.0.0.1:6379/14")
    p.add_argument("--scenes", default=str(Path(__file__).resolve().parents[2] / "shared" / "spd"))
    p.add_argument("--tile", type=int, default=64)
    p.add_argument("--size", type=int, default=512)
    p.add_argument("--accel", default=None)
    p.add_argument("--repeat", type=int, default=3, help="measured renders per scene (median reported)")
    p.add_argument("--linear", default="64,256,1024,4096", help="tile counts for the linearity check")
    args = p.parse_args(argv)

    from fastapi.testclient import TestClient
    from redis import Redis
    from rq import Queue, Worker

    from service.main import create_app
    from service.settings import Settings

    redis = Redis.from_url(args.redis)
    redis.flushdb()
    queue = "bench"
    worker = subprocess.Popen([sys.executable, "-m", "core.cli", "worker", "--redis", args.redis, "--queue", queue,
                               "--name", "bench"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        while not Worker.all(queue=Queue(queue, connection=redis)):
            time.sleep(0.2)
        settings = Settings(redis_url=args.redis, queue=queue, max_tiles=100_000)
        accel = {"kind": args.accel} if args.accel else {}
        with TestClient(create_app(settings)) as client:
            print(f"per-tile overhead, {args.size}x{args.size} in {args.tile}x{args.tile} tiles, 1 worker, "
                  f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
            print(f"{'scene':10} {'tiles':>6} {'trace ms/tile':>14} {'overhead ms/tile':>17} {'overhead':>9}")
            for name in ("balls", "teapot", "tetra"):
                path = Path(args.scenes) / f"{name}.nff"
                if not path.exists():
                    print(f"{name:10} (absent: {path})")
                    continue
                sid = client.post(f"/v1/scenes?filename={path.name}", content=path.read_bytes()).json()["scene_id"]
                body = {"accel": accel, "tile_size": args.tile, "camera": {"width": args.size, "height": args.size}}
                runs = []
                for rep in range(1 + args.repeat):  # the first builds the structure and warms the worker
                    rid = client.post(f"/v1/scenes/{sid}/renders", json=body).json()["render_id"]
                    done = _wait(client, rid)
                    first, last = (float(v) for v in redis.hmget(f"adagrid:render:{rid}", "first_start", "last_progress"))
                    n, trace = done["tiles_total"], done["timings"]["trace_s"]
                    if rep:
                        runs.append((((last - first) - trace) / trace, trace, (last - first) - trace))
                frac, trace, over = sorted(runs)[len(runs) // 2]  # the median run
                print(f"{name:10} {n:6d} {1e3 * trace / n:14.2f} {1e3 * over / n:17.2f} {100 * frac:8.2f}%"
                      f"   (min {100 * min(r[0] for r in runs):.2f}%, max {100 * max(r[0] for r in runs):.2f}%)")

            print("\nRedis commands per tile (tiny scene, 4x4-pixel tiles)")
            from tests.service.conftest import SCENE

            sid = client.post("/v1/scenes?filename=tiny.nff", content=SCENE).json()["scene_id"]
            for count in (int(c) for c in args.linear.split(",")):
                side = int(round(count ** 0.5)) * 4
                body = {"accel": {"kind": "regular"}, "tile_size": 8, "camera": {"width": side * 2, "height": side * 2}}
                before = _commands(redis)
                rid = client.post(f"/v1/scenes/{sid}/renders", json=body).json()["render_id"]
                done = _wait(client, rid)
                calls = _commands(redis) - before
                n = done["tiles_total"]
                print(f"{n:6d} tiles: {calls:8d} commands, {calls / n:6.1f} per tile, "
                      f"{done['timings']['total_s']:.2f} s")
    finally:
        worker.terminate()
        try:
            worker.wait(20)
        except subprocess.TimeoutExpired:  # RQ's teardown can wait out its pubsub thread's 60 s poll
            worker.kill()
            worker.wait(10)
        redis.flushdb()
    return 0


if __name__ == "__main__":
    sys.exit(main())
