"""Measure the queue's cost: per-tile overhead against trace time, and Redis
work per tile as the tile count grows.

    python -m worker.bench [--redis redis://127.0.0.1:6379/14] [--scenes DIR] [--tile 64] [--size 512]

Starts the service in-process (Redis mode) and ``adagrid worker``
subprocesses, on a database it flushes (default 14: use a spare one).

1. Overhead: every SPD scene found in --scenes is rendered 1 + --repeat
   times at size x size in tile x tile tiles (--accel, default the library
   default); the renders after the first (accel warm in the worker) are
   measured and the median reported.  With one
   worker the tiles run back to back, so the wall time from the first tile's
   start to the last tile's end minus the summed trace time is everything the
   queue adds: dequeue, job bookkeeping, spec/status reads, result write.
   Result writes run on a thread while the next batch traces, so what they
   cost shows in the trace time rather than between tiles; the "vs bare"
   column therefore also compares that wall time with the same tiles traced
   by this process alone (render_tile in a loop, no queue; the worker idle),
   right after each measured render.
   This part runs one worker on one thread (``--threads 1``), so its tiles
   are traced one after another.
2. Linearity: a tiny scene rendered into 64 .. 4096 tiles; Redis commands
   (INFO commandstats) per tile must stay flat.
3. Worker set-ups: the teapot's render (median of --repeat, accel warm)
   with 1 worker on 1 thread, 1 worker on every core, and one worker per core
   on 1 thread each: the wall time (``total_s``) and its speedup over the
   first.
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


def _wait(client, redis, rid: str, timeout: float = 1800) -> dict:
    """The final status body of ``rid``.  Polls the status field in Redis, not
    the HTTP route, so that this process takes next to no CPU from the worker
    while it traces (a 2-core machine has none to spare)."""
    deadline = time.monotonic() + timeout
    state = client.app.state.store.render_key(rid)  # the service's key names (worker.protocol.RedisKeys)
    while redis.hget(state, "status") not in (b"done", b"failed", b"cancelled"):
        if time.monotonic() > deadline:
            raise SystemExit(f"render {rid} did not finish in {timeout} s")
        time.sleep(0.05)
    return client.get(f"/v1/renders/{rid}").json()


def _bare_tracer(path: Path, args):
    """A function that traces every tile of the benchmark's view here, with
    no queue, and returns the summed seconds (the kernels warm, the accel
    built once; the same view, options and accel as the service's render)."""
    from core import DEFAULT_KIND, build_accel
    from core.bench import seconds
    from core import load_scene, num_threads, render_tile, tile_rects, warm_up

    scene = load_scene(str(path))
    kind = args.accel or DEFAULT_KIND
    accel = build_accel(scene, kind)
    warm_up(kind)
    camera = scene.camera.with_size(args.size, args.size)
    rects = tile_rects(args.size, args.size, args.tile)

    def trace() -> float:
        with num_threads(1):  # as the measured worker (--threads 1)
            return sum(seconds(lambda: render_tile(scene, accel, camera, *rect))[0] for rect in rects)

    return trace


class _Workers:
    """``count`` ``adagrid worker`` subprocesses on ``queue``, each on ``threads`` threads."""

    def __init__(self, redis, url: str, queue: str, count: int, threads: int):
        from rq import Queue, Worker

        self.procs = [
            subprocess.Popen([sys.executable, "-m", "core.cli", "worker", "--redis", url, "--queue", queue,
                              "--name", f"bench-{count}x{threads}-{k}", "--processes", "1", "--threads", str(threads)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            for k in range(count)
        ]
        while len(Worker.all(queue=Queue(queue, connection=redis))) < count:
            time.sleep(0.2)

    def close(self) -> None:
        for w in self.procs:
            w.terminate()
        for w in self.procs:
            try:
                w.wait(20)
            except subprocess.TimeoutExpired:  # RQ's teardown can wait out its pubsub thread's 60 s poll
                w.kill()
                w.wait(10)


def _setups(client, redis, args, url: str, queue: str) -> None:
    """Part 3 of the module doc."""
    cores = os.cpu_count() or 1
    path = Path(args.scenes) / "teapot.nff"
    if not path.exists():
        print(f"worker set-ups: (absent: {path})")
        return
    sid = client.post(f"/v1/scenes?filename={path.name}", content=path.read_bytes()).json()["scene_id"]
    body = {"tile_size": args.tile, "camera": {"width": args.size, "height": args.size}}
    print(f"\nworker set-ups, teapot {args.size}x{args.size} in {args.tile}x{args.tile} tiles "
          f"(median of {args.repeat} renders, wall time)")
    base = None
    for count, threads in ((1, 1), (1, cores), (cores, 1)):
        workers = _Workers(redis, url, queue, count, threads)
        try:
            walls = []
            for rep in range(1 + args.repeat):
                rid = client.post(f"/v1/scenes/{sid}/renders", json=body).json()["render_id"]
                wall = _wait(client, redis, rid)["timings"]["total_s"]
                if rep:
                    walls.append(wall)
        finally:
            workers.close()
        wall = sorted(walls)[len(walls) // 2]
        base = base or wall
        print(f"  {count} worker(s) x {threads} thread(s): {wall:.3f} s, {base / wall:.2f}x")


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

    from service.main import create_app
    from service.settings import Settings

    redis = Redis.from_url(args.redis)
    redis.flushdb()
    queue = "bench"
    worker = _Workers(redis, args.redis, queue, 1, 1)
    try:
        settings = Settings(redis_url=args.redis, queue=queue, max_tiles=100_000)
        accel = {"kind": args.accel} if args.accel else {}
        with TestClient(create_app(settings)) as client:
            print(f"per-tile overhead, {args.size}x{args.size} in {args.tile}x{args.tile} tiles, 1 worker, "
                  f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
            print(f"{'scene':10} {'tiles':>6} {'trace ms/tile':>14} {'overhead ms/tile':>17} {'overhead':>9} "
                  f"{'bare ms/tile':>13} {'vs bare':>8}")
            for name in ("balls", "teapot", "tetra"):
                path = Path(args.scenes) / f"{name}.nff"
                if not path.exists():
                    print(f"{name:10} (absent: {path})")
                    continue
                sid = client.post(f"/v1/scenes?filename={path.name}", content=path.read_bytes()).json()["scene_id"]
                body = {"accel": accel, "tile_size": args.tile, "camera": {"width": args.size, "height": args.size}}
                bare_trace = _bare_tracer(path, args)
                runs = []
                for rep in range(1 + args.repeat):  # the first builds the accel and warms the worker
                    rid = client.post(f"/v1/scenes/{sid}/renders", json=body).json()["render_id"]
                    done = _wait(client, redis, rid)
                    first, last = (float(v) for v in redis.hmget(client.app.state.store.render_key(rid),
                                                                      "first_start", "last_progress"))
                    n, trace = done["tiles_total"], done["timings"]["trace_s"]
                    bare = bare_trace()
                    if rep:
                        span = last - first
                        runs.append(((span - trace) / trace, trace, span - trace, bare, (span - bare) / bare))
                frac, trace, over, _, _ = sorted(runs)[len(runs) // 2]  # the median run
                bare = sorted(r[3] for r in runs)[len(runs) // 2]
                vs_bare = sorted(r[4] for r in runs)[len(runs) // 2]
                print(f"{name:10} {n:6d} {1e3 * trace / n:14.2f} {1e3 * over / n:17.2f} {100 * frac:8.2f}% "
                      f"{1e3 * bare / n:13.2f} {100 * vs_bare:7.2f}%"
                      f"   (overhead min {100 * min(r[0] for r in runs):.2f}%, max {100 * max(r[0] for r in runs):.2f}%)")

            print("\nRedis commands per tile (tiny scene, 4x4-pixel tiles)")
            from tests.service.conftest import SCENE

            sid = client.post("/v1/scenes?filename=tiny.nff", content=SCENE).json()["scene_id"]
            for count in (int(c) for c in args.linear.split(",")):
                side = int(round(count ** 0.5)) * 4
                body = {"accel": {"kind": "regular"}, "tile_size": 8, "camera": {"width": side * 2, "height": side * 2}}
                before = _commands(redis)
                rid = client.post(f"/v1/scenes/{sid}/renders", json=body).json()["render_id"]
                done = _wait(client, redis, rid)
                calls = _commands(redis) - before
                n = done["tiles_total"]
                print(f"{n:6d} tiles: {calls:8d} commands, {calls / n:6.1f} per tile, "
                      f"{done['timings']['total_s']:.2f} s")
            worker.close()
            _setups(client, redis, args, args.redis, queue)
    finally:
        worker.close()
        redis.flushdb()
    return 0


if __name__ == "__main__":
    sys.exit(main())
