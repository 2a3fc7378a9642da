"""``adagrid worker``: RQ workers for the service's tile jobs.

By default one worker process per core, each tracing on one thread
(``--processes`` = the CPU count, ``--threads`` = cores / processes): on 2
cores two one-thread workers rendered the teapot 1.41-1.99x faster than one,
and one two-thread worker 1.31-1.56x (three runs of ``python -m worker.bench``,
part 3): separate processes share no interpreter lock and no batch boundaries.  Processes times
threads never exceed the cores unless asked.  The first worker runs in this
process; the others are its children, stopped with it (on Linux even when it
is killed: they get SIGKILL when their parent dies).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import subprocess
import sys

DEFAULT_REDIS = "redis://localhost:6379/0"
HEARTBEAT_S = 5.0  #: default seconds between heartbeats (Settings.worker_fresh_s, 15 s, is three of them)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "worker",
        help="run a tile worker for `adagrid serve --redis`",
        description="Run an RQ worker that traces the render service's tiles.  It compiles (or loads from "
        "numba's cache) the kernels once at start, then runs every job in this process (RQ's SimpleWorker), "
        "so kernels and recently used accels stay warm.  Run as many as you like, on any machine that "
        "reaches the Redis server.",
    )
    p.add_argument("--redis", metavar="URL", default=None,
                   help=f"Redis URL (default: $ADAGRID_REDIS_URL, else {DEFAULT_REDIS})")
    p.add_argument("--queue", default=None, help="queue name (default: $ADAGRID_QUEUE, else 'adagrid')")
    p.add_argument("--burst", action="store_true", help="exit when the queue is empty")
    p.add_argument("--processes", type=int, default=None,
                   help="worker processes to run (default: one per core)")
    p.add_argument("--threads", type=int, default=None,
                   help="threads each worker traces tiles on, one tile each (default: cores / processes)")
    p.add_argument("--name", default=None,
                   help="worker name shown by `rq info` (default: random); more processes are NAME-1, NAME-2, ...")
    p.add_argument("--heartbeat", type=float, default=None, metavar="S",
                   help=f"seconds between heartbeats, also during a job (default: $ADAGRID_WORKER_HEARTBEAT_S, "
                        f"else {HEARTBEAT_S:g}); keep it under the service's ADAGRID_WORKER_FRESH_S")
    p.add_argument("--verbose", action="store_true", help="log every job (RQ's INFO lines)")
    p.set_defaults(func=_work)


def _work(args: argparse.Namespace) -> int:
    from redis import Redis

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    log = logging.getLogger("adagrid.worker")
    url = args.redis or os.environ.get("ADAGRID_REDIS_URL") or DEFAULT_REDIS
    name = args.queue or os.environ.get("ADAGRID_QUEUE") or "adagrid"
    every = args.heartbeat if args.heartbeat is not None else float(os.environ.get("ADAGRID_WORKER_HEARTBEAT_S") or HEARTBEAT_S)
    if not every > 0:
        raise SystemExit(f"adagrid worker: heartbeat {every:g} s: give a positive number of seconds")
    redis = Redis.from_url(url)
    redis.ping()  # fail fast, with redis' own message, when the server is not there
    cores = os.cpu_count() or 1
    processes = args.processes if args.processes is not None else cores
    if processes < 1:
        raise SystemExit(f"adagrid worker: --processes {processes}: give at least 1")
    threads = args.threads if args.threads is not None else max(1, cores // processes)
    children = _spawn(args, processes - 1, threads)
    try:
        _serve(args, redis, name, every, threads, log)
    finally:
        for child in children:
            if child.poll() is None:
                child.terminate()
        for child in children:
            try:
                child.wait(30)
            except subprocess.TimeoutExpired:
                child.kill()
    return 0


def _die_with_parent() -> None:
    """In a child, before exec: SIGKILL when the parent dies (Linux prctl)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _spawn(args, count: int, threads: int) -> list:
    """``count`` more one-process workers like this one."""
    children = []
    for k in range(1, count + 1):
        cmd = [sys.executable, "-m", "core.cli", "worker", "--processes", "1", "--threads", str(threads)]
        for flag in ("redis", "queue", "heartbeat"):
            if getattr(args, flag) is not None:
                cmd += [f"--{flag}", str(getattr(args, flag))]
        if args.name:
            cmd += ["--name", f"{args.name}-{k}"]
        if args.burst:
            cmd.append("--burst")
        if args.verbose:
            cmd.append("--verbose")
        children.append(subprocess.Popen(cmd, preexec_fn=_die_with_parent if sys.platform == "linux" else None))
    return children


