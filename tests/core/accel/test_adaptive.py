"""Adaptive grids: exact against brute force, structurally sound, honouring
Eq. 1-3 and 5, deterministic, and not much dependent on the start hierarchy."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.accel import _merge
from core.accel._adaptive_grids import eq5_resolution
from core.accel._grid_build import grid_resolution, no_shapes
from core.accel.accel_stats import grid_parents, accel_stats
from core.accel.adaptive import merge_boxes
from core.accel.layout import NSTATS
from core.accel.adaptive_invariants import InvariantError, check_accel
from core.accel.query import intersect_prims
from core.accel.factory import build_accel
from core.errors import AdagridError
from core.scene.generators import generate
from core.scene.model import Scene
from tests.conftest import spd_path


# -- helpers ---------------------------------------------------------------------

def clustered_scene(seed: int, n_tri: int = 300, n_sph: int = 60, n_cone: int = 10, groups: bool = False) -> Scene:
    """Triangles, spheres and cones in a few dense clusters plus a sparse
    spread, at very different scales, so merging, orphans and subvoxel grids
    all happen."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-20, 20, size=(4, 3))
    which = rng.integers(0, 5, n_tri)  # 4: the sparse spread
    c = np.where((which < 4)[:, None], centres[np.minimum(which, 3)] + rng.normal(0, 0.5, (n_tri, 3)),
                 rng.uniform(-30, 30, (n_tri, 3)))
    size = np.where(which < 4, 0.2, 2.0)[:, None, None]
    tri = c[:, None, :] + rng.normal(0, 1, (n_tri, 3, 3)) * size
    sc = np.concatenate([centres[rng.integers(0, 4, n_sph)] + rng.normal(0, 1.0, (n_sph, 3)),
                         rng.uniform(0.01, 0.4, (n_sph, 1))], axis=1)
    base = rng.uniform(-20, 20, (n_cone, 3))
    cones = np.concatenate([base, rng.uniform(0.1, 0.5, (n_cone, 1)), base + rng.normal(0, 2, (n_cone, 3)),
                            rng.uniform(0.0, 0.3, (n_cone, 1))], axis=1)
    kw = {}
    if groups:
        n = n_tri + n_sph + n_cone
        node = np.concatenate([np.where(which < 4, which, -1), np.full(n_sph, 5), np.full(n_cone, 6)])
        kw = dict(node_names=tuple(f"g{i}" for i in range(7)), prim_node=node[:n])
    return Scene.from_arrays(tri_vertices=tri, spheres=sc, cones=cones, **kw)


def aimed_rays(scene: Scene, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Rays from random points around the scene towards random points of
    random primitives' boxes (so most rays hit something), plus axis-parallel
    ones, which stress the DDA's zero components."""
    rng = np.random.default_rng(seed)
    b = scene.bounds()
    lo, hi = b[:3], b[3:]
    span = np.maximum(hi - lo, 1e-3)
    o = rng.uniform(lo - 0.3 * span, hi + 0.3 * span, (n, 3))
    pb = scene.prim_bounds()[rng.integers(0, scene.n_prims, n)]
    target = pb[:, :3] + rng.random((n, 3)) * (pb[:, 3:] - pb[:, :3])
    d = target - o
    k = n // 8
    axis = rng.integers(0, 3, k)
    rows = np.arange(k)
    sign = np.where(rng.random(k) < 0.5, -1.0, 1.0)
    d[:k] = 0.0
    d[rows, axis] = sign
    o[:k] = target[:k]
    o[rows, axis] -= sign * 1.5 * span[axis]
    return o, d


def assert_exact(scene, accel, o, d, tmin=0.0):
    """The issue-3 rule: same primitive (ties: smallest index) and t within
    1e-9 relative of brute force on every ray."""
    brute = build_accel(scene, "brute")
    t_ref, p_ref = intersect_prims(scene, brute, o, d, tmin)
    t, p = intersect_prims(scene, accel, o, d, tmin)
    bad = np.flatnonzero(p != p_ref)
    assert bad.size == 0, f"{bad.size} of {len(p)} rays differ from brute force, e.g. ray {bad[:5]}: {p[bad[:5]]} vs {p_ref[bad[:5]]}"
    hit = p_ref >= 0
    assert np.all(np.abs(t[hit] - t_ref[hit]) <= 1e-9 * np.abs(t_ref[hit]))
    assert np.all(np.isinf(t[~hit]))
    return int(hit.sum())


def total_cells(accel) -> int:
    return int(np.prod(accel.grid_res, axis=1).sum())


# -- exactness ---------------------------------------------------------------------

@pytest.mark.parametrize("params", [
    {},
    {"max_levels": 2, "max_objects": 4},
    {"max_levels": 0},
    {"orphans": False, "f": 1.5},
    {"density": 4.0, "m": 0.3},
])
def test_exact_on_clustered_scene(params):
    scene = clustered_scene(7)
    s = build_accel(scene, "adaptive", **params)
    check_accel(s.arrays, scene)
    o, d = aimed_rays(scene, 4000, 1)
    assert assert_exact(scene, s, o, d) > 2000


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), n_tri=st.integers(1, 120), n_sph=st.integers(0, 40),
       max_objects=st.integers(0, 8), max_levels=st.integers(0, 2), orphans=st.booleans(),
       f=st.sampled_from([1.0, 1.5, 2.0, 4.0]), m=st.sampled_from([0.05, 0.1, 0.5, 1.0]))
