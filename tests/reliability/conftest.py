"""Real processes for the reliability suite, each of them killed and restarted
by the tests: a private ``redis-server`` per test module (on a free port, in a
temporary directory, so a SIGKILL or a restart never touches the shared test
server), ``adagrid serve`` and ``adagrid worker`` subprocesses on it, and
``adagrid render`` for the reference PNGs every finished render must equal
byte for byte.

``ADAGRID_SOAK_S=600`` makes each scenario repeat its rounds until that many
seconds have passed (CI runs each once: ``rounds``).  Each fault's recovery
time is printed at the end of the run (and written as JSON to
``$ADAGRID_RELIABILITY_REPORT`` when set): the README's fault table."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from tests.worker.conftest import RUN_PREFIX, RUN_TAG, WORKER_START_S, Workers, wait_for

#: Each scenario repeats its rounds until this many seconds have passed (0: each round once).
SOAK_S = float(os.environ.get("ADAGRID_SOAK_S") or 0)
RECOVER_S = 60.0  #: generous bound that proves "recovers" (the measured times are a few seconds)
FRESH_S = 2.0  #: ADAGRID_WORKER_FRESH_S of the API: eight heartbeats of the test workers
#: ADAGRID_NO_WORKER_TIMEOUT_S: longer than the tests ever leave a render without workers
#: (a restarted worker may have to compile its kernels first: WORKER_START_S)
NO_WORKER_S = WORKER_START_S + RECOVER_S
SERVICE_ENV = {
    "ADAGRID_LEASE_S": "2",
    "ADAGRID_WATCHDOG_INTERVAL_S": "0.5",
    "ADAGRID_WORKER_FRESH_S": str(FRESH_S),
    "ADAGRID_NO_WORKER_TIMEOUT_S": str(NO_WORKER_S),
    "ADAGRID_KEY_PREFIX": RUN_PREFIX,
    "ADAGRID_QUEUE": f"rel-{RUN_TAG}",
}
TERMINAL = ("done", "failed", "cancelled")
START_S = 120.0  #: Redis or the API answering after its start (a loaded machine imports slowly)

#: (fault, what happened, seconds from the fault to recovery), for the summary.
RECOVERIES: list[tuple[str, str, float]] = []
#: Other measured figures (memory, latencies), one line each, for the summary.
NOTES: list[str] = []


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rounds(minimum: int = 1):
    """0, 1, ...: at least ``minimum`` rounds, more until ADAGRID_SOAK_S has passed."""
    start, i = time.monotonic(), 0
    while i < minimum or time.monotonic() - start < SOAK_S:
        yield i
        i += 1


def record(fault: str, outcome: str, seconds: float) -> None:
    """Note a measured recovery time for the end-of-run table."""
    RECOVERIES.append((fault, outcome, seconds))
    print(f"\nrecovery: {fault}: {outcome} {seconds:.2f} s")


def note(line: str) -> None:
    """Note another measured figure for the end-of-run summary."""
    NOTES.append(line)
    print(f"\n{line}")


def pytest_terminal_summary(terminalreporter):
    if not RECOVERIES and not NOTES:
        return
    terminalreporter.section("reliability: recovery times")
    for line in NOTES:
        terminalreporter.write_line(line)
    by = {}
    for fault, outcome, s in RECOVERIES:
        by.setdefault((fault, outcome), []).append(s)
    for (fault, outcome), times in by.items():
        terminalreporter.write_line(f"{fault} | {outcome} | {min(times):.2f}-{max(times):.2f} s over {len(times)} "
                                    f"(median {sorted(times)[len(times) // 2]:.2f} s)")
    if os.environ.get("ADAGRID_RELIABILITY_REPORT"):
        Path(os.environ["ADAGRID_RELIABILITY_REPORT"]).write_text(
            json.dumps({"recoveries": RECOVERIES, "notes": NOTES}, indent=1) + "\n")


# -- processes -----------------------------------------------------------------------
class RedisServer:
    """A private ``redis-server`` on a free port, with its files in ``directory``;
    ``kill`` and ``start`` again restart it on the same port (with its
    append-only file when ``appendonly``, fsynced on every write)."""

    def __init__(self, directory: Path, appendonly: bool):
        self.directory, self.appendonly = directory, appendonly
        self.port = free_port()
        self.url = f"redis://127.0.0.1:{self.port}/0"
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        from redis import Redis
        from redis.exceptions import RedisError

        cmd = ["redis-server", "--bind", "127.0.0.1", "--port", str(self.port), "--dir", str(self.directory),
               "--save", "", "--appendonly", "yes" if self.appendonly else "no"]
        if self.appendonly:
            cmd += ["--appendfsync", "always"]
        try:
            with open(self.directory / "redis.log", "ab") as log:
                self.proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        except FileNotFoundError:
            pytest.fail("the reliability tests start their own Redis servers: install redis-server "
                        "(e.g. `apt-get install redis-server`) so that it is on PATH")
        r = Redis.from_url(self.url, socket_connect_timeout=1)

        def up() -> bool:
            assert self.proc.poll() is None, (f"redis-server exited with {self.proc.returncode}: "
                                              f"see {self.directory}/redis.log")
            try:
                return bool(r.ping())
            except RedisError:
                return False

        assert wait_for(up, START_S, 0.05), f"redis-server on port {self.port} did not answer within {START_S} s"
        r.close()

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)

    def client(self):
        from redis import Redis

        return Redis.from_url(self.url, socket_connect_timeout=2, socket_timeout=10)


class Api:
    """``adagrid serve --redis URL`` on a free port, the tests' short leases and
    freshness in its environment; ``kill`` and ``start`` again restart it on
    the same port."""

    def __init__(self, redis_url: str, log_path: Path):
        self.redis_url, self.log_path = redis_url, log_path
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        cmd = [sys.executable, "-m", "core.cli", "serve", "--redis", self.redis_url, "--port", str(self.port)]
        with open(self.log_path, "ab") as log:
            self.proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env={**os.environ, **SERVICE_ENV})

        def live() -> bool:
            assert self.proc.poll() is None, f"adagrid serve exited with {self.proc.returncode}: see {self.log_path}"
            try:
                return httpx.get(f"{self.url}/v1/live", timeout=1).status_code == 200
            except httpx.HTTPError:
                return False

        assert wait_for(live, START_S, 0.05), f"adagrid serve did not answer within {START_S} s: see {self.log_path}"

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)

    def rss_kb(self) -> int:
        """Resident memory of the API process (VmRSS), in kB."""
        for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
        raise AssertionError("no VmRSS line in /proc/PID/status")


class Stack:
    """A private Redis, the API and test workers on it, and the calls the
    scenarios make.  Every status read asserts the contract: a render the API
    accepted is never a 404."""

    def __init__(self, directory: Path, appendonly: bool, workers=("w1", "w2")):
        self.directory = directory
        self.redis = RedisServer(directory, appendonly)
        self.api = Api(self.redis.url, directory / "api.log")
        self.names = tuple(workers)
        self.workers: Workers | None = None
        self.http = httpx.Client(timeout=30)

    def start(self) -> None:
        self.redis.start()
        self.workers = Workers(self.redis.client(), SERVICE_ENV["ADAGRID_QUEUE"], url=self.redis.url,
                               log_dir=str(self.directory))
        for name in self.names:
            self.workers.start(name)
        self.api.start()
        self.workers.wait_ready(list(self.names))
        self.wait_health("ok", WORKER_START_S, workers=self.names)

    def close(self) -> None:
        self.http.close()
        if self.workers is not None:
            self.workers.stop_all()
        self.api.stop()
        self.redis.stop()

    def key(self, *parts: str) -> str:
        """A service key in this Redis (the API writes under RUN_PREFIX)."""
        return RUN_PREFIX + ":".join(parts)

    # -- HTTP ----------------------------------------------------------------------
    def get(self, path: str, **kw) -> httpx.Response:
        return self.http.get(self.api.url + path, **kw)

    def health(self) -> tuple[int, dict]:
        """GET /v1/health, checked to be truthful about itself: 200 with "ok", 503 with "degraded"."""
        resp = self.get("/v1/health", timeout=5)
        body = resp.json()
        assert (resp.status_code, body["status"]) in ((200, "ok"), (503, "degraded")), (resp.status_code, body)
        return resp.status_code, body

    def wait_health(self, status: str, within: float, workers=()) -> float:
        """Seconds until health says ``status`` (and lists ``workers`` as alive, by short name)."""
        want = {Workers.name(n) for n in workers}
        t0, seen = time.monotonic(), {}

        def there() -> bool:
            try:
                _, body = self.health()
            except httpx.HTTPError:
                return False
            seen.update(body)
            return body["status"] == status and want <= set(body["workers"].get("names", ()))

        assert wait_for(there, within, 0.05), f"health not {status!r} with {sorted(want)} within {within} s: {seen}"
        return time.monotonic() - t0

    def outage_health(self, render_id: str, polls: int = 10) -> None:
        """While Redis is down (for ``polls`` x 0.1 s or more): health is 503,
        naming Redis unreachable, each answer within 1 s; /v1/live stays 200;
        the render's status is a 503 saying so (never a 404, never a 500)."""
        for _ in range(polls):
            t0 = time.monotonic()
            code, body = self.health()
            took = time.monotonic() - t0
            assert code == 503 and body["redis"]["reachable"] is False, body
            assert took < 1.0, f"health took {took:.2f} s with Redis down"
            assert self.get("/v1/live", timeout=5).status_code == 200
            resp = self.get(f"/v1/renders/{render_id}")
            assert resp.status_code == 503 and set(resp.json()) == {"error", "detail"}, (resp.status_code, resp.text)
            time.sleep(0.1)

    def redis_outage(self, render_id: str, fault: str) -> float:
        """SIGKILL Redis while ``render_id`` traces, check the outage
        (outage_health), start Redis again; the time of the kill."""
        self.redis.kill()
        killed = time.monotonic()
        self.outage_health(render_id)
        self.redis.start()
        record(fault, "Redis answers again", time.monotonic() - killed)
        return killed

    def upload(self, data: bytes, filename: str = "scene.nff") -> str:
        resp = self.http.post(f"{self.api.url}/v1/scenes", params={"filename": filename}, content=data)
        assert resp.status_code in (200, 201), resp.text
        return resp.json()["scene_id"]

    def submit(self, scene_id: str, body: dict) -> str:
        resp = self.http.post(f"{self.api.url}/v1/scenes/{scene_id}/renders", json=body)
        assert resp.status_code == 202, resp.text
        return resp.json()["render_id"]

    def status(self, render_id: str) -> dict:
        resp = self.get(f"/v1/renders/{render_id}")
        assert resp.status_code == 200, f"render {render_id} the API accepted reads {resp.status_code}: {resp.text}"
        return resp.json()

    def wait_final(self, render_id: str, within: float = RECOVER_S) -> dict:
        """The render's terminal status body, polled; never a 404 on the way."""
        deadline, body = time.monotonic() + within, None
        while True:
            body = self.status(render_id)
            if body["status"] in TERMINAL:
                return body
            assert time.monotonic() < deadline, f"render {render_id} still {body['status']} after {within} s: {body}"
            time.sleep(0.05)

    def png(self, render_id: str) -> bytes:
        resp = self.get(f"/v1/renders/{render_id}/image.png")
        assert resp.status_code == 200 and resp.content[:4] == b"\x89PNG", resp.text[:200]
        return resp.content

    def kill_holding_a_tile(self, render_id: str, short: str) -> str:
        """SIGKILL worker ``short`` once it holds the lease of a tile of the
        render (it is tracing that tile or has claimed it); the tile's index."""
        redis, name = self.redis.client(), Workers.name(short).encode()
        lease, found = self.key("render", render_id, "lease", ""), []

        def holds() -> bool:
            for key in redis.scan_iter(f"{lease}*"):
                if redis.get(key) == name and not key.endswith(b"stitch"):
                    found.append(key.decode().rsplit(":", 1)[1])
                    return True
            return False

        assert wait_for(holds, RECOVER_S, 0.002), f"{short} never took a tile of render {render_id}"
        self.workers.kill(short)
        return found[0]

    def wait_progress(self, render_id: str, tiles: int = 1, within: float = RECOVER_S) -> dict:
        """The status once ``tiles`` tiles are done, checked to be still unfinished (the fault lands mid-render)."""
        deadline = time.monotonic() + within
        while (body := self.status(render_id))["tiles_done"] < tiles:
            assert body["status"] not in TERMINAL, body
            assert time.monotonic() < deadline, f"render {render_id} made no progress in {within} s: {body}"
            time.sleep(0.01)
        assert body["tiles_done"] < body["tiles_total"], f"the render finished before the fault: {body}"
        return body


