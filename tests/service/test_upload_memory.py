"""Peak memory of uploads, measured on a real ``adagrid serve`` process.

Each test starts the server as a subprocess on a free port, uploads a
generated scene of tens of MB and reads the server's peak RSS (VmHWM in
/proc/PID/status) around it, after resetting the peak to the current RSS
(``echo 5 > /proc/PID/clear_refs``), so the growth is the upload's own.
Uploads were ~4x the file size (eight 63 MB uploads at once peaked at 1.99
GB); streamed, one upload needs the stored bytes, the parse arrays and
small buffers (see ``per_upload_bound``)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys

import httpx
import numpy as np
import pytest

from tests.worker.conftest import REDIS_URL, RUN_PREFIX, RUN_TAG, redis_db, wait_for  # noqa: F401 (fixture)

MB = 2**20
#: Triangles of the generated scene: ~24 MB of NFF (116 bytes a triangle).
N_TRIANGLES = 210_000
SERVER_START_S = 120  #: imports and numba's cache load, from cold on a slow machine


def big_scene(n_tri: int = N_TRIANGLES, seed: int = 0) -> bytes:
    """An NFF file of ``n_tri`` small random triangles (``p 3``, 9 decimals)
    and one light: ~116 bytes a triangle."""
    rng = np.random.default_rng(seed)
    v = (rng.uniform(-10, 10, (n_tri, 1, 3)) + rng.uniform(0, 1, (n_tri, 3, 3))).reshape(n_tri, 9)
    tri = "p 3\n%.9f %.9f %.9f\n%.9f %.9f %.9f\n%.9f %.9f %.9f\n"
    return ("l 0 0 30\n" + "".join([tri % tuple(row) for row in v.tolist()])).encode()


def per_upload_bound(size: int, n_tri: int) -> int:
    """Bytes one upload may add to the server's peak RSS: 2.5x the file
    (``size``) and the parsed scene's arrays (144 bytes a triangle: vertices
    and normals, float64 (n, 3, 3) each).

    The file's one bytes object (the store keeps it), the scene, and 1.5x the
    file for the rest: the reader's buffers (~94 bytes a triangle, 0.8x this
    file), temporaries and the allocator's fragments.  On the 23 MiB scene of
    this module, an upload was measured at 6.3x the file before uploads were
    streamed (146 MiB: the body, joined, replayed, read again and split into
    lines, ~2.4x alone) and 3.0x after (69 MiB), against this bound's 3.7x:
    one more copy of the file (4.0x) fails it."""
    return int(2.5 * size + 144 * n_tri)


def _status_kb(pid: int, field: str) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024
    raise AssertionError(f"no {field} in /proc/{pid}/status")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``adagrid serve`` as a subprocess, with its peak RSS readable."""

    def __init__(self, tmp_path, redis: bool = False, **env: str):
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        cmd = [sys.executable, "-m", "core.cli", "serve", "--port", str(self.port)]
        environ = {**os.environ, "ADAGRID_THREADS": "1", "ADAGRID_API_KEYS": "", **env}
        environ.pop("ADAGRID_REDIS_URL", None)
        if redis:
            cmd += ["--redis", REDIS_URL]
            environ |= {"ADAGRID_KEY_PREFIX": RUN_PREFIX, "ADAGRID_QUEUE": f"test-{RUN_TAG}-uploads"}
        self.log = open(tmp_path / "serve.log", "wb")
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT, env=environ)
        self.http = httpx.Client(base_url=self.url, timeout=120)
        if not wait_for(self._live, SERVER_START_S, every_s=0.1):
            self.close()
            raise AssertionError(f"adagrid serve did not answer within {SERVER_START_S} s: "
                                 f"{(tmp_path / 'serve.log').read_text()[-2000:]}")

    def _live(self) -> bool:
        if self.proc.poll() is not None:
            raise AssertionError(f"adagrid serve exited with {self.proc.returncode}")
        try:
            return self.http.get("/v1/live").status_code == 200
        except httpx.TransportError:
            return False

    def upload(self, data: bytes, filename: str = "big.nff", multipart: bool = False) -> httpx.Response:
        if multipart:
            return self.http.post("/v1/scenes", files={"file": (filename, data)})
        return self.http.post(f"/v1/scenes?filename={filename}", content=data)

    def reset_peak(self) -> int:
        """Set the peak RSS to the current RSS; the current RSS."""
        with open(f"/proc/{self.proc.pid}/clear_refs", "w") as f:
            f.write("5")
        return _status_kb(self.proc.pid, "VmRSS")

    def peak(self) -> int:
        return _status_kb(self.proc.pid, "VmHWM")

    def close(self) -> None:
        self.http.close()
        self.proc.terminate()
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)
        self.log.close()


