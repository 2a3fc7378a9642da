"""The README's viewer screenshots: ``adagrid serve`` (embedded) on a free
port, the system's Chromium through Playwright, the sphereflake and the
teapot in a stadium uploaded through the page, the accel overlay on.

    python benchmarks/viewer/screenshots.py [--chromium /usr/bin/chromium]

writes benchmarks/viewer/sphereflake.png and benchmarks/viewer/stadium.png."""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
from playwright.sync_api import sync_playwright

from core.scene.generators import sphereflake, stadium
from core.scene.nff import write_nff

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    args = ap.parse_args()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = f"http://127.0.0.1:{port}"
    server = subprocess.Popen([sys.executable, "-m", "core.cli", "serve", "--port", str(port)], cwd=ROOT,
                              env={**os.environ, "ADAGRID_REDIS_URL": ""})
    try:
        while True:
            try:
                if httpx.get(f"{url}/v1/live", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.2)
        with tempfile.TemporaryDirectory() as tmp, sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=args.chromium, args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1000, "height": 640})
            page.set_default_timeout(600_000)
            for name, scene in (("sphereflake", sphereflake()), ("stadium", stadium())):
                path = Path(tmp) / f"{name}.nff"
                write_nff(scene, path)
                page.goto(url + "/")
                page.select_option("#size", "512")
                page.set_input_files("#file", str(path))
                page.wait_for_function("document.getElementById('image').dataset.status === 'done'"
                                       " && document.getElementById('boxes') !== null")
                page.check("#overlay")
                page.wait_for_function("Number(document.getElementById('overlay-canvas').dataset.boxes) > 0")
                page.locator("main").screenshot(path=HERE / f"{name}.png")
                print(f"wrote {HERE / f'{name}.png'}: {page.text_content('#status')}")
            browser.close()
    finally:
        server.terminate()
        server.wait(30)
    return 0


if __name__ == "__main__":
    sys.exit(main())
