"""core._jit's guard of numba's on-disk kernel cache: a change to any file a
cached kernel depends on, its own module or a module whose constants it bakes
in, drops the cached kernels; a change elsewhere keeps them."""

from __future__ import annotations

import os
from pathlib import Path

import core
from core._jit import _drop_stale_caches, kernel_sources


def test_the_constants_kernels_bake_in_are_fingerprinted():
    root = Path(core.__file__).parent
    sources = {p.relative_to(root).as_posix() for p in kernel_sources(root)}
    # STACK, the STAT_* slots, the ray-count slots, camera slots, material columns
    assert {"accel/layout.py", "render/stats.py", "render/camera.py", "scene/model.py"} <= sources
    assert {"accel/_traverse.py", "render/_kernels.py"} <= sources
    assert "cli.py" not in sources and "bench/report.py" not in sources


def _touch(path: Path, text: str) -> None:
    path.write_text(text)
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # a later mtime, even on a coarse clock


def test_changing_a_constant_a_kernel_imports_drops_the_cached_kernels(tmp_path):
    root = tmp_path / "core"
    (root / "accel").mkdir(parents=True)
    (root / "__init__.py").write_text("")
    (root / "_jit.py").write_text("JIT = {}\n")
    (root / "accel" / "__init__.py").write_text("")
    (root / "accel" / "kernels.py").write_text(
        "from core._jit import JIT\nfrom core.accel.layout import STACK\n\ndef k():\n    return STACK\n")
    (root / "accel" / "layout.py").write_text("STACK = 64\n")
    (root / "cli.py").write_text("print('not read by any kernel')\n")
    cache = root / "accel" / "__pycache__"
    cache.mkdir()

    def cached() -> Path:
        f = cache / "kernels.k-5.py311.nbi"
        f.write_bytes(b"index")
        return f

    assert _drop_stale_caches(root)  # first run: no stamp yet
    kept = cached()
    assert not _drop_stale_caches(root) and kept.exists()

    _touch(root / "cli.py", "print('edited, still read by no kernel')\n")
    assert not _drop_stale_caches(root) and kept.exists()

    _touch(root / "accel" / "layout.py", "STACK = 65\n")
    assert _drop_stale_caches(root)
    assert not kept.exists(), "a kernel compiled with STACK = 64 must not be reused"
    assert not _drop_stale_caches(root)
