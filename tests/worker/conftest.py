"""Real Redis and real ``adagrid worker`` processes for the integration tests.

Redis is the server on 127.0.0.1:6379; the tests use database 13 only and
flush only it.  Without a server they skip, unless ADAGRID_REQUIRE_REDIS=1
(CI), where they fail."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid

import pytest

REDIS_URL = "redis://127.0.0.1:6379/13"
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


@pytest.fixture(scope="module")
def redis_db():
    r = _redis_or_skip()
    r.flushdb()
    yield r
    r.flushdb()


class Workers:
    """``adagrid worker`` subprocesses on one queue."""

    def __init__(self, redis, queue: str):
        self.redis, self.queue = redis, queue
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, heartbeat_s: float = HEARTBEAT_S) -> None:
        cmd = [sys.executable, "-m", "core.cli", "worker", "--redis", REDIS_URL, "--queue", self.queue, "--name", name,
               "--heartbeat", str(heartbeat_s)]
        log = open(os.path.join(os.environ.get("TMPDIR", "/tmp"), f"adagrid-test-{name}.log"), "wb")
        self.procs[name] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)

    def wait_ready(self, names) -> None:
        from rq import Queue, Worker

        q = Queue(self.queue, connection=self.redis)
        deadline = time.monotonic() + WORKER_START_S
        while {w.name for w in Worker.all(queue=q)} < set(names):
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
    w = Workers(redis_db, f"test-{uuid.uuid4().hex[:8]}")
    w.start("w1")
    w.start("w2")
    try:
        w.wait_ready(["w1", "w2"])
        yield w
    finally:
        w.stop_all()