def _serve(args, redis, name: str, every: float, threads: int, log) -> None:
    """Warm the kernels, then work the queue until asked to stop, riding out
    Redis outages: RQ's worker loop quits when Redis fails under a job (its
    idle wait retries by itself), so this loop waits for Redis with backoff
    and starts the worker again under the same name, with a fresh
    registration.  The tiles the lost job held come back through their leases
    (a Redis with persistence) or went with the render (one without)."""
    from redis.exceptions import RedisError
    from rq import Queue
    from rq.serializers import JSONSerializer

    from core import num_threads
    from worker.lease import Heartbeat
    from worker.tasks import STOPPING, warm_up

    _stop_on_signals(STOPPING)
    with num_threads(min(threads, _numba_threads())):
        log.info("warming numba kernels ...")
        log.info("kernels ready in %.2f s", warm_up())
        queue = Queue(name, connection=redis, serializer=JSONSerializer)
        if args.name:
            _take_over(redis, args.name, every, log)
        worker_name, Worker = args.name, _worker_class()
        while not STOPPING.is_set():
            w = Worker([queue], connection=redis, serializer=JSONSerializer, name=worker_name)
            worker_name = w.name  # a reconnected worker keeps its name
            failed = None
            try:
                with Heartbeat(w, every):
                    w.work(burst=args.burst, with_scheduler=False, logging_level="INFO" if args.verbose else "WARNING")
            except RedisError as err:  # RQ's teardown after a failure under a job
                failed = err
            _stop_on_signals(STOPPING)  # RQ's handlers stay installed after work() returns
            if STOPPING.is_set() or (args.burst and failed is None):
                return
            log.warning("worker %s: its loop ended (%s); waiting for Redis, then starting again", w.name,
                        "Redis failed under a job" if failed is None else f"{type(failed).__name__}: {failed}")
            STOPPING.wait(RECONNECT_S[0])  # (never a busy loop, whatever ended it)
            if _wait_for_redis(redis, STOPPING, log):
                _forget(w)


def _worker_class():
    """RQ's SimpleWorker whose warm shutdown (first SIGTERM or SIGINT) also
    tells a running tracing slot to hand its claimed-ahead tiles back and
    return after the batch it traces (worker.tasks.STOPPING); RQ alone waits
    for the job, which runs until the render has no tiles left.  (Made on
    use: the CLI loads this module for every command.)"""
    from rq import SimpleWorker

    from worker.tasks import STOPPING

    class Worker(SimpleWorker):
        def request_stop(self, signum, frame):
            STOPPING.set()
            super().request_stop(signum, frame)

        def subscribe(self):
            # RQ's, polling its command channel every PUBSUB_POLL_S instead of
            # 60 s: the worker's teardown waits for that poll to return, which
            # held an idle worker's exit on SIGTERM up to 60 s after a reconnect.
            self.pubsub = self.connection.pubsub()
            self.pubsub.subscribe(**{self.pubsub_channel_name: self.handle_payload})
            self.pubsub_thread = self.pubsub.run_in_thread(sleep_time=PUBSUB_POLL_S, daemon=True,
                                                           exception_handler=self._pubsub_exception_handler)

    return Worker


def _stop_on_signals(event) -> None:
    """Outside RQ's work loop, SIGTERM and SIGINT just set ``event``."""
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: event.set())


#: Seconds a worker's command-channel thread waits for a message before it looks again.
PUBSUB_POLL_S = 0.5

#: Seconds between Redis pings while it is down: doubling from the first to the last.
RECONNECT_S = (0.25, 5.0)


def _wait_for_redis(redis, stopping, log) -> bool:
    """Ping until Redis answers (True) or ``stopping`` is set (False)."""
    from redis.exceptions import RedisError

    wait = RECONNECT_S[0]
    while not stopping.is_set():
        try:
            redis.ping()
            log.warning("Redis answers again")
            return True
        except RedisError:
            stopping.wait(wait)
            wait = min(RECONNECT_S[1], 2 * wait)
    return False


def _forget(w) -> None:
    """Drop what is left of a worker's record (a Redis with persistence kept
    it), so that its successor registers under the same name."""
    from redis.exceptions import RedisError
    from rq.worker_registration import unregister

    if getattr(w, "pubsub_thread", None) is not None:  # its teardown failed before stopping it
        w.pubsub_thread.stop(timeout=0.1)
    try:
        unregister(w)
        w.connection.delete(w.key)
    except RedisError:
        pass


#: A worker whose heartbeat is older than this many heartbeat intervals is dead.
STALE_BEATS = 3


def _take_over(redis, name: str, every: float, log) -> None:
    """Clear RQ's record of a dead worker of the same name, so that a worker
    restarted under its old ``--name`` after a SIGKILL starts at once (RQ
    refuses a name whose record has no death date, and the record of a killed
    worker lives for worker_ttl + 60 s).

    A record whose heartbeat is fresh may belong to a live worker, or to one
    killed a moment ago (a supervisor restarts it within a beat).  So this
    waits, up to STALE_BEATS beats after the record's last stamp: a worker
    that stamps again meanwhile is alive, and this one stops with a message
    saying so; a stamp that stays put goes stale, and the name is taken over."""
    import time
    from datetime import datetime, timezone

    from rq import Worker
    from rq.worker_registration import unregister

    key = f"{Worker.redis_worker_namespace_prefix}{name}"
    old = Worker.find_by_key(key, connection=redis)
    if old is None or old.death_date is not None:
        return
    first = old.last_heartbeat
    while True:
        beat = old.last_heartbeat
        if beat != first:  # (the old worker beats as this one does)
            raise SystemExit(f"adagrid worker: a live worker named {name!r} is still beating; "
                             "give this one another --name, or stop that one first")
        age = None if beat is None else (datetime.now(timezone.utc) - beat).total_seconds()
        if age is None or age > STALE_BEATS * every:
            break
        time.sleep(min(every / 5, STALE_BEATS * every - age + 1e-3))
        old = Worker.find_by_key(key, connection=redis)
        if old is None or old.death_date is not None:
            return
    log.info("taking over the name %r from a worker that stopped beating %s s ago", name,
             "?" if age is None else f"{age:.0f}")
    unregister(old)
    redis.delete(old.key)


def _numba_threads() -> int:
    import numba

    return numba.config.NUMBA_NUM_THREADS