def test_exact_on_random_scenes(seed, n_tri, n_sph, max_objects, max_levels, orphans, f, m):
    scene = clustered_scene(seed, n_tri, n_sph, n_cone=seed % 3)
    s = build_accel(scene, "adaptive", f=f, m=m, max_objects=max_objects, max_levels=max_levels, orphans=orphans)
    check_accel(s.arrays, scene)
    o, d = aimed_rays(scene, 300, seed)
    assert_exact(scene, s, o, d)


@pytest.mark.parametrize("name", ["balls.nff", "teapot.nff", "tetra.nff"])
def test_exact_on_spd_scenes(name):
    from core.render.camera import eye_rays
    from core.scene.io import load_scene

    scene = load_scene(spd_path(name))
    s = build_accel(scene, "adaptive")
    check_accel(s.arrays, scene)
    o, d = aimed_rays(scene, 3000, 2)
    assert_exact(scene, s, o, d)
    co, cd, tmin = eye_rays(scene.camera.with_size(64, 64))
    assert assert_exact(scene, s, co, cd, tmin) > 0


@pytest.mark.parametrize("name,size", [("stadium", 2), ("space", 4), ("patch", 16), ("sphereflake", 3),
                                       ("teapot", 4), ("tetra", 5), ("gears", 2), ("mount", 4),
                                       ("tree", 8), ("rings", 3)])
def test_exact_on_stress_scenes(name, size):
    scene = generate(name, size)
    s = build_accel(scene, "adaptive", max_levels=2)
    check_accel(s.arrays, scene)
    o, d = aimed_rays(scene, 3000, 3)
    assert_exact(scene, s, o, d)


