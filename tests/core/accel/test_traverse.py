"""The grid-hierarchy traversal kernel on hand-built hierarchies and on rays
chosen to stress the 3D-DDA, always against brute force."""

from __future__ import annotations

import numpy as np
import pytest

from core.accel import build_accel
from core.accel._grid_build import check_grid_accel, fill_cells, pad_box
from core.accel._prims import hit_prim
from core.accel._traverse import MAX_STAMP, closest_hit, new_scratch, skip_in_next_query
from core.accel.layout import (
    FIELD_DTYPES,
    KIND_GRID,
    NSTATS,
    STACK,
    STAT_GRID_ENTRIES,
    STAT_QUERIES,
    STAT_STEPS,
    STAT_TESTS_CONE,
    STAT_TESTS_SPHERE,
    STAT_TESTS_TRI,
    geometry_of,
    make_accel,
)
from core.accel.query import intersect_prims, occluded
from core.accel.factory import Accel
from core.errors import LimitError
from core.scene.model import Scene
from tests.core.shared import assert_matches_brute, random_rays, random_scene

TESTS = [STAT_TESTS_TRI, STAT_TESTS_SPHERE, STAT_TESTS_CONE]


def assemble(scene, grids):
    """A KIND_GRID Accel from ``grids``: a list of (box (6,), res, level,
    item ids) with item ids as in layout.py (>= 0 primitive, -(g+1) child g).
    Items are binned with the shared fill_cells, child grids by their boxes."""
    bounds = scene.prim_bounds()
    boxes = np.array([g[0] for g in grids], dtype=np.float64)
    cell_start, items = [np.zeros(1, np.int64)], []
    offset = 0
    for box, res, level, ids in grids:
        ids = np.asarray(ids, np.int64)
        item_boxes = np.array([bounds[i] if i >= 0 else boxes[-i - 1] for i in ids]).reshape(-1, 6)
        cs, local = fill_cells(item_boxes, box, res)
        cell_start.append(cs[1:] + offset)
        items.append(ids[local])
        offset += len(local)
    cell0 = np.cumsum([0] + [int(np.prod(g[1])) for g in grids[:-1]])
    accel = make_accel(
        KIND_GRID,
        grid_box=boxes,
        grid_res=np.array([g[1] for g in grids], np.int64),
        grid_cell0=cell0,
        grid_level=np.array([g[2] for g in grids], np.int64),
        cell_start=np.concatenate(cell_start),
        items=np.concatenate(items) if items else np.zeros(0, np.int64),
    )
    check_grid_accel(accel, scene.n_prims)
    return Accel("handmade", {}, accel, scene.content_hash(), scene.n_prims, {})


def box_of(bounds):
    return pad_box(np.r_[bounds[:, :3].min(axis=0), bounds[:, 3:].max(axis=0)])


