"""Stress suite, exactness and bounds (issue 7): every stress scene through
every accel, on the suite's hard ray families, against brute force;
bounded traversal steps per query; bounded build memory."""

from __future__ import annotations

import numpy as np
import pytest

from core.accel._grid_build import MAX_CELLS, MAX_REFS_PER_ITEM
from core.accel._adaptive_grids import FAMILY_REFS_PER_ITEM
from core.accel.adaptive_invariants import check_accel
from core.accel.bvh import check_bvh
from core.accel.layout import KIND_GRID
from core.accel.query import intersect_prims, occluded
from core.accel.factory import build_accel
from core.bench.stress import (
    ACCELS,
    build_all,
    cells_of,
    mismatches,
    per_query_steps,
    step_bound,
    stress_rays,
)
from core.scene.stress_scenes import STRESS_SCENES, coincident
from tests.core.shared import block_rays

#: The 100k coincident triangles get their own test with a handful of rays.
CASES = [c for c in STRESS_SCENES if c != "coincident"]


@pytest.fixture(scope="module")
def built_cases():
    cache = {}

    def get(case):
        if case not in cache:
            scene = STRESS_SCENES[case]()
            built = build_all(scene)
            cache[case] = (scene, built, stress_rays(scene, built, n=96, seed=3))
        return cache[case]

    return get


@pytest.mark.parametrize("case", CASES)
def test_every_accel_equals_brute_force(built_cases, case):
    scene, built, rays = built_cases(case)
    ref_t, ref_p = intersect_prims(scene, built["brute"], rays.o, rays.d, rays.tmin)
    assert np.all(np.isfinite(ref_t) | (ref_p < 0)) and not np.any(np.isnan(ref_t))
    for label, st in built.items():
        t, p = intersect_prims(scene, st, rays.o, rays.d, rays.tmin)
        bad = mismatches(scene, rays, ref_t, ref_p, t, p)
        families = sorted(set(rays.family[bad]))
        assert len(bad) == 0, f"{case}/{label}: {len(bad)} mismatches in families {families}"
        # The tie rule makes accels agree bit for bit, not just within the rule.
        assert np.array_equal(p, ref_p) and np.array_equal(t, ref_t), f"{case}/{label}: not bit-identical"
        # Any-hit agrees with nearest-hit on the same rays.
        assert np.array_equal(occluded(scene, st, rays.o, rays.d, rays.tmin), ref_p >= 0), f"{case}/{label}"


def _views(scene):
    """Eye rays in 8 x 8 tiles (packets) from outside and from inside the
    scene's box, wide and narrow: (origins, directions)."""
    b = scene.bounds()
    c = 0.5 * (b[:3] + b[3:])
    ext = float(np.max(b[3:] - b[:3])) or max(1.0, float(np.max(np.abs(c))))
    for eye, at in ((c + np.array([1.3, -1.1, 0.7]) * ext, c),
                    (c + np.array([-0.2, 0.1, 0.05]) * ext, c + np.array([0.3, 0.2, -0.1]) * ext)):
        for fov in (0.9, 0.05):
            yield block_rays(eye, at, n=32, fov=fov)


@pytest.mark.parametrize("case", CASES)
def test_packets_equal_brute_force(built_cases, case):
    """Packets (core.accel._packet), with the grids too fine for them walked
    lane by lane, on the suite's rays and on coherent views of each stress
    scene: bit for bit brute force's answers."""
    scene, built, rays = built_cases(case)
    batches = [(rays.o, rays.d, rays.tmin)] + [(o, d, np.zeros(len(o))) for o, d in _views(scene)]
    for o, d, tmin in batches:
        ref_t, ref_p = intersect_prims(scene, built["brute"], o, d, tmin)
        for label, st in built.items():
            if int(st.arrays.kind[0]) != KIND_GRID:
                continue
            t, p = intersect_prims(scene, st, o, d, tmin, packets=True)
            assert np.array_equal(p, ref_p) and np.array_equal(t, ref_t), \
                f"{case}/{label}: {np.sum((p != ref_p) | (t != ref_t))} of {len(o)} rays differ"
            assert np.array_equal(occluded(scene, st, o, d, tmin, packets=True), ref_p >= 0), f"{case}/{label}"


