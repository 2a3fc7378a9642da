"""``adagrid worker``: an RQ worker for the service's tile jobs."""

from __future__ import annotations

import argparse
import logging
import os

DEFAULT_REDIS = "redis://localhost:6379/0"
HEARTBEAT_S = 5.0  #: default seconds between heartbeats (Settings.worker_fresh_s, 15 s, is three of them)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "worker",
        help="run a tile worker for `adagrid serve --redis`",
        description="Run an RQ worker that traces the render service's tiles.  It compiles (or loads from "
        "numba's cache) the kernels once at start, then runs every job in this process (RQ's SimpleWorker), "
        "so kernels and recently used structures stay warm.  Run as many as you like, on any machine that "
        "reaches the Redis server.",
    )
    p.add_argument("--redis", metavar="URL", default=None,
                   help=f"Redis URL (default: $ADAGRID_REDIS_URL, else {DEFAULT_REDIS})")
    p.add_argument("--queue", default=None, help="queue name (default: $ADAGRID_QUEUE, else 'adagrid')")
    p.add_argument("--burst", action="store_true", help="exit when the queue is empty")
    p.add_argument("--threads", type=int, default=None, help="numba threads per tile (default: all cores)")
    p.add_argument("--name", default=None, help="worker name shown by `rq info` (default: random)")
    p.add_argument("--heartbeat", type=float, default=None, metavar="S",
                   help=f"seconds between heartbeats, also during a job (default: $ADAGRID_WORKER_HEARTBEAT_S, "
                        f"else {HEARTBEAT_S:g}); keep it under the service's ADAGRID_WORKER_FRESH_S")
    p.add_argument("--verbose", action="store_true", help="log every job (RQ's INFO lines)")
    p.set_defaults(func=_work)


def _work(args: argparse.Namespace) -> int:
    from redis import Redis
    from rq import Queue, SimpleWorker
    from rq.serializers import JSONSerializer

    from core.render.tiles import num_threads
    from worker.lease import Heartbeat
    from worker.tasks import warm_up

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    log = logging.getLogger("adagrid.worker")
    url = args.redis or os.environ.get("ADAGRID_REDIS_URL") or DEFAULT_REDIS
    name = args.queue or os.environ.get("ADAGRID_QUEUE") or "adagrid"
    every = args.heartbeat if args.heartbeat is not None else float(os.environ.get("ADAGRID_WORKER_HEARTBEAT_S") or HEARTBEAT_S)
    if not every > 0:
        raise SystemExit(f"adagrid worker: heartbeat {every:g} s: give a positive number of seconds")
    redis = Redis.from_url(url)
    redis.ping()  # fail fast, with redis' own message, when the server is not there

    with num_threads(args.threads):
        log.info("warming numba kernels ...")
        log.info("kernels ready in %.2f s", warm_up())
        queue = Queue(name, connection=redis, serializer=JSONSerializer)
        w = SimpleWorker([queue], connection=redis, serializer=JSONSerializer, name=args.name)
        with Heartbeat(w, every):
            w.work(burst=args.burst, with_scheduler=False, logging_level="INFO" if args.verbose else "WARNING")
    return 0
