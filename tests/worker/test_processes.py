"""``adagrid worker --processes N``: N RQ workers from one command, each on
its share of the cores, that stop with the first one, even when it is killed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid

import pytest

from tests.worker.conftest import REDIS_URL, RUN_TAG, WORKER_START_S, drop_keys, wait_for


def _names(redis, queue: str) -> set[str]:
    from rq import Queue, Worker

    return {w.name for w in Worker.all(queue=Queue(queue, connection=redis))}


def test_processes_start_named_workers_that_die_with_the_first(redis_db):
    queue = f"procs-{RUN_TAG}-{uuid.uuid4().hex[:6]}"
    name = f"p-{RUN_TAG}"
    log = open(os.path.join(os.environ.get("TMPDIR", "/tmp"), f"adagrid-test-{name}.log"), "wb")
    parent = subprocess.Popen([sys.executable, "-m", "core.cli", "worker", "--redis", REDIS_URL, "--queue", queue,
                               "--name", name, "--processes", "2", "--threads", "1", "--heartbeat", "0.25"],
                              stdout=log, stderr=subprocess.STDOUT)
    try:
        assert wait_for(lambda: _names(redis_db, queue) == {name, f"{name}-1"}, WORKER_START_S), _names(redis_db, queue)
        children = subprocess.run(["pgrep", "-P", str(parent.pid)], capture_output=True, text=True).stdout.split()
        assert len(children) == 1, children
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        child = int(children[0])

        def gone() -> bool:
            try:
                os.kill(child, 0)
            except ProcessLookupError:
                return True
            # a zombie (not yet reaped by init) is gone too
            with open(f"/proc/{child}/stat") as f:
                return f.read().split(")")[-1].split()[0] == "Z"

        assert wait_for(gone, 10), "the second worker outlived the killed first one"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait(10)
        drop_keys(redis_db, f"rq:*{queue}*", f"rq:worker:{name}*")


def test_a_sigkilled_worker_restarted_under_its_name_takes_over(redis_db):
    """RQ keeps a killed worker's record for worker_ttl + 60 s and refuses its
    name meanwhile; ``adagrid worker --name`` takes the name over from a record
    that stopped beating, and refuses one that still beats."""
    queue = f"restart-{RUN_TAG}-{uuid.uuid4().hex[:6]}"
    name = f"r-{RUN_TAG}"
    cmd = [sys.executable, "-m", "core.cli", "worker", "--redis", REDIS_URL, "--queue", queue, "--name", name,
           "--processes", "1", "--threads", "1", "--heartbeat", "0.25"]
    procs = []
    try:
        procs.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        assert wait_for(lambda: _names(redis_db, queue) == {name}, WORKER_START_S, 0.1)
        twin = subprocess.run(cmd + ["--burst"], capture_output=True, text=True, timeout=WORKER_START_S)
        assert twin.returncode != 0 and "a live worker named" in twin.stderr  # the first beat again meanwhile
        procs[0].send_signal(signal.SIGKILL)
        procs[0].wait(10)
        procs.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE))
        # registered again (a new birth) while the killed one's record would still block RQ
        assert wait_for(lambda: procs[1].poll() is None and _names(redis_db, queue) == {name}
                        and redis_db.hget(f"rq:worker:{name}", "death") is None, WORKER_START_S, 0.1)
        time.sleep(1.0)
        assert procs[1].poll() is None, procs[1].stderr.read().decode()[-500:]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(10)
        drop_keys(redis_db, f"rq:*{queue}*", f"rq:worker:{name}*")


def test_a_name_whose_record_stopped_beating_a_moment_ago_is_taken_over_once_it_goes_stale(redis_db):
    """A worker restarted within a beat of its SIGKILL finds a fresh stamp
    on its old record: it waits for that stamp to go stale and takes the
    name over, where a record that stamps again meanwhile is refused."""
    import logging
    import threading

    from rq import Queue, Worker
    from rq.utils import utcformat

    from worker.cli import STALE_BEATS, _take_over

    queue = f"takeover-{RUN_TAG}-{uuid.uuid4().hex[:6]}"
    every = 0.2
    log = logging.getLogger("test")
    try:
        frozen = Worker([Queue(queue, connection=redis_db)], connection=redis_db, name=f"f-{RUN_TAG}")
        frozen.register_birth()
        frozen.heartbeat()  # fresh now, and never again: killed
        t0 = time.monotonic()
        _take_over(redis_db, frozen.name, every, log)
        waited = time.monotonic() - t0
        assert not redis_db.exists(frozen.key)  # taken over
        assert waited < STALE_BEATS * every + 1.0  # it waited for the stamp to go stale, no longer

        live = Worker([Queue(queue, connection=redis_db)], connection=redis_db, name=f"l-{RUN_TAG}")
        live.register_birth()
        live.heartbeat()
        stop = threading.Event()

        def beat():
            from datetime import datetime, timezone

            while not stop.wait(every / 2):
                redis_db.hset(live.key, "last_heartbeat", utcformat(datetime.now(timezone.utc)))

        beating = threading.Thread(target=beat, daemon=True)
        beating.start()
        try:
            with pytest.raises(SystemExit, match="a live worker named"):
                _take_over(redis_db, live.name, every, log)
        finally:
            stop.set()
            beating.join(5)
        assert redis_db.exists(live.key)  # left alone
    finally:
        drop_keys(redis_db, f"rq:*{queue}*", f"rq:worker:f-{RUN_TAG}*", f"rq:worker:l-{RUN_TAG}*")