@pytest.fixture(scope="module")
def two_level():
    """Root grid 4^3 over a spread scene; a local grid (grid 1) over a cluster;
    inside it a subvoxel grid (grid 2) over a tighter sub-cluster."""
    rng = np.random.default_rng(7)
    spread = random_scene(rng, 30, 20, 10, spread=10.0, size=0.6)
    cl = random_scene(rng, 40, 30, 10, spread=1.0, size=0.05)
    sub = random_scene(rng, 30, 20, 5, spread=0.2, size=0.01)

    def moved(s, by):
        return s.tri_vertices + by, np.c_[s.spheres[:, :3] + by, s.spheres[:, 3]], np.c_[
            s.cones[:, :3] + by, s.cones[:, 3], s.cones[:, 4:7] + by, s.cones[:, 7]
        ]

    parts = [moved(spread, 0.0), moved(cl, 2.0), moved(sub, 2.55)]
    scene = Scene.from_arrays(
        tri_vertices=np.concatenate([p[0] for p in parts]),
        spheres=np.concatenate([p[1] for p in parts]),
        cones=np.concatenate([p[2] for p in parts]),
    )
    # Which global index came from which part.
    nt = [s.n_triangles for s in (spread, cl, sub)]
    ns = [s.n_spheres for s in (spread, cl, sub)]
    nc = [s.n_cones for s in (spread, cl, sub)]
    T, S = sum(nt), sum(ns)

    def ids(k):
        t0, s0, c0 = sum(nt[:k]), sum(ns[:k]), sum(nc[:k])
        return np.r_[np.arange(t0, t0 + nt[k]), T + np.arange(s0, s0 + ns[k]), T + S + np.arange(c0, c0 + nc[k])]

    b = scene.prim_bounds()
    box2 = box_of(b[ids(2)])
    box1 = box_of(b[np.r_[ids(1), ids(2)]])
    box0 = box_of(b)
    grids = [
        (box0, (4, 4, 4), 0, np.r_[ids(0), -2]),
        (box1, (2, 2, 2), 0, np.r_[ids(1), -3]),
        (box2, (3, 3, 3), 1, ids(2)),
    ]
    return scene, assemble(scene, grids), (box0, box1, box2)


def test_two_level_hierarchy_is_exact(two_level):
    scene, st, (box0, box1, box2) = two_level
    rng = np.random.default_rng(1)
    chunks = [random_rays(rng, box, 1500) for box in (box0, box1, box2)]
    o = np.concatenate([c[0] for c in chunks])
    d = np.concatenate([c[1] for c in chunks])
    assert_matches_brute(scene, st, o, d)
    tmin = rng.random(len(o)) * 2.0
    tmax = tmin + rng.random(len(o)) * 6.0
    assert_matches_brute(scene, st, o, d, tmin, tmax)
    counters = np.zeros(NSTATS, np.int64)
    intersect_prims(scene, st, o, d, counters=counters)
    # The child and subvoxel grids were entered by many of the rays aimed at them.
    assert counters[STAT_GRID_ENTRIES] > counters[STAT_QUERIES] * 1.3
    assert counters[STAT_QUERIES] == len(o)


def test_mailboxing_tests_each_primitive_once_per_ray(two_level):
    scene, st, (box0, _, _) = two_level
    # A big triangle spans most root voxels: without mailboxing a ray along it
    # would test it in every voxel.
    rng = np.random.default_rng(2)
    o, d = random_rays(rng, box0, 300)
    for i in range(len(o)):
        c = np.zeros(NSTATS, np.int64)
        intersect_prims(scene, st, o[i:i + 1], d[i:i + 1], counters=c)
        assert c[TESTS].sum() <= scene.n_prims


def test_child_reached_in_a_later_voxel_is_entered_there():
    """Root 2x1x1; a child grid listed in both voxels.  The ray's segment in
    voxel 0 passes above the child's box; it reaches the box in voxel 1: the
    child, screened in voxel 0 and left waiting, must be traversed there."""
    tri = np.array([[[1.5, 0.0, 0.0], [1.5, 0.1, 0.5], [1.5, 0.0, 1.0]]])  # in the plane x = 1.5
    filler = np.array([[[0.1, 0.9, 0.9], [0.2, 0.9, 0.9], [0.1, 1.0, 1.0]], [[1.9, 0.9, 0.0], [2.0, 0.9, 0.0], [1.9, 1.0, 0.1]]])
    scene = Scene.from_arrays(tri_vertices=np.concatenate([tri, filler]))
    root = pad_box([0.0, 0.0, 0.0, 2.0, 1.0, 1.0])
    child = pad_box([0.9, 0.0, 0.0, 1.9, 0.1, 1.0])
    st = assemble(scene, [(root, (2, 1, 1), 0, [1, 2, -2]), (child, (1, 1, 1), 0, [0])])
    assert np.diff(st.arrays.cell_start)[:2].tolist() == [2, 2]  # the child is listed in both voxels
    o = np.array([[-0.5, 0.85, 0.5]])
    d = np.array([[1.0, -0.4, 0.0]])  # y = 0.25 at x = 1 (voxel 0 stays above the child), 0.05 at x = 1.5
    t, p = intersect_prims(scene, st, o, d)
    assert p[0] == 0 and t[0] == pytest.approx(2.0)
    assert_matches_brute(scene, st, o, d)


