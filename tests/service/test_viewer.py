"""The viewer in a real browser: the system's headless Chromium driven by
Playwright (pytest-playwright's ``page``, launched by executable path: no
browser download) against ``adagrid serve`` run as a subprocess, embedded.

Without Chromium these tests skip, loudly, unless ADAGRID_REQUIRE_BROWSER=1
(``.ci/run`` sets it, after installing Chromium), where they fail instead."""

from __future__ import annotations

import io
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import warnings
from pathlib import Path

import httpx
import numpy as np
import pytest
from PIL import Image

from core.render.camera import eye_rays
from core.scene.model import Camera
from tests.service.conftest import SCENE

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = os.environ.get("ADAGRID_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
DEADLINE_MS = 120_000  #: generous: the service's kernels may compile from cold in its process

#: SCENE at 160 x 120: six 64-pixel tiles
VIEW_SCENE = SCENE.replace(b"resolution 40 30", b"resolution 160 120")
#: line 11 is the first sphere's
BAD_SCENE = SCENE.replace(b"s 0 0 0.6 0.6", b"s 0 0 zz 0.6")


@pytest.fixture(scope="session")
def browser_type_launch_args():
    if not os.path.exists(CHROMIUM):
        message = (f"no Chromium at {CHROMIUM}: the viewer's browser tests did not run "
                   "(apt-get install -y chromium, or set ADAGRID_CHROMIUM)")
        if os.environ.get("ADAGRID_REQUIRE_BROWSER") == "1":
            pytest.fail(message)
        warnings.warn(message)
        pytest.skip(message)
    return {"executable_path": CHROMIUM, "args": ["--no-sandbox"]}


class Served:
    def __init__(self, url: str, proc: subprocess.Popen):
        self.url, self.proc = url, proc

    def api(self, key: str | None = None) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers={"X-API-Key": key} if key else {}, timeout=60)


def _serve(**env) -> Served:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen(
        [sys.executable, "-m", "core.cli", "serve", "--port", str(port)], cwd=ROOT,
        env={**os.environ, "ADAGRID_THREADS": "2", "ADAGRID_REDIS_URL": "", **env},
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    while True:
        try:
            if httpx.get(f"{url}/v1/live", timeout=2).status_code == 200:
                return Served(url, proc)
        except httpx.HTTPError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"adagrid serve did not start: {proc.stderr.read().decode()[-2000:]}")
        time.sleep(0.1)


def _stop(served: Served) -> None:
    served.proc.send_signal(signal.SIGTERM)
    try:
        served.proc.wait(30)
    except subprocess.TimeoutExpired:
        served.proc.kill()
        served.proc.wait()


@pytest.fixture(scope="module")
def server():
    served = _serve()
    yield served
    _stop(served)


@pytest.fixture(scope="module")
def keyed_server():
    served = _serve(ADAGRID_API_KEYS="key-one,key-two")
    yield served
    _stop(served)


def upload(page, data: bytes = VIEW_SCENE, name: str = "scene.nff") -> None:
    page.set_input_files("#file", files=[{"name": name, "mimeType": "application/octet-stream", "buffer": data}])


def wait_image(page, other_than: str = "") -> str:
    """The render id of the next full render drawn on the page."""
    page.wait_for_function(
        "prev => { const c = document.getElementById('image');"
        " return c.dataset.status === 'done' && c.dataset.renderId && c.dataset.renderId !== prev; }",
        arg=other_than, timeout=DEADLINE_MS)
    return page.get_attribute("#image", "data-render-id")


def canvas_rgba(page, selector: str) -> np.ndarray:
    w, h, data = page.evaluate(
        "sel => { const c = document.querySelector(sel);"
        " return [c.width, c.height, Array.from(c.getContext('2d').getImageData(0, 0, c.width, c.height).data)]; }",
        selector)
    return np.array(data, np.uint8).reshape(h, w, 4)


def open_page(page, served: Served) -> None:
    page.set_default_timeout(DEADLINE_MS)
    page.goto(served.url + "/")


