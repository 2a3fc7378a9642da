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


def _core_imports(path):
    """(line, module, names) of every import of core in a source file, those
    inside functions too."""
    import ast

    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name == "core" or a.name.startswith("core."):
                    yield node.lineno, a.name, None
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module \
                and (node.module == "core" or node.module.startswith("core.")):
            yield node.lineno, node.module, [a.name for a in node.names]


def test_service_and_worker_use_only_the_public_face_of_core():
    """core's one face: service and worker import names from ``core`` itself
    (core.__all__), never a module inside it; their benchmark harnesses may
    also import core.bench's face (core.bench.__all__)."""
    from pathlib import Path

    import core
    import core.bench

    root = Path(core.__file__).resolve().parent.parent
    faces = {"core": set(core.__all__), "core.bench": set(core.bench.__all__)}
    seen, bad = 0, []
    for path in sorted((root / "service").rglob("*.py")) + sorted((root / "worker").rglob("*.py")):
        allowed = {"core", "core.bench"} if path.name == "bench.py" else {"core"}
        for line, module, names in _core_imports(path):
            seen += 1
            where = f"{path.relative_to(root)}:{line}"
            if module not in allowed or names is None:
                bad.append(f"{where} imports {module} (use `from core import NAME`)")
            else:
                bad.extend(f"{where}: {module}.{n} is not in {module}.__all__" for n in names if n not in faces[module])
    assert seen > 20  # the walk really read the imports
    assert not bad, "\n".join(bad)


def test_every_public_name_of_core_resolves():
    import core
    import core.bench

    for face in (core, core.bench):
        for name in face.__all__:
            assert getattr(face, name) is not None, f"{face.__name__}.{name}"
