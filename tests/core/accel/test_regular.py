"""Grid resolution rules, voxel binning and the regular-grid builder."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.accel import build_accel
from core.accel._grid_build import (
    check_grid_accel,
    cubic_resolution,
    fill_cells,
    grid_resolution,
    pad_box,
    pad_epsilon,
)
from core.accel._robust import EPS_COORD, EPS_EXTENT
from core.errors import AdagridError
from core.scene.model import Scene
from tests.core.shared import assert_matches_brute, random_rays, random_scene


@pytest.mark.parametrize("n,expect", [(0, 1), (1, 1), (7, 2), (8, 2), (9, 3), (1000, 10), (1001, 11), (7382, 20), (10**6, 100), (10**6 + 1, 101)])
def test_cubic_resolution_is_the_exact_ceiling_cube_root(n, expect):
    assert cubic_resolution(n) == (expect,) * 3


def test_cubic_resolution_respects_max_cells():
    assert cubic_resolution(10**6, max_cells=1000) == (10, 10, 10)


def test_grid_resolution_is_eq5_for_a_solid_box():
    box = [0.0, 0.0, 0.0, 4.0, 2.0, 1.0]
    for n, lam in ((1, 1.0), (100, 1.0), (1000, 2.0), (12345, 0.5)):
        s = (4.0 * 2.0 * 1.0 / (lam * n)) ** (1 / 3)
        expect = tuple(max(1, math.ceil(x / s)) for x in (4.0, 2.0, 1.0))
        assert grid_resolution(box, n, lam) == expect


def test_flat_and_thin_boxes_use_the_lower_dimensional_form():
    n = 1000
    # Exactly flat: the 2D form, one voxel across.
    assert grid_resolution([0, 0, 0, 2.0, 1.0, 0.0], n) == tuple(
        math.ceil(x * math.sqrt(n / 2.0)) for x in (2.0, 1.0)
    ) + (1,)
    # Nearly flat: the same, not density * n * (voxel / thickness) slivers.
    flat = grid_resolution([0, 0, 0, 2.0, 1.0, 1e-7], n)
    assert flat[2] == 1 and flat[0] * flat[1] < 3 * n
    # A line: the 1D form.
    assert grid_resolution([0, 0, 0, 0.0, 5.0, 1e-9], n) == (1, n, 1)
    # A point or nothing: one voxel.
    assert grid_resolution([1, 1, 1, 1, 1, 1], n) == (1, 1, 1)
    assert grid_resolution([0, 0, 0, 1, 1, 1], 0) == (1, 1, 1)


def test_grid_resolution_cap():
    res = grid_resolution([0, 0, 0, 1, 2, 3], 10**7, 1.0, max_cells=5000)
    assert res[0] * res[1] * res[2] <= 5000
    assert res[0] <= res[1] <= res[2] and res[0] >= 1


def test_pad_epsilon_scales_with_extent_and_magnitude():
    e1 = pad_epsilon([0, 0, 0, 1, 1, 1])
    assert e1 == pytest.approx(EPS_EXTENT * 1 + EPS_COORD * 1)
    assert pad_epsilon([0, 0, 0, 1000, 1, 1]) == pytest.approx(1000 * e1, rel=1e-2)
    far = pad_epsilon([1e6, 0, 0, 1e6 + 1, 1, 1])
    assert far > 1e6 * EPS_COORD and far > 1000 * np.spacing(1e6)
    assert pad_epsilon([0.0] * 6) > 0
    b = pad_box([0.0, 0, 0, 1, 1, 1])
    assert np.allclose(b, [-e1, -e1, -e1, 1 + e1, 1 + e1, 1 + e1])
    assert pad_box(np.zeros((3, 6))).shape == (3, 6)


def naive_fill(boxes, grid_box, res, eps):
    """Slow reference: voxel by voxel, every padded box that overlaps it."""
    lo, hi = np.asarray(grid_box[:3]), np.asarray(grid_box[3:])
    cs = (hi - lo) / np.asarray(res)
    cells = []
    for iz in range(res[2]):
        for iy in range(res[1]):
            for ix in range(res[0]):
                vlo = lo + cs * [ix, iy, iz]
                vhi = vlo + cs
                cells.append({i for i, b in enumerate(boxes) if np.all(b[:3] - eps <= vhi) and np.all(b[3:] + eps >= vlo)})
    return cells


def test_fill_cells_matches_naive_binning():
    rng = np.random.default_rng(0)
    lo = rng.random((80, 3)) * 9 - 1
    boxes = np.c_[lo, lo + rng.random((80, 3)) * 2]
    boxes[:10, 3:] = boxes[:10, :3]  # points
    boxes[10:15, 2] = boxes[10:15, 5] = 2.0  # flat, exactly on a voxel plane
    grid_box = np.array([0.0, 0.0, 0.0, 8.0, 8.0, 8.0])
    res = (4, 3, 5)
    start, items = fill_cells(boxes, grid_box, res, eps=1e-9)
    ref = naive_fill(boxes, grid_box, res, 1e-9)
    assert len(start) == 4 * 3 * 5 + 1 and start[0] == 0 and start[-1] == len(items)
    for c, want in enumerate(ref):
        got = items[start[c]:start[c + 1]]
        assert list(got) == sorted(got)  # ascending, no duplicates
        assert set(got.tolist()) == want, f"voxel {c}"


def clip_polygon(poly, lo, hi):
    """Sutherland-Hodgman: polygon (m, 3) clipped to the box [lo, hi] (possibly empty)."""
    for a in range(3):
        for side, bound in ((1.0, lo[a]), (-1.0, hi[a])):
            out = []
            for k in range(len(poly)):
                p, q = poly[k], poly[(k + 1) % len(poly)]
                fp, fq = side * (p[a] - bound), side * (q[a] - bound)
                if fp >= 0:
                    out.append(p)
                if (fp >= 0) != (fq >= 0):
                    out.append(p + (q - p) * (fp / (fp - fq)))
            poly = np.array(out).reshape(-1, 3)
            if not len(poly):
                return poly
    return poly


def test_fill_cells_lists_shapes_only_where_their_surface_reaches():
    # Long slivers, a fan, small and degenerate (segment, point) triangles, big and small
    # spheres, thin diagonal cones and cylinders and a fat cone, and a box-only item: each
    # shape against an independent reference (polygon clipping for triangles, a dense
    # point set on the spheres and cones, and for cones the distance from their axis),
    # the box-only item and the non-spanning ones by their boxes.
    rng = np.random.default_rng(5)
    fan = [np.array([[4.0, 4.0, 4.0], [4.0 + 3.9 * np.cos(t), 4.0 + 3.9 * np.sin(t), 4.1],
                     [4.0 + 3.9 * np.cos(t + 0.05), 4.0 + 3.9 * np.sin(t + 0.05), 4.2]]) for t in np.linspace(0, 6, 12)]
    slivers = [np.array([[0.1, 0.2, 0.3], [7.9, 7.7, 7.5], [7.9, 7.8, 7.6]]), np.array([[0.5, 7.5, 1.0], [7.5, 0.5, 6.0], [7.4, 0.5, 6.1]])]
    small = list(rng.uniform(0.5, 7.5, (20, 1, 3)) + rng.normal(0, 0.4, (20, 3, 3)))
    degenerate = [np.array([[1.0, 1.0, 1.0], [6.0, 6.0, 6.0], [3.5, 3.5, 3.5]]), np.full((3, 3), 2.5)]
    tri = np.ascontiguousarray(np.array(fan + slivers + small + degenerate))
    sph = np.array([[4.0, 4.0, 4.0, 3.5], [1.0, 7.0, 2.0, 0.3], [6.0, 2.0, 6.0, 1.6], [2.0, 2.0, 2.0, 0.0]])
    cone = np.array([[0.2, 0.3, 0.4, 0.1, 7.6, 7.8, 7.5, 0.05], [7.5, 0.5, 1.0, 0.08, 0.5, 7.0, 7.0, 0.08],
                     [3.0, 3.0, 3.0, 1.2, 5.0, 5.0, 5.0, 0.3], [1.0, 6.5, 4.0, 0.02, 6.5, 1.5, 4.5, 0.2]])
    nt, ns = len(tri), len(sph)
    rc = np.maximum(cone[:, 3], cone[:, 7])[:, None]
    cone_box = np.c_[np.minimum(cone[:, :3], cone[:, 4:7]) - rc, np.maximum(cone[:, :3], cone[:, 4:7]) + rc]
    boxes = np.concatenate([np.c_[tri.min(axis=1), tri.max(axis=1)], np.c_[sph[:, :3] - sph[:, 3:], sph[:, :3] + sph[:, 3:]],
                            cone_box, [[1.0, 1.0, 1.0, 6.0, 6.0, 6.0]]])
    codes = np.concatenate([np.arange(nt + ns + len(cone)), [-1]]).astype(np.int64)
    grid_box = np.array([0.0, 0.0, 0.0, 8.0, 8.0, 8.0])
    res, eps = (9, 7, 8), 1e-9
    start, items = fill_cells(boxes, grid_box, res, eps=eps, shapes=(codes, tri, sph, cone))
    by_box = naive_fill(boxes, grid_box, res, eps)
    cs = 8.0 / np.asarray(res)
    u = rng.standard_normal((20000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    # cone surfaces: points along the axis times a ring of directions normal to it
    s_ax = np.linspace(0.0, 1.0, 400)[:, None]
    phi = np.linspace(0.0, 2 * np.pi, 90, endpoint=False)
    cone_pts, cone_axis = [], []
    for b, r0, a, r1 in zip(cone[:, :3], cone[:, 3], cone[:, 4:7], cone[:, 7]):
        w = (a - b) / np.linalg.norm(a - b)
        e1 = np.cross(w, [0.0, 0.0, 1.0] if abs(w[2]) < 0.9 else [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(w, e1)
        axis = b + s_ax * (a - b)
        ring = np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2
        cone_pts.append((axis[:, None] + (r0 + s_ax[:, :, None] * (r1 - r0)) * ring[None]).reshape(-1, 3))
        cone_axis.append(axis)
    dropped = 0
    cone_dropped = 0
    for c, want_box in enumerate(by_box):
        got = set(items[start[c]:start[c + 1]].tolist())
        assert got <= want_box, f"voxel {c}: listed outside the item's box"
        ix, iy, iz = c % res[0], (c // res[0]) % res[1], c // (res[0] * res[1])
        lo = np.array([ix, iy, iz]) * cs - eps
        hi = lo + cs + 2 * eps
        for i in want_box:
            spans = np.count_nonzero(np.floor((boxes[i, 3:] + eps) / cs).clip(max=np.array(res) - 1)
                                     > np.floor((boxes[i, :3] - eps) / cs).clip(min=0))
            if i < nt and spans >= 2:
                reaches = len(clip_polygon(tri[i], lo, hi)) > 0  # a degenerate one is a segment
            elif nt <= i < nt + len(sph) and spans >= 2:
                pts = sph[i - nt, :3] + sph[i - nt, 3] * u
                inside = np.all((pts >= lo) & (pts <= hi), axis=1).any()
                if inside:
                    reaches = True
                else:  # no sample inside: then it must not reach it by much
                    reaches = None
            elif nt + ns <= i < nt + ns + len(cone) and spans >= 2:
                j = i - nt - ns
                if np.all((cone_pts[j] >= lo) & (cone_pts[j] <= hi), axis=1).any():
                    reaches = True
                else:
                    # the axis's distance to the voxel, over its samples (spacing ~0.03 here)
                    gap = np.linalg.norm(np.maximum(np.maximum(lo - cone_axis[j], cone_axis[j] - hi), 0.0), axis=1).min()
                    reaches = False if gap > np.sqrt(3.0) * rc[j, 0] + 0.05 else None
                    cone_dropped += reaches is None and i not in got
            else:
                reaches = True
            if reaches is None:
                dropped += i not in got
                continue
            assert (i in got) == reaches, f"voxel {c}, item {i}: listed {i in got}, reaches {reaches}"
    assert sum(len(w) for w in by_box) > len(items) + 100  # the shapes drop many box voxels
    assert dropped > 0 and cone_dropped > 0


@pytest.mark.parametrize("offset", [0.0, 1e6, -3.5e4])
def test_triangle_shape_test_far_from_the_origin(offset):
    # The triangle test projects the vertices once per triangle, from the
    # origin, and the voxel centre per voxel: far from the origin it must still
    # list every voxel the triangle reaches (polygon clipping, the voxel shrunk
    # by a margin far above float64 rounding there) and none it misses by more.
    rng = np.random.default_rng(11)
    small = rng.uniform(0.5, 7.5, (40, 1, 3)) + rng.normal(0, 0.6, (40, 3, 3))
    slivers = np.array([[[0.1, 0.2, 0.3], [7.9, 7.7, 7.5], [7.9, 7.8, 7.6]],
                        [[0.5, 7.5, 1.0], [7.5, 0.5, 6.0], [7.4, 0.5, 6.1]]])
    # Planes across the grid, for the rows' spans (_row_span): steep on x,
    # tilted, and all but parallel to x (a normal's x of 1e-7 and of 0).
    planes = np.array([[[4.1, 0.2, 0.2], [4.3, 7.8, 0.2], [3.9, 0.2, 7.8]],
                       [[0.3, 0.3, 1.0], [7.7, 2.0, 7.0], [1.0, 7.7, 4.0]],
                       [[0.2, 1.0, 0.5], [7.8, 1.0 + 1e-7, 0.5], [0.2, 7.0, 7.5]],
                       [[0.2, 3.3, 0.5], [7.8, 3.3, 0.5], [0.2, 5.0, 7.5]]])
    tri = np.ascontiguousarray(np.concatenate([small, slivers, planes]) + offset)
    boxes = np.c_[tri.min(axis=1), tri.max(axis=1)]
    codes = np.arange(len(tri), dtype=np.int64)
    grid_box = np.array([0.0, 0.0, 0.0, 8.0, 8.0, 8.0]) + offset
    res = (7, 9, 8)
    eps = 1e-9 * 8.0 + 1e-12 * abs(offset)
    start, items = fill_cells(boxes, grid_box, res, eps=eps, shapes=(codes, tri, np.zeros((0, 4)), np.zeros((0, 8))))
    cs = 8.0 / np.asarray(res)
    margin = 1e-7 + 1e-12 * abs(offset)
    checked = 0
    for c in range(len(start) - 1):
        got = set(items[start[c]:start[c + 1]].tolist())
        ix, iy, iz = c % res[0], (c // res[0]) % res[1], c // (res[0] * res[1])
        lo = grid_box[:3] + np.array([ix, iy, iz]) * cs - eps
        hi = lo + cs + 2 * eps
        for i in range(len(tri)):
            if len(clip_polygon(tri[i], lo + margin, hi - margin)):
                assert i in got, f"offset {offset}, voxel {c}: triangle {i} reaches it and is not listed"
                checked += 1
            elif not len(clip_polygon(tri[i], lo - margin, hi + margin)) and i in got:
                # listed though it misses: only items within one voxel on two axes skip the test
                b_lo = np.floor((boxes[i, :3] - eps - grid_box[:3]) / cs).clip(min=0)
                b_hi = np.floor((boxes[i, 3:] + eps - grid_box[:3]) / cs).clip(max=np.array(res) - 1)
                assert np.count_nonzero(b_hi > b_lo) < 2, f"offset {offset}, voxel {c}: triangle {i} misses it, listed"
    assert checked > 100


def test_regular_build_stats_and_invariants():
    rng = np.random.default_rng(1)
    scene = random_scene(rng, 300, 200, 50)
    for resolution in ("cubic", "axis"):
        st = build_accel(scene, "regular", resolution=resolution)
        a = st.arrays
        check_grid_accel(a, scene.n_prims)
        assert st.stats["voxels"] == int(np.prod(a.grid_res[0])) == len(a.cell_start) - 1
        assert st.stats["references"] == len(a.items)
        assert st.stats["nonempty_voxels"] == int(np.count_nonzero(np.diff(a.cell_start)))
        assert st.stats["memory_bytes"] == st.nbytes
        assert set(a.items.tolist()) == set(range(scene.n_prims))  # every primitive listed
        box = a.grid_box[0]
        b = scene.prim_bounds()
        assert np.all(box[:3] < b[:, :3]) and np.all(box[3:] > b[:, 3:])  # padded scene box
    assert tuple(build_accel(scene, "regular").arrays.grid_res[0]) == cubic_resolution(scene.n_prims)


def test_regular_density_and_cap():
    rng = np.random.default_rng(2)
    scene = random_scene(rng, 500, 0, 0)
    dense = build_accel(scene, "regular", resolution="axis", density=8.0)
    sparse = build_accel(scene, "regular", resolution="axis", density=0.5)
    assert dense.stats["voxels"] > 8 * sparse.stats["voxels"]
    assert build_accel(scene, "regular", max_cells=27).stats["voxels"] <= 27
    o, d = random_rays(rng, scene.bounds(), 1000)
    assert_matches_brute(scene, dense, o, d)


@pytest.mark.parametrize(
    "params",
    [{"resolution": "woo"}, {"density": 0}, {"density": float("nan")}, {"max_cells": 0}, {"max_cells": 1.5}],
)
def test_bad_parameters_name_the_fix(params):
    scene = Scene.from_arrays(spheres=[[0.0, 0.0, 0.0, 1.0]])
    with pytest.raises(AdagridError, match=next(iter(params))):
        build_accel(scene, "regular", **params)


def test_degenerate_scenes_build_and_trace():
    rng = np.random.default_rng(3)
    # All primitives in one plane (a flat scene box) and a single sphere.
    tri = rng.random((50, 3, 3))
    tri[:, :, 2] = 0.5
    flat = Scene.from_arrays(tri_vertices=tri)
    one = Scene.from_arrays(spheres=[[1e6, 0.0, 0.0, 1e-3]])
    for scene in (flat, one):
        for resolution in ("cubic", "axis"):
            st = build_accel(scene, "regular", resolution=resolution)
            o, d = random_rays(rng, scene.bounds(), 500)
            tb, _ = assert_matches_brute(scene, st, o, d)
    assert np.sum(tb < np.inf) > 0