def test_the_page_and_its_assets_are_served_locally(server):
    with server.api() as api:
        page = api.get("/")
        assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
        for asset, kind in (("viewer.js", "javascript"), ("viewer.css", "css")):
            resp = api.get(f"/static/{asset}")
            assert resp.status_code == 200 and kind in resp.headers["content-type"], asset
        assert "http" not in page.text.replace("http-equiv", "")  # nothing fetched from elsewhere
        missing = api.get("/static/../settings.py")
        assert missing.status_code == 404 and missing.json()["error"] == "not_found"


def test_an_upload_is_drawn_exactly_as_the_api_encodes_it(page, server):
    open_page(page, server)
    upload(page)
    rid = wait_image(page)
    with server.api() as api:
        png = api.get(f"/v1/renders/{rid}/image.png")
        render = api.get(f"/v1/renders/{rid}").json()
    assert png.status_code == 200
    want = np.asarray(Image.open(io.BytesIO(png.content)).convert("RGB"))
    got = canvas_rgba(page, "#image")
    assert want.shape == (120, 160, 3) and got.shape == (120, 160, 4)
    assert np.array_equal(got[..., :3], want) and (got[..., 3] == 255).all()
    assert want.std() > 0  # a picture, not a blank
    # beside it, the render's figures
    assert page.text_content("#cache") == "built" and render["cache_hit"] is False
    assert page.text_content("#n-it") == f"{render['stats']['per_ray']['N_IT']:.2f}"
    assert page.text_content("#n-ts") == f"{render['stats']['per_ray']['N_TS']:.2f}"
    assert page.text_content("#rays-per-s") not in ("", "–")
    page.wait_for_function("document.getElementById('boxes') !== null")
    assert page.text_content("#sstats").startswith("kindadaptive")


def test_orbiting_renders_again_from_the_cache(page, server):
    open_page(page, server)
    upload(page)
    first = wait_image(page)
    box = page.locator("#stage").bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    for k in range(1, 11):
        page.mouse.move(x + 6 * k, y + 2 * k)
    page.mouse.up()
    second = wait_image(page, other_than=first)
    assert page.text_content("#cache") == "cache hit"
    assert int(page.get_attribute("#image", "data-previews")) >= 1  # the first move asks for one
    with server.api() as api:
        a, b = api.get(f"/v1/renders/{first}").json(), api.get(f"/v1/renders/{second}").json()
        preview = api.get(f"/v1/renders/{page.get_attribute('#image', 'data-last-preview')}").json()
    assert (preview["width"], preview["height"]) == (40, 30) and preview["status"] in ("done", "cancelled")
    assert b["cache_hit"] is True and (b["width"], b["height"]) == (160, 120)
    assert a["camera"]["at"] == b["camera"]["at"] and a["camera"]["from"] != b["camera"]["from"]
    ea, eb, at = (np.array(v) for v in (a["camera"]["from"], b["camera"]["from"], a["camera"]["at"]))
    assert np.linalg.norm(ea - at) == pytest.approx(np.linalg.norm(eb - at))  # an orbit keeps the distance


def test_the_page_projects_points_as_the_renderer_traces_them(page, server):
    """The overlay's camera model is core's: the point a pixel's eye ray meets
    is drawn at that pixel's centre, for wide, tall and tilted views."""
    open_page(page, server)
    for cam in (Camera(eye=(2, -5, 1.5), at=(0, 0, 0.5), up=(0, 0.3, 1), angle=40, width=160, height=120),
                Camera(eye=(-3, 1, 4), at=(0.5, 0, 0), up=(1, 0, 0), angle=65, width=48, height=90)):
        o, d, _ = eye_rays(cam)
        pts = o + 3.7 * d
        got = np.array(page.evaluate(
            "([cam, pts]) => { const f = cameraFrame(cam);"
            " return pts.map(p => project(f, cam, p, v3.dot(v3.sub(p, f.eye), f.fwd))); }",
            [{"eye": cam.eye, "at": cam.at, "up": cam.up, "angle": cam.angle, "width": cam.width,
              "height": cam.height}, pts.tolist()]))
        ys, xs = np.mgrid[0:cam.height, 0:cam.width]
        want = np.stack([xs.ravel() + 0.5, ys.ravel() + 0.5], axis=1)
        assert np.abs(got - want).max() < 1e-6


