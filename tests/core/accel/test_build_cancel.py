"""Builds stop when their caller's ``cancelled()`` says so, at every check
point, and ``cancelled`` is a keyword of the build call, never a build
parameter (issue 16, item 10)."""

from __future__ import annotations

import numpy as np
import pytest

from core.accel.factory import BUILD_HOOKS, BUILDERS, accel_params, build_accel, resolve_params
from core.errors import AdagridError, Cancelled
from core.scene.generators import generate


@pytest.fixture(scope="module")
def scene():
    return generate("tree", 4)


def _checks(scene, kind) -> int:
    calls = []
    build_accel(scene, kind, cancelled=lambda: calls.append(1) and False)
    return len(calls)


@pytest.mark.parametrize("kind", sorted(BUILDERS))
def test_cancelled_is_no_build_parameter(scene, kind):
    assert not set(BUILD_HOOKS) & set(accel_params(kind))
    with pytest.raises(AdagridError, match="takes no parameter cancelled"):
        resolve_params(kind, {"cancelled": None})
    plain = build_accel(scene, kind)
    watched = build_accel(scene, kind, cancelled=lambda: False)
    assert watched.params == plain.params and "cancelled" not in watched.params
    for a, b in zip(plain.arrays, watched.arrays):
        assert np.array_equal(a, b)


@pytest.mark.parametrize("kind", sorted(BUILDERS))
def test_a_cancel_seen_at_any_check_stops_the_build(scene, kind):
    n = _checks(scene, kind)
    assert n >= 2  # before and after the builder, at least
    for stop_at in range(1, n + 1):
        calls = []

        def cancelled():
            calls.append(1)
            return len(calls) >= stop_at

        with pytest.raises(Cancelled, match="cancelled during"):
            build_accel(scene, kind, cancelled=cancelled)
        assert len(calls) == stop_at  # stopped at the first true answer


def test_adaptive_checks_between_its_phases_and_per_local_grid(scene):
    s = build_accel(scene, "adaptive")
    # start boxes, hierarchy, voxelization: one each; orphans; a merge pass or more; one per local grid; the ends
    assert _checks(scene, "adaptive") >= 4 + s.stats["merge_passes"] + s.stats["local_grids"]


def test_cancelled_is_not_a_user_mistake():
    assert not issubclass(Cancelled, AdagridError)  # the service never answers it as a 4xx, workers never fail on it