def surface_rays(scene: Scene, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Rays from random points around the scene through random points on
    random primitives' surfaces (triangle edges and vertices included) and
    tangent to spheres: where listing by shape (not box) could lose a hit."""
    rng = np.random.default_rng(seed)
    b = scene.bounds()
    span = np.maximum(b[3:] - b[:3], 1e-3)
    o = rng.uniform(b[:3] - 0.3 * span, b[3:] + 0.3 * span, (n, 3))
    target = np.empty((n, 3))
    nt, ns = scene.n_triangles, scene.n_spheres
    pick = rng.integers(0, nt + ns, n)
    for i, p in enumerate(pick.tolist()):
        if p < nt:
            w = rng.random(3) ** 3 if i % 3 else rng.dirichlet((1, 1, 1))  # near edges and vertices, or inside
            target[i] = (w / w.sum()) @ scene.tri_vertices[p]
        else:
            c, r = scene.spheres[p - nt, :3], abs(scene.spheres[p - nt, 3])
            u = rng.standard_normal(3)
            u /= np.linalg.norm(u)
            target[i] = c + r * u
            if i % 2:  # tangent: from a point on the tangent plane through the target
                t = np.cross(u, rng.standard_normal(3))
                o[i] = target[i] + t / np.linalg.norm(t) * 2.0 * r
    return o, target - o


def test_exact_where_shapes_prune_voxels():
    # Sliver fans (the gears' ear-clipped caps), big spheres around small
    # ones: voxels their boxes cover but their surfaces miss are left out.
    gears = generate("gears", 2)
    rng = np.random.default_rng(9)
    big = np.array([[0.0, 0.0, 0.6, 1.5], [2.0, 1.0, 0.4, 0.9]])
    small = np.c_[rng.uniform(-1, 1, (60, 3)) * 0.8 + [0, 0, 0.6], np.full(60, 0.05)]
    scene = Scene.from_arrays(tri_vertices=gears.tri_vertices, spheres=np.concatenate([big, small]))
    o, d = surface_rays(scene, 4000, 10)
    for kind, params in (("adaptive", {}), ("adaptive", {"max_levels": 2, "max_objects": 4}),
                         ("regular", {"resolution": "cubic"}), ("regular", {"resolution": "axis", "density": 8.0})):
        s = build_accel(scene, kind, **params)
        if kind == "adaptive":
            check_accel(s.arrays, scene)
        assert assert_exact(scene, s, o, d) > 2000
        assert assert_exact(scene, s, *aimed_rays(scene, 2000, 11)) > 0


def test_flat_scenes_are_exact_and_small():
    # All triangles in the plane z = 0, and a second set in x = 5: flat boxes
    # everywhere, local grids of one voxel in depth, no sliver explosion.
    rng = np.random.default_rng(4)
    n = 400
    xy = rng.uniform(-10, 10, (n, 1, 2)) + rng.normal(0, 0.3, (n, 3, 2))
    flat = np.concatenate([xy, np.zeros((n, 3, 1))], axis=2)
    wall = flat[:, :, [2, 0, 1]] + np.array([5.0, 0, 0])
    scene = Scene.from_arrays(tri_vertices=np.concatenate([flat, wall]))
    s = build_accel(scene, "adaptive", max_levels=2)
    check_accel(s.arrays, scene)
    assert total_cells(s.arrays) <= 8 * scene.n_prims
    o, d = aimed_rays(scene, 3000, 5)
    assert assert_exact(scene, s, o, d) > 1000
    patch = generate("patch", 16)
    s = build_accel(patch, "adaptive")
    assert total_cells(s.arrays) <= 8 * patch.n_prims
    assert np.all(s.arrays.grid_res[s.arrays.grid_level == 0][:, 2] == 1)  # flat in z


def test_max_cells_bounds_every_grid_and_stays_exact():
    scene = clustered_scene(11)
    s = build_accel(scene, "adaptive", max_cells=200, max_levels=2, max_objects=2)
    check_accel(s.arrays, scene, max_cells=200)
    o, d = aimed_rays(scene, 2000, 6)
    assert_exact(scene, s, o, d)


def test_empty_and_single_primitive_scenes():
    one = Scene.from_arrays(spheres=[[1.0, 2.0, 3.0, 0.5]])
    s = build_accel(one, "adaptive")
    check_accel(s.arrays, one)
    t, p = intersect_prims(one, s, [[1.0, 2.0, -5.0]], [[0.0, 0.0, 1.0]])
    assert p[0] == 0 and abs(t[0] - 7.5) < 1e-12
    empty = Scene.from_arrays()
    s = build_accel(empty, "adaptive")
    t, p = intersect_prims(empty, s, [[0.0, 0.0, 0.0]], [[0.0, 0.0, 1.0]])
    assert p[0] == -1


# -- accel and the paper's rules ------------------------------------------------

def test_check_accel_catches_broken_accels():
    scene = clustered_scene(3)
    acc = build_accel(scene, "adaptive").arrays
    # A primitive dropped from every voxel that lists it.
    p = int(acc.items[acc.items >= 0][0])
    items = acc.items.copy()
    items[items == p] = (p + 1) % scene.n_prims
    with pytest.raises(InvariantError):
        check_accel(acc._replace(items=items), scene)
    # A child grid that no longer fits its parent.
    g = int(np.flatnonzero(acc.grid_level == 0)[1])
    box = acc.grid_box.copy()
    box[g, 3:] += 100.0
    with pytest.raises(InvariantError):
        check_accel(acc._replace(grid_box=box), scene)
    with pytest.raises(InvariantError):
        check_accel(acc, scene, max_cells=total_cells(acc) - 1)


def naive_best(box, order, radius, f, amax, count=None, dens=0.0):
    """Obvious O(k * radius) Python version of _merge.best_neighbours: Eq. 1,
    Eq. 2 and, with dens > 0, the density form of Eq. 1 (the union keeps more
    than 1/dens of the denser box's primitives per area)."""
    k = len(box)
    count = np.ones(k, np.int64) if count is None else count
    ha = lambda b: (b[3] - b[0]) * (b[4] - b[1]) + ((b[3] - b[0]) + (b[4] - b[1])) * (b[5] - b[2])
    best, ratio = [-1] * k, [np.inf] * k
    pos = {int(i): p for p, i in enumerate(order)}
    for i in range(k):
        for j in range(k):
            if i == j or abs(pos[i] - pos[j]) > radius:
                continue
            u = np.concatenate([np.minimum(box[i, :3], box[j, :3]), np.maximum(box[i, 3:], box[j, 3:])])
            a, s = ha(u), ha(box[i]) + ha(box[j])
            ok = a < amax and a < f * s
            if ok and dens > 0:
                union_density = (count[i] + count[j]) / a if a > 0 else np.inf
                denser = max(count[i] / ha(box[i]) if ha(box[i]) > 0 else 0.0,
                             count[j] / ha(box[j]) if ha(box[j]) > 0 else 0.0)
                ok = denser < dens * union_density
            if ok and (a / s < ratio[i] or (a / s == ratio[i] and j < best[i])):
                best[i], ratio[i] = j, a / s
    return np.array(best), np.array(ratio)


def test_best_neighbours_match_naive():
    rng = np.random.default_rng(8)
    lo = rng.uniform(0, 10, (150, 3))
    box = np.concatenate([lo, lo + rng.exponential(0.5, (150, 3))], axis=1)
    count = rng.integers(1, 300, 150).astype(np.int64)
    order = rng.permutation(150).astype(np.int64)
    area = _merge.half_areas(box)
    for f, amax, r, dens in [(2.0, 30.0, 4, 0.0), (1.2, 1e9, 16, 0.0), (3.0, 5.0, 1, 0.0),
                             (2.0, 30.0, 8, 4.0), (2.0, 1e9, 16, 1.5)]:
        best, ratio = _merge.best_neighbours(order, box, area, count, r, f, amax, dens)
        nb, nr = naive_best(box, order, r, f, amax, count, dens)
        assert np.array_equal(best, nb)
        assert np.allclose(ratio, nr, rtol=0, atol=0) or np.array_equal(np.isinf(ratio), np.isinf(nr))
    # The density rule is a further condition: it only ever removes candidates.
    plain, _ = _merge.best_neighbours(order, box, area, count, 16, 2.0, 1e9, 0.0)
    dense, _ = _merge.best_neighbours(order, box, area, count, 16, 2.0, 1e9, 1.5)
    assert np.all(plain[dense < 0] >= -1) and (dense >= 0).sum() < (plain >= 0).sum()


@pytest.mark.parametrize("n, span", [(0, 1), (1, 1), (7, 1), (5000, 3), (5000, 2**16), (5000, 2**63)])
def test_radix_argsort_is_numpys_stable_argsort(n, span):
    # Few distinct keys (ties everywhere), keys differing in low bytes only, and random 63-bit keys.
    keys = np.random.default_rng(n).integers(0, span, n, dtype=np.uint64)
    assert np.array_equal(_merge.radix_argsort(keys), np.argsort(keys, kind="stable"))


def test_ratio_order_is_the_stable_argsort_of_the_ratios():
    # 0.0 and -0.0 tie, subnormals and inf sort as numbers.
    ratio = np.array([1.5, 0.0, np.inf, 0.25, -0.0, 1.5, 0.5, 2.0 ** -1074, 1e300, np.inf, 0.0])
    assert np.array_equal(_merge.ratio_order(ratio), np.argsort(ratio, kind="stable"))


def test_merging_reaches_a_fixed_point_of_eq1_eq2():
    scene = clustered_scene(9, n_tri=800)
    bounds = np.ascontiguousarray(scene.prim_bounds())
    root = scene.bounds()
    f, m = 2.0, 0.1
    amax = m * _merge.half_area(root)
    box, count, remap, passes = merge_boxes(bounds, np.ones(len(bounds), np.int64), root, f, amax)  # density rule on
    assert passes > 1 and len(box) < len(bounds) and count.sum() == len(bounds)
    assert np.array_equal(np.bincount(remap, minlength=len(box)), count)
    # Every merged box obeys Eq. 2 and is the union of its primitives' boxes.
    area = _merge.half_areas(box)
    assert np.all(area[count > 1] < amax)
    union = _merge.box_union_by_label(remap, bounds, len(box))
    assert np.array_equal(union, box)
    # Fixed point: in the final Morton neighbourhood no pair may merge (Eq. 1,
    # 2 and the density form of Eq. 1 with the factor f^2).
    order = np.argsort(_merge.morton_codes(box, root), kind="stable").astype(np.int64)
    nb, _ = naive_best(box, order, _merge.MERGE_RADIUS, f, amax, count, f * f)
    assert np.all(nb == -1)


def dense_cluster_on_big_floor(n_small: int = 400, seed: int = 20) -> Scene:
    """A teapot-in-a-stadium in miniature: tiny triangles crowded in a unit
    cube resting on two huge floor triangles, plus sparse far-away triangles
    so the floor stays below Eq. 2's bound."""
    rng = np.random.default_rng(seed)
    c = rng.uniform(0, 1, (n_small, 1, 3))
    small = c + rng.normal(0, 0.05, (n_small, 3, 3))
    floor = np.array([[[-50, -50, -0.01], [50, -50, -0.01], [50, 50, -0.01]],
                      [[-50, -50, -0.01], [50, 50, -0.01], [-50, 50, -0.01]]], float)
    far = rng.uniform(-400, 400, (40, 1, 3)) + rng.normal(0, 2.0, (40, 3, 3))
    return Scene.from_arrays(tri_vertices=np.concatenate([small, floor, far]))


def test_density_rule_keeps_a_dense_cluster_out_of_a_big_sparse_box():
    scene = dense_cluster_on_big_floor()
    bounds = np.ascontiguousarray(scene.prim_bounds())
    root = scene.bounds()
    amax = 0.1 * _merge.half_area(root)
    one = np.ones(len(bounds), np.int64)
    cluster_area = _merge.half_area(np.concatenate([bounds[:400, :3].min(0), bounds[:400, 3:].max(0)]))
    for by_density, swallowed in ((False, True), (True, False)):
        box, count, remap, _ = merge_boxes(bounds, one, root, 2.0, amax, by_density=by_density)
        # The box holding most of the cluster: the floor's (Eq. 1 alone: the
        # cluster lies inside the floor's box, ratio ~1 < f) or its own.
        home = np.bincount(remap[:400]).argmax()
        assert count[home] >= 300
        assert (_merge.half_area(box[home]) > 100 * cluster_area) == swallowed
    # Through the whole build, each deviation alone against the paper's rules:
    # exact, and far fewer primitive tests on rays aimed at the primitives.
    o, d = aimed_rays(scene, 3000, 21)
    tests = {rules: traced_tests(scene, o, d, *rules) for rules in ((False, 0.0), (True, 0.0), (False, 0.25))}
    assert tests[True, 0.0] < 0.6 * tests[False, 0.0]
    assert tests[False, 0.25] < 0.6 * tests[False, 0.0]


def test_big_primitives_stay_in_the_voxel_and_the_subvoxel_grid_fits_the_crowd():
    from core.accel._adaptive_grids import voxelize_family

    BOXES_ONLY = no_shapes(0)[1:]  # no triangles or spheres: every code is binned by its box

    rng = np.random.default_rng(22)
    lo = rng.uniform(0.1, 0.2, (50, 3))
    small = np.concatenate([lo, lo + 0.01], axis=1)
    floor = np.array([[-1.0, -1.0, 0.0, 2.0, 2.0, 0.0]])  # crosses the whole voxel
    wall = np.array([[0.5, -1.0, -1.0, 0.5, 2.0, 2.0]])  # so does this one
    ibox = np.ascontiguousarray(np.concatenate([floor, small, wall]))
    code = np.arange(len(ibox), dtype=np.int64)
    prim = np.ones(len(ibox), np.bool_)
    voxel = np.array([0.0, 0.0, 0.0, 1.0, 1.0, 1.0])
    one = np.ones(3, np.int64)
    for big_item in (0.25, 0.0):
        gbox, gres, glevel, counts, items, _ = voxelize_family(voxel, one, ibox, code, prim, *BOXES_ONLY, 12, 1, 1.0,
                                                             1 << 20, 1, big_item)
        assert len(gbox) == 2 and list(glevel) == [0, 1]
        listed = items[:counts[0]]
        sub = gbox[1]
        if big_item > 0:
            # The two big ones stay in the voxel beside the subvoxel grid, which
            # covers the crowd's extent only, with voxels for its 50 items.
            assert sorted(listed.tolist()) == [-2, 0, 51]
            assert np.all(sub[:3] > 0.09) and np.all(sub[3:] < 0.22)
            assert set(items[counts[0]:].tolist()) == set(range(1, 51))
        else:
            # The paper's rule: everything goes down, the floor and the wall
            # stretch the subvoxel grid over the whole voxel.
            assert listed.tolist() == [-2]
            assert np.all(sub[:3] <= 1e-6) and np.all(sub[3:] >= 1 - 1e-6)
    # A voxel whose small items are too few keeps the paper's rule.
    few = np.ascontiguousarray(np.concatenate([floor, small[:5], wall, floor + 0.001 * np.arange(6)[:, None]]))
    n = len(few)
    gbox, _, _, counts, items, _ = voxelize_family(voxel, one, few, np.arange(n, dtype=np.int64),
                                                np.ones(n, np.bool_), *BOXES_ONLY, 12, 1, 1.0, 1 << 20, 1, 0.25)
    assert len(gbox) == 2 and items[:counts[0]].tolist() == [-2]


def traced_tests(scene, o, d, by_density, big_item, **params):
    """Primitive tests of rays (o, d) through adaptive grids built with the
    given deviations (build's merge_by_density and big_item), after checking
    the accel and exactness."""
    s = build_accel(scene, "adaptive", merge_by_density=by_density, big_item=big_item, **params)
    check_accel(s.arrays, scene)
    assert_exact(scene, s, o, d)
    c = np.zeros(NSTATS, np.int64)
    intersect_prims(scene, s, o, d, counters=c)
    return int(c[:3].sum())


def test_hierarchy_honours_eq3_and_has_no_lonely_grids():
    for scene in (clustered_scene(5, n_tri=600), generate("space", 6), generate("stadium", 2)):
        acc = build_accel(scene, "adaptive", m=0.1).arrays
        parent = grid_parents(acc)
        ha = lambda b: (b[3] - b[0]) * (b[4] - b[1]) + ((b[3] - b[0]) + (b[4] - b[1])) * (b[5] - b[2])
        for g in np.flatnonzero(acc.grid_level == 0)[1:]:
            # Eq. 3 on the tight child box; the pads only grow boxes by ~1e-9.
            assert ha(acc.grid_box[g]) <= 0.1 * ha(acc.grid_box[parent[g]]) * (1 + 1e-6)
            cells = slice(acc.cell_start[acc.grid_cell0[g]],
                          acc.cell_start[acc.grid_cell0[g] + np.prod(acc.grid_res[g])])
            assert len(np.unique(acc.items[cells])) >= 2  # not underpopulated


def test_eq5_kernel_matches_grid_resolution():
    rng = np.random.default_rng(10)
    for _ in range(400):
        lo = rng.uniform(-5, 5, 3)
        ext = rng.exponential(1.0, 3) * (rng.random(3) > 0.25) * 10.0 ** rng.integers(-8, 3, 3)
        box = np.concatenate([lo, lo + ext])
        n = int(rng.integers(0, 5000))
        dens = float(rng.choice([0.5, 1.0, 3.0]))
        cap = int(rng.choice([1, 7, 100, 1 << 26]))
        assert tuple(eq5_resolution(box, n, dens, cap)) == grid_resolution(box, n, dens, cap)


def test_subvoxel_grids_clip_to_their_voxel_and_split_crowds():
    scene = generate("sphereflake", 3)
    acc = build_accel(scene, "adaptive", max_objects=4, max_levels=2).arrays
    stats = accel_stats(acc, scene.n_prims)
    assert stats["subvoxel_grids"].get(1, 0) > 0
    levels = acc.grid_level
    parent = grid_parents(acc)
    # A subvoxel grid's box is its items' extent, not the whole voxel.
    smaller = 0
    for g in np.flatnonzero(levels > 0):
        p = parent[g]
        voxel = (acc.grid_box[p, 3:] - acc.grid_box[p, :3]) / acc.grid_res[p]
        smaller += np.any(acc.grid_box[g, 3:] - acc.grid_box[g, :3] < 0.99 * voxel)
    assert smaller > 0
    none = build_accel(scene, "adaptive", max_levels=0).arrays
    assert np.all(none.grid_level == 0)
    assert accel_stats(none)["occupancy"]["max"] > stats["occupancy"]["max"]


# -- determinism and independence of the start hierarchy ---------------------------

def test_build_is_deterministic():
    scene = clustered_scene(12)
    a = build_accel(scene, "adaptive", max_levels=2).arrays
    b = build_accel(clustered_scene(12), "adaptive", max_levels=2).arrays
    for x, y in zip(a, b):
        assert x.dtype == y.dtype and x.tobytes() == y.tobytes()


@pytest.mark.parametrize("name, max_cells", [("gears.nff", None), ("gears.nff", 20_000), ("tree.nff", 500)])
def test_build_on_two_threads_is_the_one_thread_build(name, max_cells):
    """Local grids voxelized side by side under budgets that assume the grids
    before them took nothing, then checked in order: the same arrays, bit
    for bit, as one thread; under a tight max_cells the check sends families
    back to be voxelized again."""
    import numba

    from core.render.tiles import num_threads
    from core.scene.io import load_scene

    assert numba.config.NUMBA_NUM_THREADS >= 2, "this test needs numba started with 2 or more threads"
    scene = load_scene(spd_path(name))
    kw = {} if max_cells is None else {"max_cells": max_cells}
    with num_threads(1):
        one = build_accel(scene, "adaptive", **kw)
    with num_threads(2):
        two = build_accel(scene, "adaptive", **kw)
    assert one.stats["local_grids"] > 50
    for x, y in zip(one.arrays, two.arrays):
        assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
    assert one.stats["voxelized_again"] == 0
    assert (two.stats["voxelized_again"] > 0) == (max_cells is not None)


def test_start_hierarchy_changes_little():
    plain = clustered_scene(13, n_tri=1500, n_sph=200)
    grouped = clustered_scene(13, n_tri=1500, n_sph=200, groups=True)
    a = build_accel(plain, "adaptive")
    b = build_accel(grouped, "adaptive")
    assert b.stats["start_boxes"] < a.stats["start_boxes"]
    va, vb = total_cells(a.arrays), total_cells(b.arrays)
    assert 0.5 < va / vb < 2.0
    o, d = aimed_rays(plain, 3000, 14)
    ca, cb = np.zeros(NSTATS, np.int64), np.zeros(NSTATS, np.int64)
    intersect_prims(plain, a, o, d, counters=ca)
    intersect_prims(grouped, b, o, d, counters=cb)
    tests_a, tests_b = ca[:3].sum(), cb[:3].sum()
    assert 0.5 < tests_a / tests_b < 2.0


# -- parameters -----------------------------------------------------------------------

@pytest.mark.parametrize("bad,word", [({"f": 0}, "f"), ({"m": 2.0}, "m"), ({"max_objects": -1}, "max_objects"),
                                      ({"max_levels": 1.5}, "max_levels"), ({"density": "x"}, "density"),
                                      ({"max_cells": 0}, "max_cells")])
def test_bad_parameters_name_the_fix(bad, word):
    scene = clustered_scene(1, 10, 0, 0)
    with pytest.raises(AdagridError, match=word):
        build_accel(scene, "adaptive", **bad)