def test_the_accel_overlay_draws_when_toggled(page, server):
    open_page(page, server)
    upload(page)
    wait_image(page)
    page.wait_for_function("document.getElementById('boxes') !== null")
    assert not canvas_rgba(page, "#overlay-canvas")[..., 3].any()
    page.check("#overlay")
    page.wait_for_function("Number(document.getElementById('overlay-canvas').dataset.boxes) > 0")
    drawn = canvas_rgba(page, "#overlay-canvas")[..., 3] > 0
    assert drawn.sum() > 100
    assert canvas_rgba(page, "#image")[..., 3].all()  # the image under it stays
    page.uncheck("#overlay")
    assert not canvas_rgba(page, "#overlay-canvas")[..., 3].any()


def test_a_bad_file_shows_the_services_error_with_its_line(page, server):
    open_page(page, server)
    upload(page, BAD_SCENE, "bad.nff")
    page.wait_for_selector("#error:not([hidden])")
    text = page.text_content("#error")
    assert "line 11" in text and "'zz' is not a number" in text and "bad.nff" in text, text
    assert page.get_attribute("#image", "data-render-id") in (None, "")
    # the same, dropped on the page
    dropped = page.evaluate_handle(
        "text => { const dt = new DataTransfer(); dt.items.add(new File([text], 'dropped.nff')); return dt; }",
        BAD_SCENE.decode())
    page.dispatch_event("#drop", "drop", {"dataTransfer": dropped})
    page.wait_for_function("document.getElementById('error').textContent.includes('dropped.nff')")
    assert "line 11" in page.text_content("#error")


def test_api_keys_the_page_asks_and_each_key_sees_its_own(page, keyed_server):
    open_page(page, keyed_server)
    page.wait_for_selector("#keyform:not([hidden])")
    page.fill("#apikey", "not-a-key")
    page.click("#keysave")
    page.wait_for_function("document.getElementById('error').textContent.includes('ADAGRID_API_KEYS')")
    assert page.is_visible("#keyform")

    page.fill("#apikey", "key-one")
    page.click("#keysave")
    page.wait_for_selector("#keyform", state="hidden")
    upload(page)
    rid = wait_image(page)
    with keyed_server.api("key-one") as one, keyed_server.api("key-two") as two:
        assert one.get(f"/v1/renders/{rid}").status_code == 200
        assert two.get(f"/v1/renders/{rid}").status_code == 404
        assert two.get(f"/v1/renders/{rid}/accel").status_code == 404
        assert one.get(f"/v1/renders/{rid}/accel").status_code == 200
    scene_id = page.get_attribute("#image", "data-scene-id")
    listed = "Array.from(document.querySelectorAll('#scenes option'), o => o.value).filter(Boolean)"
    assert page.evaluate(listed) == [scene_id]

    # another key: nothing of the first shows
    page.click("#keychange")
    page.fill("#apikey", "key-two")
    page.click("#keysave")
    page.wait_for_selector("#keyform", state="hidden")
    assert page.evaluate(listed) == []
    assert page.get_attribute("#image", "data-render-id") == ""
    assert not canvas_rgba(page, "#image")[..., 3].any() and page.text_content("#stats") == ""

    # back to the first key, after a reload: its scene is listed again and renders
    page.reload()
    page.wait_for_selector("#keyform", state="hidden")
    page.click("#keychange")
    page.fill("#apikey", "key-one")
    page.click("#keysave")
    page.wait_for_selector("#keyform", state="hidden")
    assert page.evaluate(listed) == [scene_id]
    page.select_option("#scenes", scene_id)
    again = wait_image(page, other_than=rid)
    assert page.text_content("#cache") == "cache hit" and again != rid