@pytest.fixture(scope="module")
def stack(request, tmp_path_factory):
    """The module's own Redis (append-only when the module sets APPENDONLY = True), API and workers w1, w2."""
    appendonly = getattr(request.module, "APPENDONLY", False)
    s = Stack(tmp_path_factory.mktemp("stack"), appendonly)
    try:
        s.start()
        yield s
    finally:
        s.close()


# -- references ----------------------------------------------------------------------
@pytest.fixture(scope="session")
def reference(tmp_path_factory):
    """``reference(data, accel, width, height)``: the PNG bytes ``adagrid render``
    writes for the scene file's own camera at that size (cached per run)."""
    directory, cache = tmp_path_factory.mktemp("ref"), {}

    def png(data: bytes, accel: str, width: int, height: int) -> bytes:
        digest = hashlib.sha256(data).hexdigest()[:16]
        key = (digest, accel, width, height)
        if key not in cache:
            scene = directory / f"{digest}.nff"
            scene.write_bytes(data)
            out = directory / f"{digest}-{accel}-{width}x{height}.png"
            cmd = [sys.executable, "-m", "core.cli", "render", str(scene), "-o", str(out), "--accel", accel,
                   "--width", str(width), "--height", str(height)]
            run = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
            assert run.returncode == 0, f"{' '.join(cmd)} failed: {run.stderr}"
            cache[key] = out.read_bytes()
        return cache[key]

    return png


def flake_nff(level: int) -> bytes:
    """The SPD sphereflake of ``level`` as NFF bytes (level 3: 820 spheres)."""
    import io

    from core.scene.generators import sphereflake
    from core.scene.nff import write_nff

    buf = io.StringIO()
    write_nff(sphereflake(level), buf)
    return buf.getvalue().encode()


#: A render of several seconds for faults to land in: 256 tiles of the 820-sphere
#: flake without an accel (~4 s of tracing on one thread).
SLOW = {"accel": "brute", "width": 384, "height": 384, "tile": 24}


def render_body(accel: str, width: int, height: int, tile: int) -> dict:
    """A render request for the scene's own camera at width x height (what ``reference`` renders)."""
    return {"accel": {"kind": accel}, "tile_size": tile, "camera": {"width": width, "height": height}}