@pytest.mark.parametrize("case", CASES)
def test_traversal_steps_are_bounded(built_cases, case):
    scene, built, rays = built_cases(case)
    rng = np.random.default_rng(5)
    sample = rng.choice(len(rays.o), size=min(24, len(rays.o)), replace=False)
    for label, st in built.items():
        if label == "brute":
            continue
        bound = step_bound(st)
        steps = per_query_steps(scene, st, rays, sample)
        assert steps[:, 0].max() <= bound, f"{case}/{label}: {steps[:, 0].max()} steps > bound {bound}"
        if int(st.arrays.kind[0]) == KIND_GRID:
            # Tighter, per grid actually entered: a grid's DDA crosses at most
            # rx + ry + rz - 2 voxels.
            per_grid = int((st.arrays.grid_res.sum(axis=1) - 2).clip(min=1).max())
            assert np.all(steps[:, 0] <= steps[:, 1] * per_grid), f"{case}/{label}"


@pytest.mark.parametrize("case", CASES)
def test_builds_are_valid_and_memory_is_bounded(built_cases, case):
    scene, built, _ = built_cases(case)
    n = scene.n_prims
    for label, st in built.items():
        acc = st.arrays
        if int(acc.kind[0]) == KIND_GRID:
            assert cells_of(st) <= MAX_CELLS, f"{case}/{label}"
            # Each grid's item lists are capped per item it bins (primitives
            # plus child grids), so all of them together per (n + grids).
            assert len(acc.items) <= FAMILY_REFS_PER_ITEM * (n + len(acc.grid_res)), f"{case}/{label}"
            if label.startswith("regular"):
                assert len(acc.items) <= MAX_REFS_PER_ITEM * max(n, 1), f"{case}/{label}"
            if label.startswith("adaptive"):
                check_accel(acc, scene, max_cells=MAX_CELLS)
        elif label == "bvh":
            check_bvh(acc, scene.prim_bounds())


@pytest.mark.parametrize("case", ["teapot_in_stadium", "plane_patch", "flat_two_axes", "mixed_scales"])
def test_a_small_cell_budget_is_respected(case):
    scene = STRESS_SCENES[case]()
    for kind, params in (("regular", {"resolution": "cubic"}), ("regular", {"resolution": "axis"}),
                         ("adaptive", {}), ("adaptive", {"max_levels": 2})):
        st = build_accel(scene, kind, max_cells=300, **params)
        assert cells_of(st) <= 300, f"{case}/{kind}{params}: {cells_of(st)} cells"


def test_coincident_triangles_build_small_and_tie_to_the_first():
    scene = coincident()
    n = scene.n_prims
    rng = np.random.default_rng(2)
    o = np.concatenate([rng.uniform(-0.5, 0.5, (6, 2)), np.full((6, 1), 3.0)], axis=1)
    o = np.concatenate([o, o * [1, 1, -1], [[0.0, 0.0, 0.0], [-1.0, -1.0, 0.1]]])
    d = np.concatenate([-o[:12] + rng.uniform(-0.2, 0.2, (12, 3)) * [1, 1, 0], [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]])
    tmin = np.zeros(len(o))
    ref_t, ref_p = intersect_prims(scene, build_accel(scene, "brute"), o, d, tmin)
    assert np.all(ref_p[:12] == 0), "brute force breaks the tie rule"
    for label, kind, params in ACCELS[1:]:
        st = build_accel(scene, kind, **params)
        assert len(st.arrays.items) <= FAMILY_REFS_PER_ITEM * (n + len(st.arrays.grid_res)), label
        t, p = intersect_prims(scene, st, o, d, tmin)
        assert np.array_equal(p, ref_p) and np.array_equal(t, ref_t), label
