"""core.bench.order: the same rays through copies of a scene whose triangles
differ only in their order in memory."""

from __future__ import annotations

import numpy as np
import pytest

from core.accel.factory import build_accel
from core.accel.query import intersect_prims
from core.bench import order
from core.errors import AdagridError
from core.scene import generators
from tests.core.shared import random_rays, random_scene


def test_morton_codes_interleave_x_then_y_then_z():
    lo, hi = np.zeros(3), np.ones(3)
    corners = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], float)
    # The cube's corners: x in bit 0, y in bit 1, z in bit 2 of each triple,
    # the top bits of each axis highest.
    top = order.MORTON_BITS - 1
    want = [sum(((c >> a) & 1) * sum(1 << (3 * b + a) for b in range(top + 1)) for a in range(3)) for c in range(8)]
    assert order.morton_codes(corners, lo, hi).tolist() == want
    # Along one axis the code grows with the coordinate; outside the box it clamps.
    xs = np.linspace(-0.5, 1.5, 41)
    codes = order.morton_codes(np.stack([xs, np.full(41, 0.3), np.full(41, 0.7)], axis=1), lo, hi)
    assert np.all(np.diff(codes.astype(np.int64)) >= 0) and codes[0] == codes[10] and codes[-1] == codes[-11]
    # A flat box (lo == hi on an axis, a planar mesh) puts its points at 0 on that axis, no NaN.
    with np.errstate(all="raise"):
        flat = order.morton_codes(np.array([[0.5, 0.0, 0.5]]), lo, np.array([1.0, 0.0, 1.0]))
    assert flat[0] == order.morton_codes(np.array([[0.5, 0.0, 0.5]]), lo, hi)[0]


def test_orders_are_permutations_and_morton_sorts_by_code():
    scene = generators.generate("teapot", 3)
    orders = order.triangle_orders(scene)
    assert list(orders) == list(order.ORDERS)
    n = scene.n_triangles
    for perm in orders.values():
        assert np.array_equal(np.sort(perm), np.arange(n))
    box = scene.bounds()
    codes = order.morton_codes(scene.tri_vertices.mean(axis=1), box[:3], box[3:])
    assert np.all(np.diff(codes[orders["morton"]].astype(np.int64)) >= 0)
    assert not np.array_equal(orders["shuffled"], np.arange(n))


def test_a_reordered_scene_is_the_same_scene_under_other_indices():
    rng = np.random.default_rng(5)
    scene = random_scene(rng, n_tri=300, n_sph=20, n_cone=10)
    materials = rng.integers(0, 7, scene.n_prims).astype(np.int32)
    from dataclasses import replace

    scene = replace(scene, materials=np.repeat(scene.materials[:1], 7, axis=0), prim_material=materials,
                    prim_source=np.arange(scene.n_prims, dtype=np.int64), _cache={})
    scene.validate()
    perm = rng.permutation(scene.n_triangles)
    other = order.reordered(scene, perm)
    nt = scene.n_triangles
    full = np.concatenate([perm, np.arange(nt, scene.n_prims)])  # index in other -> index in scene
    assert np.array_equal(other.prim_material, materials[full]) and np.array_equal(other.prim_source, full)
    assert np.array_equal(other.tri_vertices, scene.tri_vertices[perm]) and np.array_equal(other.spheres, scene.spheres)
    other.validate()
    o, d = random_rays(rng, scene.bounds(), 2000)
    t0, p0 = intersect_prims(scene, build_accel(scene, "adaptive"), o, d)
    t1, p1 = intersect_prims(other, build_accel(other, "adaptive"), o, d)
    hit = p0 >= 0
    assert hit.sum() > 100 and np.array_equal(t0, t1)
    assert np.array_equal(full[p1[hit]], p0[hit])


def test_rows_time_every_order_on_the_same_answers():
    scene = generators.generate("teapot", 3)
    rows = order.scene_rows("teapot", scene, size=32, repeats=1)
    assert [r["rays"] for r in rows] == ["eye", "shadow"]
    for r in rows:
        assert r["n"] > 0 and set(r["ns"]) == set(order.ORDERS) and all(v > 0 for v in r["ns"].values())
        for k in ("given", "shuffled"):
            assert r["morton_over"][k] == pytest.approx(r["ns"][k] / r["ns"]["morton"])
    text = order.report(rows)
    assert text.count("| teapot |") == 2 and "morton over shuffled" in text


def test_orders_that_disagree_stop_the_bench():
    same = {k: np.array([1.0, np.inf]) for k in order.ORDERS}
    assert np.array_equal(order._agreed("s", "eye", same), [1.0, np.inf])
    with pytest.raises(AdagridError, match="s shadow rays: the orders' answers disagree"):
        order._agreed("s", "shadow", {**same, "morton": np.array([1.0, 2.0])})