def test_child_waits_for_the_voxel_where_the_ray_reaches_it():
    """Root 3x1x1 (voxels x in [0, 1], [1, 2], [2, 3]); child grid A (x in
    [0.4, 2.6], y <= 0.5: listed in all three voxels) and B (x in [0.1, 1.1],
    y >= 0.5: voxels 0 and 1).  The rays descend in y and reach A's box only
    at x = 1.2, in voxel 1: A is screened in voxel 0 and waits.  Ray 0 misses
    B's triangle and enters A once (not again in voxel 2).  Ray 1 hits B's
    triangle at x = 1.05, before A's box: A is never entered."""
    a_tri = np.array([[[2.0, 0.0, 0.0], [2.0, 1.0, 0.0], [2.0, 0.0, 1.0]]])  # x = 2, y + z <= 1
    b_tri = np.array([[[1.05, 0.5, 0.6], [1.05, 1.0, 0.6], [1.05, 0.5, 1.0]]])  # x = 1.05, z >= 0.6
    filler = np.array([[[2.9, 0.9, 0.9], [3.0, 0.9, 0.9], [2.9, 1.0, 1.0]]])
    scene = Scene.from_arrays(tri_vertices=np.concatenate([a_tri, b_tri, filler]))
    root = pad_box([0.0, 0.0, 0.0, 3.0, 1.0, 1.0])
    a = pad_box([0.4, 0.0, 0.0, 2.6, 0.5, 1.0])
    b = pad_box([0.1, 0.5, 0.0, 1.1, 1.0, 1.0])
    st = assemble(scene, [(root, (3, 1, 1), 0, [-2, -3, 2]), (a, (2, 1, 1), 0, [0]), (b, (1, 1, 1), 0, [1])])
    assert np.diff(st.arrays.cell_start)[:3].tolist() == [2, 2, 2]  # A in every voxel, B in 0 and 1
    o = np.array([[-1.0, 1.05, 0.3], [-1.0, 1.05, 0.8]])  # y = 1.05 - 0.25 (x + 1): 0.5 at x = 1.2
    d = np.array([[1.0, -0.25, 0.0], [1.0, -0.25, 0.0]])
    for i, (prim, t_hit, entries) in enumerate([(0, 3.0, 3), (1, 2.05, 2)]):
        c = np.zeros(NSTATS, np.int64)
        t, p = intersect_prims(scene, st, o[i:i + 1], d[i:i + 1], counters=c)
        assert p[0] == prim and t[0] == pytest.approx(t_hit)
        assert c[STAT_GRID_ENTRIES] == entries  # ray 0: root, B, A once; ray 1: root, B
    assert_matches_brute(scene, st, o, d)


def test_ties_resolve_to_the_smaller_index():
    rng = np.random.default_rng(3)
    base = random_scene(rng, 60, 40, 0, spread=4.0, size=0.4)
    # Every primitive twice: all hits are ties between index i and a copy.
    scene = Scene.from_arrays(
        tri_vertices=np.concatenate([base.tri_vertices, base.tri_vertices[::-1]]),
        spheres=np.concatenate([base.spheres, base.spheres]),
    )
    o, d = random_rays(rng, scene.bounds(), 2000)
    for res in ("cubic", "axis"):
        st = build_accel(scene, "regular", resolution=res, density=3.0)
        tb, pb = assert_matches_brute(scene, st, o, d)
    nt = base.n_triangles
    tri_hit = (pb >= 0) & (pb < 2 * nt)
    assert np.all(pb[tri_hit] < nt)  # the first copy of each triangle, never the reversed second list
    assert tri_hit.sum() > 100