@pytest.fixture(scope="module")
def scene() -> bytes:
    return big_scene()


def _measure(server: Server, data: bytes, multipart: bool = False) -> int:
    """The server's peak RSS growth over one upload of ``data`` (after a small
    warm-up upload, which loads the readers and kernels)."""
    assert server.upload(big_scene(200, seed=1), "warm.nff", multipart).status_code == 201
    base = server.reset_peak()
    resp = server.upload(data, multipart=multipart)
    assert resp.status_code == 201, resp.text
    assert resp.json()["n_triangles"] == N_TRIANGLES
    return server.peak() - base


def _report(label: str, size: int, growth: int, bound: int) -> str:
    return (f"{label}: file {size / MB:.1f} MiB, peak RSS growth {growth / MB:.1f} MiB = "
            f"{growth / size:.2f}x the file (bound {bound / MB:.1f} MiB = {bound / size:.2f}x)")


@pytest.mark.parametrize("multipart", [False, True], ids=["raw", "multipart"])
def test_one_upload_costs_the_file_once_plus_its_parse_arrays(tmp_path, scene, multipart):
    server = Server(tmp_path)
    try:
        growth = _measure(server, scene, multipart)
    finally:
        server.close()
    bound = per_upload_bound(len(scene), N_TRIANGLES)
    line = _report(f"embedded {'multipart' if multipart else 'raw'}", len(scene), growth, bound)
    print(line)
    assert growth <= bound, line


def test_one_upload_into_redis_costs_the_file_once_plus_its_parse_arrays(tmp_path, scene, redis_db):
    server = Server(tmp_path, redis=True)
    try:
        growth = _measure(server, scene)
        stored = [k for k in redis_db.scan_iter(match=f"{RUN_PREFIX}*") if redis_db.type(k) == b"hash"
                  and redis_db.hget(k, "data") == scene]
        assert len(stored) == 1  # the bytes went to Redis under this run's prefix
    finally:
        server.close()
    bound = per_upload_bound(len(scene), N_TRIANGLES)
    line = _report("redis raw", len(scene), growth, bound)
    print(line)
    assert growth <= bound, line


def _send_head(port: int, length: int) -> socket.socket:
    """A raw upload's request line and headers (Content-Length ``length``),
    with none of the body yet."""
    sock = socket.create_connection(("127.0.0.1", port), timeout=120)
    sock.sendall(f"POST /v1/scenes?filename=big.nff HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                 f"Content-Type: application/octet-stream\r\nContent-Length: {length}\r\n"
                 "Connection: close\r\n\r\n".encode())
    return sock


def _read_response(sock: socket.socket) -> tuple[int, dict[str, str], bytes]:
    """(status, lower-cased headers, body) of the one response on ``sock``."""
    raw = b""
    while chunk := sock.recv(65536):
        raw += chunk
    sock.close()
    head, _, body = raw.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    headers = dict(line.split(": ", 1) for line in lines[1:])
    return int(lines[0].split()[1]), {k.lower(): v for k, v in headers.items()}, body


