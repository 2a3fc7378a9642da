"""Brute force: every ray tests every primitive.  The reference every other
accel is checked against; never meant for rendering large scenes."""

from __future__ import annotations

from core.accel.layout import KIND_BRUTE, make_accel


def build(scene, *, cancelled=None) -> tuple:
    """(AccelArrays of kind KIND_BRUTE with no arrays, stats dict).  Nothing to
    cancel (``cancelled``: core.accel.factory.BUILD_HOOKS)."""
    accel = make_accel(KIND_BRUTE)
    return accel, {"memory_bytes": int(sum(a.nbytes for a in accel)), "prims": scene.n_prims}
