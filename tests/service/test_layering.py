"""The package layering: core imports nothing of the service stack; service
and worker never import each other, except worker.protocol, the job protocol
both sides share, which imports nothing of either stack."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

_PROBE = """
import importlib, json, pkgutil, sys
pkg = importlib.import_module({pkg!r})
for m in pkgutil.walk_packages(pkg.__path__, {pkg!r} + "."):
    if m.name.endswith("__main__"):
        continue
    importlib.import_module(m.name)
print(json.dumps(sorted(sys.modules)))
"""


def _loaded(probe: str) -> list[str]:
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _modules_after_importing_all_of(pkg: str) -> list[str]:
    return _loaded(_PROBE.format(pkg=pkg))


@pytest.mark.parametrize("pkg, forbidden", [
    ("core", {"service", "worker", "fastapi", "starlette", "rq", "redis", "uvicorn"}),
    ("service", set()),  # of worker, only worker.protocol: below
    ("worker", {"service", "fastapi", "starlette"}),
])
def test_package_imports_nothing_it_must_not(pkg, forbidden):
    loaded = {m.split(".")[0] for m in _modules_after_importing_all_of(pkg)}
    assert pkg in loaded  # the probe really imported it
    assert not (loaded & forbidden), f"{pkg} pulls in {sorted(loaded & forbidden)}"


def test_service_imports_only_the_protocol_of_worker():
    loaded = _modules_after_importing_all_of("service")
    of_worker = {m for m in loaded if m == "worker" or m.startswith("worker.")}
    assert "worker.protocol" in of_worker  # the probe saw the service use it
    assert of_worker == {"worker", "worker.protocol"}, f"service pulls in {sorted(of_worker)}"


def test_protocol_imports_neither_stack():
    """worker.protocol loads none of service, RQ, Redis or FastAPI (nor core or
    numpy, which it imports only inside the functions that need them)."""
    loaded = {m.split(".")[0] for m in _loaded("import json, sys, worker.protocol; print(json.dumps(sorted(sys.modules)))")}
    forbidden = {"service", "rq", "redis", "fastapi", "starlette", "core", "numpy"}
    assert "worker" in loaded
    assert not (loaded & forbidden), f"worker.protocol pulls in {sorted(loaded & forbidden)}"