def test_uploads_beyond_the_slots_get_429_and_memory_stays_bounded_by_the_slots(tmp_path):
    """Two slots held by uploads whose last byte has not arrived: four more are
    refused at once (429, Retry-After), none is a 5xx, and the two, released,
    parse side by side within two uploads' bound."""
    slots = 2
    files = [big_scene(N_TRIANGLES, seed=s) for s in (2, 3)]  # two scenes: both stored
    server = Server(tmp_path, ADAGRID_MAX_PARALLEL_UPLOADS=str(slots))
    try:
        assert server.upload(big_scene(200, seed=1), "warm.nff").status_code == 201
        base = server.reset_peak()
        holders = []
        for data in files:
            sock = _send_head(server.port, len(data))
            sock.sendall(data[:-1])  # the server reads as it comes: this slot is taken
            holders.append(sock)
        refused = [_read_response(_send_head(server.port, len(files[0]))) for _ in range(4)]
        for status, headers, body in refused:
            assert status == 429 and headers.get("retry-after") == "1", (status, body)
            assert b"ADAGRID_MAX_PARALLEL_UPLOADS" in body
        for sock, data in zip(holders, files):
            sock.sendall(data[-1:])
        answers = [_read_response(sock) for sock in holders]
        growth = server.peak() - base
        assert [status for status, _, _ in answers] == [201, 201], [body[:300] for _, _, body in answers]
        assert server.upload(big_scene(100, seed=4), "after.nff").status_code == 201  # the slots are free
    finally:
        server.close()
    size = max(len(d) for d in files)
    bound = slots * per_upload_bound(size, N_TRIANGLES)
    line = _report(f"{slots} at once", size, growth, bound)
    print(line)
    assert growth <= bound, line


@pytest.mark.parametrize("multipart", [False, True], ids=["raw", "multipart"])
def test_an_endless_body_is_413_before_more_than_the_limit_is_read(multipart):
    """No Content-Length (chunked) and a body that never ends: the upload is
    refused with 413 JSON once the limit (plus the multipart framing) has
    arrived, and no further chunk is pulled from the client."""
    import asyncio
    import json

    from service.main import create_app
    from service.scenes import _FRAMING
    from service.settings import Settings

    limit, chunk = 100_000, b"s 0 0 0 1\n" * 1000  # 10 kB a message
    ctype = b"multipart/form-data; boundary=XyZ" if multipart else b"application/octet-stream"
    first = b'--XyZ\r\nContent-Disposition: form-data; name="file"; filename="a.nff"\r\n\r\n' if multipart else b""
    app = create_app(Settings(redis_url=None, threads=1, max_upload_bytes=limit))
    pulled, sent = [], []

    async def receive():
        if len(pulled) >= 1000:  # 10 MB: far past the limit, so the test ends if the cap fails
            return {"type": "http.request", "body": b"", "more_body": False}
        pulled.append(first + chunk if not pulled else chunk)
        return {"type": "http.request", "body": pulled[-1], "more_body": True}

    async def send(message):
        sent.append(message)

    scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": "POST", "scheme": "http",
             "path": "/v1/scenes", "raw_path": b"/v1/scenes", "query_string": b"filename=a.nff", "root_path": "",
             "headers": [(b"host", b"test"), (b"content-type", ctype), (b"transfer-encoding", b"chunked")],
             "client": ("127.0.0.1", 1), "server": ("test", 80), "state": {}}
    asyncio.run(app(scope, receive, send))
    start = next(m for m in sent if m["type"] == "http.response.start")
    body = json.loads(b"".join(m.get("body", b"") for m in sent if m["type"] == "http.response.body"))
    assert start["status"] == 413 and body["error"] == "payload_too_large", body
    assert "ADAGRID_MAX_UPLOAD_BYTES" in body["detail"]
    cap = limit + (_FRAMING if multipart else 0)
    assert sum(map(len, pulled)) <= cap + len(first) + len(chunk)  # stopped at the first message past the cap
    app.state.uploads.close()