def grid_boundary_rays(box, res, rng, n):
    """Rays in voxel boundary planes, along voxel edges and through voxel
    corners of a grid, coordinates computed the way the grid defines them."""
    lo, hi = box[:3], box[3:]
    cs = (hi - lo) / np.asarray(res)
    rays_o, rays_d = [], []
    for _ in range(n):
        idx = [rng.integers(0, r + 1) for r in res]
        corner = lo + np.array(idx) * cs
        kind = rng.integers(0, 3)
        if kind == 0:  # along a voxel edge, axis-parallel, zero components of both signs
            a = rng.integers(0, 3)
            d = np.where(rng.random(3) < 0.5, 0.0, -0.0)
            d[a] = rng.choice([-1.0, 1.0])
            o = corner.copy()
            o[a] = lo[a] - 1.0 if d[a] > 0 else hi[a] + 1.0
        elif kind == 1:  # through a corner on the diagonal of a voxel
            d = cs * rng.choice([-1.0, 1.0], 3)
            o = corner - d * rng.integers(1, 4)
        else:  # in a boundary plane (one component exactly 0), aimed at a lattice point
            a = rng.integers(0, 3)
            other = corner + cs * rng.integers(-2, 3, 3)
            other[a] = corner[a]
            o = corner
            d = other - corner
            if not np.any(d):
                d[(a + 1) % 3] = 1.0
            d[a] = -0.0 if rng.random() < 0.5 else 0.0
        rays_o.append(o)
        rays_d.append(d)
    return np.array(rays_o), np.array(rays_d)


@pytest.mark.parametrize("resolution", ["cubic", "axis"])
def test_rays_through_voxel_edges_and_corners(resolution):
    rng = np.random.default_rng(4)
    # Axis-aligned triangles on voxel boundaries are the hard case.
    scene = random_scene(rng, 150, 60, 20, spread=6.0, size=0.5)
    st = build_accel(scene, "regular", resolution=resolution)
    box, res = st.arrays.grid_box[0], tuple(st.arrays.grid_res[0])
    o, d = grid_boundary_rays(box, res, rng, 3000)
    assert_matches_brute(scene, st, o, d)
    # Starting exactly on corners, inside the box.
    o2 = box[:3] + (box[3:] - box[:3]) * rng.integers(0, 5, (500, 3)) / 4
    d2 = rng.normal(size=(500, 3))
    d2[:250, 0] = -0.0
    assert_matches_brute(scene, st, o2, d2)
    assert_matches_brute(scene, st, o2, d2, 0.5, 3.0)


def test_axis_aligned_geometry_on_voxel_planes():
    """Triangles lying exactly in voxel boundary planes, hit by axis-parallel
    and grazing rays."""
    n = 4
    tris = []
    for k in range(n + 1):
        z = k / n
        tris += [[[0, 0, z], [1, 0, z], [1, 1, z]], [[0, 0, z], [1, 1, z], [0, 1, z]]]
        tris += [[[z, 0, 0], [z, 1, 0], [z, 1, 1]], [[z, 0, 0], [z, 1, 1], [z, 0, 1]]]
    scene = Scene.from_arrays(tri_vertices=np.array(tris, float))
    st = build_accel(scene, "regular", resolution="cubic")
    rng = np.random.default_rng(5)
    g = np.arange(n + 1) / n
    o = np.c_[rng.choice(g, 2000), rng.choice(g, 2000), rng.choice(g, 2000)] + rng.choice([0.0, 0.125], (2000, 3))
    d = rng.choice([-1.0, -0.0, 0.0, 1.0, 0.5], (2000, 3))
    d[~np.any(d != 0, axis=1)] = [0.0, 0.0, 1.0]
    assert_matches_brute(scene, st, o, d)
    assert_matches_brute(scene, st, o, d, 1e-9, np.inf)


