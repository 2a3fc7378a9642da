"""core.bench.order: the same rays through copies of a scene whose triangles
differ only in their order in memory, under each order an accel keeps."""

from __future__ import annotations

import numpy as np
import pytest

from core.accel.factory import build_accel
from core.accel.query import intersect_prims
from core.bench import order
from core.errors import AdagridError
from core.scene import generators
from tests.core.shared import random_rays, random_scene


def test_copies_are_permutations():
    scene = generators.generate("teapot", 3)
    orders = order.triangle_orders(scene)
    assert list(orders) == list(order.COPIES)
    n = scene.n_triangles
    for perm in orders.values():
        assert np.array_equal(np.sort(perm), np.arange(n))
    assert np.array_equal(orders["given"], np.arange(n)) and not np.array_equal(orders["shuffled"], np.arange(n))


def test_cases_cover_each_copy_under_each_order_the_kind_takes():
    assert order.cases("adaptive") == [(c, o) for c in ("given", "shuffled") for o in ("auto", "morton", "scene")]
    assert order.cases("bvh") == [("given", None), ("shuffled", None)]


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


def test_rows_time_every_case_on_the_same_answers():
    scene = generators.generate("teapot", 3)
    rows = order.scene_rows("teapot", scene, size=32, repeats=1)
    assert [r["rays"] for r in rows] == ["eye", "shadow"]
    labels = {f"{c}/{o}" for c in ("given", "shuffled") for o in ("auto", "morton", "scene")}
    for r in rows:
        assert r["n"] > 0 and set(r["ns"]) == labels and all(v > 0 for v in r["ns"].values())
        for c in order.COPIES:
            assert r["morton_over_scene"][c] == pytest.approx(r["ns"][f"{c}/scene"] / r["ns"][f"{c}/morton"])
        assert set(r["auto_took"]) == set(order.COPIES) and set(r["auto_took"].values()) <= {"morton", "scene"}
    assert rows[0]["auto_took"]["shuffled"] == "morton"  # 72 bytes a triangle, shuffled: lines twice as many
    text = order.report(rows)
    assert text.count("| teapot |") == 2 and "Morton over scene order, shuffled" in text and "auto took, given" in text
    bvh = order.scene_rows("teapot", scene, "bvh", size=16, repeats=1)
    assert set(bvh[0]["ns"]) == set(order.COPIES) and bvh[0]["morton_over_scene"] == bvh[0]["auto_took"] == {}
    assert "ns / ray, shuffled |" in order.report(bvh)


def test_cases_that_disagree_stop_the_bench():
    same = {k: np.array([1.0, np.inf]) for k in ("a", "b", "c")}
    assert np.array_equal(order._agreed("s", "eye", same), [1.0, np.inf])
    with pytest.raises(AdagridError, match="s shadow rays: the cases' answers disagree"):
        order._agreed("s", "shadow", {**same, "c": np.array([1.0, 2.0])})
