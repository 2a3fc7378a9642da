"""Benchmarks: ``adagrid bench`` (core.bench.cli) and the helpers the
service's and the worker's own benchmarks (service/bench.py, worker/bench.py)
share with it.  This is core.bench's face: those harnesses import only the
names below (tests/service/test_layering.py)."""

from __future__ import annotations

from core._face import lazy_face

_EXPORTS = {
    "seconds": "core.bench.timing",
    "best_of_alternating": "core.bench.timing",
    "BEST_OF": "core.bench.parallel",
    "SAMPLINGS": "core.bench.parallel",
    "speedup_row": "core.bench.parallel",
    "speedup_table": "core.bench.parallel",
}

__all__, __getattr__ = lazy_face(__name__, _EXPORTS)