def test_step_count_is_bounded():
    rng = np.random.default_rng(6)
    scene = random_scene(rng, 500, 0, 0, spread=10.0, size=0.3)
    st = build_accel(scene, "regular", resolution="axis", density=4.0)
    rx, ry, rz = st.arrays.grid_res[0]
    o, d = random_rays(rng, st.arrays.grid_box[0], 200)
    for i in range(len(o)):
        c = np.zeros(NSTATS, np.int64)
        intersect_prims(scene, st, o[i:i + 1], d[i:i + 1], counters=c)
        assert c[STAT_STEPS] <= rx + ry + rz + 3


def test_occluded_agrees_with_nearest_hit(two_level):
    scene, st, (box0, _, _) = two_level
    rng = np.random.default_rng(8)
    o, d = random_rays(rng, box0, 3000)
    t, _ = intersect_prims(scene, st, o, d)
    tmin = np.where(rng.random(len(o)) < 0.5, 0.0, rng.random(len(o)))
    tmax = tmin + rng.random(len(o)) * 5
    t_in, _ = intersect_prims(scene, st, o, d, tmin, tmax)
    for accel in (st, build_accel(scene, "brute"), build_accel(scene, "regular")):
        assert np.array_equal(occluded(scene, accel, o, d, tmin, tmax), t_in < np.inf)
    assert 0 < np.sum(t_in < np.inf) < len(o)


def test_kernel_callable_with_one_scratch_for_many_rays(two_level):
    """Stamps, not clearing, reset the mailbox: one scratch serves any number
    of rays and gives the same answers as fresh ones."""
    scene, st, (box0, _, _) = two_level
    geom = geometry_of(scene)
    s = new_scratch(scene.n_prims, len(st.arrays.grid_box))
    assert s.mailbox.shape == (scene.n_prims + 3,) and s.istack.shape == (STACK, 8)
    rng = np.random.default_rng(9)
    o, d = random_rays(rng, box0, 200)
    t_ref, p_ref = intersect_prims(scene, st, o, d)
    for i in range(len(o)):
        t, p = closest_hit(geom, st.arrays, s, *o[i], *d[i], 0.0, np.inf)
        assert (t, p) == (t_ref[i], p_ref[i])
    assert s.ray_id[0] == len(o)


def test_stamps_start_again_past_int32_without_meeting_old_ones(two_level):
    """The mailbox's int32 stamps run out after 2^31 - 1 rays on one scratch:
    the mailbox is then cleared, so the stamps 1, 2, ... that come again
    never match what older rays left (here: each ray's own stamp on the
    primitive it hits)."""
    scene, st, (box0, _, _) = two_level
    geom = geometry_of(scene)
    s = new_scratch(scene.n_prims, len(st.arrays.grid_box))
    assert s.mailbox.dtype == np.int32
    rng = np.random.default_rng(12)
    o, d = random_rays(rng, box0, 1000)
    t_ref, p_ref = intersect_prims(scene, st, o, d)
    assert (p_ref >= 0).sum() > 50
    s.mailbox[scene.n_prims:] = 1  # every child grid "screened" by stamp 1
    for i in np.flatnonzero(p_ref >= 0):
        s.mailbox[p_ref[i]] = i  # ray i's hit "tested" by stamp i, the one ray i gets below
    s.ray_id[0] = MAX_STAMP - 1
    for i in range(len(o)):
        t, p = closest_hit(geom, st.arrays, s, *o[i], *d[i], 0.0, np.inf)
        assert (t, p) == (t_ref[i], p_ref[i]), i
    assert s.ray_id[0] == len(o) - 1  # MAX_STAMP once, then 1, 2, ...


