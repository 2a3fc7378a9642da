"""Real Redis and real ``adagrid worker`` processes for the integration tests.

Redis is the server at ADAGRID_TEST_REDIS_URL (default database 13 of
127.0.0.1:6379).  Two suites may share it: every key a test writes starts
with this run's RUN_PREFIX (or names a queue made for this run), and only
those keys are deleted afterwards, never a whole database.  Without a server
the tests skip, unless ADAGRID_REQUIRE_REDIS=1 (CI), where they fail."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid

import pytest

REDIS_URL = os.environ.get("ADAGRID_TEST_REDIS_URL", "redis://127.0.0.1:6379/13")
#: Prefix of every key this test run writes (service key_prefix, test keys, queue names).
RUN_TAG = uuid.uuid4().hex[:10]
RUN_PREFIX = f"adagrid-test-{RUN_TAG}:"
WORKER_START_S = 180  #: kernels may compile from cold on a fresh checkout
HEARTBEAT_S = 0.25  #: the test workers' heartbeat (the tests' Settings.worker_fresh_s is a few of them)


def _redis_or_skip():
    from redis import Redis
    from redis.exceptions import RedisError

    r = Redis.from_url(REDIS_URL, socket_connect_timeout=2)
    try:
        r.ping()
    except RedisError as err:
        msg = (f"no Redis server answers at {REDIS_URL} ({err}); start one with "
               "`redis-server --daemonize yes --port 6379 --save '' --appendonly no`")
        if os.environ.get("ADAGRID_REQUIRE_REDIS") == "1":
            pytest.fail(f"ADAGRID_REQUIRE_REDIS=1 but {msg}")
        pytest.skip(msg)
    return r


def wait_for(predicate, within_s: float, every_s: float = 0.02) -> bool:
    """Poll ``predicate`` until it holds (True) or ``within_s`` passes (False)."""
    deadline = time.monotonic() + within_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(every_s)
    return True


def drop_keys(redis, *patterns: str) -> None:
    """Delete the keys matching ``patterns`` (glob), e.g. this run's
    ``RUN_PREFIX + "*"``; nobody else's."""
    for pattern in patterns:
        batch = []
        for key in redis.scan_iter(match=pattern, count=1000):
            batch.append(key)
            if len(batch) >= 1000:
                redis.delete(*batch)
                batch.clear()
        if batch:
            redis.delete(*batch)


@pytest.fixture(scope="module")
def redis_db():
    r = _redis_or_skip()
    yield r
    drop_keys(r, f"{RUN_PREFIX}*", f"rq:*{RUN_TAG}*")


class Workers:
    """``adagrid worker`` subprocesses on one queue.  Tests call them by short
    names ("w1"); their RQ names (``name(short)``) carry this run's tag, as
    worker names are global to a Redis server.  ``url`` is the Redis they
    work for (``redis`` a client of it); logs go to ``log_dir`` (default
    $TMPDIR), one file a name, which a restart under that name appends to."""

    def __init__(self, redis, queue: str, url: str = REDIS_URL, log_dir: str | None = None):
        self.redis, self.queue, self.url = redis, queue, url
        self.log_dir = log_dir or os.environ.get("TMPDIR", "/tmp")
        self.procs: dict[str, subprocess.Popen] = {}

    @staticmethod
    def name(short: str) -> str:
        return f"{short}-{RUN_TAG}"

    def start(self, name: str, heartbeat_s: float = HEARTBEAT_S) -> None:
        # One process on one thread each: two test workers share the 2 cores, and
        # the tests' names are the RQ names.
        cmd = [sys.executable, "-m", "core.cli", "worker", "--processes", "1", "--threads", "1", "--redis", self.url,
               "--queue", self.queue, "--name", self.name(name), "--heartbeat", str(heartbeat_s)]
        with open(self.log_path(name), "ab" if name in self.procs else "wb") as log:  # a restart appends
            self.procs[name] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)

    def log_path(self, name: str) -> str:
        return os.path.join(self.log_dir, f"adagrid-test-{name}.log")

    def alive(self, name: str) -> bool:
        return self.procs[name].poll() is None

    def wait_ready(self, names) -> None:
        """Until RQ lists every one of ``names`` on the queue (whoever else it lists)."""
        from rq import Queue, Worker

        q = Queue(self.queue, connection=self.redis)
        deadline = time.monotonic() + WORKER_START_S
        while not {self.name(n) for n in names} <= {w.name for w in Worker.all(queue=q)}:
            for name in names:
                if self.procs[name].poll() is not None:
                    raise AssertionError(f"worker {name} exited with {self.procs[name].returncode}")
            if time.monotonic() > deadline:
                raise AssertionError(f"workers {names} did not register within {WORKER_START_S} s")
            time.sleep(0.1)

    def kill(self, name: str) -> None:
        self.procs[name].send_signal(signal.SIGKILL)
        self.procs[name].wait(10)

    def stop_all(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.terminate()
        for p in self.procs.values():
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)


@pytest.fixture(scope="module")
def workers(redis_db):
    w = Workers(redis_db, f"test-{RUN_TAG}-{uuid.uuid4().hex[:8]}")
    w.start("w1")
    w.start("w2")
    try:
        w.wait_ready(["w1", "w2"])
        yield w
    finally:
        w.stop_all()