def test_empty_scene_misses_everything():
    scene = Scene.from_arrays()
    st = build_accel(scene, "regular")
    assert tuple(st.arrays.grid_res[0]) == (1, 1, 1) and len(st.arrays.items) == 0
    rng = np.random.default_rng(10)
    o, d = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    t, p = intersect_prims(scene, st, o, d)
    assert np.all(p == -1) and np.all(np.isinf(t))
    assert not occluded(scene, st, o, d).any()


@pytest.mark.parametrize("n_cells", [0, 1, 63, 64, 65, 200])
def test_cell_bits_mark_exactly_the_voxels_that_list_items(n_cells):
    rng = np.random.default_rng(n_cells)
    counts = rng.integers(0, 3, n_cells) * (rng.random(n_cells) < 0.5)
    cell_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    bits = make_accel(KIND_GRID, cell_start=cell_start).cell_bits
    assert bits.dtype == np.int64 and bits.shape == ((n_cells + 63) // 64,)
    for c in range(len(bits) * 64):
        bit = (int(bits[c // 64]) >> (c % 64)) & 1
        assert bit == (c < n_cells and counts[c] > 0), c


@pytest.mark.parametrize("kind", ["brute", "regular", "adaptive", "bvh"])
def test_every_accel_has_the_layouts_dtypes(kind):
    """The grids' two big tables are 32-bit, the rest as layout.FIELD_DTYPES
    says, for every builder (the kernels compile for these types once)."""
    arrays = build_accel(random_scene(np.random.default_rng(11), n_tri=40, n_sph=5), kind).arrays
    assert {name: a.dtype for name, a in arrays._asdict().items()} == FIELD_DTYPES
    assert arrays.items.dtype == np.int32 and arrays.cell_start.dtype == np.int32


def test_references_past_32_bits_are_refused_with_the_fix():
    cell_start = np.array([0, 2], np.int64)
    for items in (np.array([0, 2**31], np.int64), np.array([0, -(2**31) - 1], np.int64)):
        with pytest.raises(LimitError, match="32-bit indices.*max_cells or density"):
            make_accel(KIND_GRID, cell_start=cell_start, items=items)
    ok = make_accel(KIND_GRID, cell_start=cell_start, items=np.array([0, 2**31 - 1], np.int64))
    assert ok.items.tolist() == [0, 2**31 - 1]


def test_a_primitive_skipped_in_the_next_query_only(two_level):
    """skip_in_next_query (the renderer's shadow rays leaving a triangle):
    the next grid query does not test that primitive and answers with the
    nearest hit of the others (each primitive's own test, ties to the smaller
    index); the query after it tests it again.  p is a scene index, also
    where the accel's slots (its triangle order) differ from it."""
    scene, st, (box0, _, _) = two_level
    geom = geometry_of(scene)
    rng = np.random.default_rng(13)
    o, d = random_rays(rng, box0, 400)
    slotted = build_accel(scene, "adaptive")
    assert not np.array_equal(slotted.arrays.slot_prim, np.arange(scene.n_prims))
    for acc in (st, slotted):
        s = new_scratch(scene.n_prims, len(acc.arrays.grid_box))
        t_ref, p_ref = intersect_prims(scene, acc, o, d)
        hit = np.flatnonzero(p_ref >= 0)
        assert len(hit) > 10
        behind = 0
        for i in hit:
            p = int(p_ref[i])
            ts = np.array([hit_prim(geom, q, *o[i], *d[i], 0.0, np.inf) for q in range(scene.n_prims)])
            ts[p] = np.inf
            want = (ts.min(), int(np.argmin(ts))) if np.isfinite(ts.min()) else (np.inf, -1)
            behind += want[1] >= 0
            skip_in_next_query(s, acc.arrays, p)
            assert closest_hit(geom, acc.arrays, s, *o[i], *d[i], 0.0, np.inf) == want, i
            assert closest_hit(geom, acc.arrays, s, *o[i], *d[i], 0.0, np.inf) == (t_ref[i], p), i
        assert behind > 0  # some rays have a second primitive behind the first
