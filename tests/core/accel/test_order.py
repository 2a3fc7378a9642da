"""core.accel._order: the grid hierarchy's own order of the triangles (slots),
checked against the scene's order and brute force."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from core.accel import _order
from core.accel._grid_build import check_grid_accel
from core.accel._merge import morton_codes
from core.accel.adaptive_invariants import InvariantError, check_accel
from core.accel.factory import build_accel
from core.accel.layout import KIND_GRID, NSTATS, make_accel, scene_items
from core.accel.query import intersect_prims, occluded
from core.accel.serialize import CorruptAccel, accel_from_bytes, accel_to_bytes
from core.bench.order import reordered
from core.errors import ParamError
from core.render.options import RenderOptions
from core.render.tiles import render_image
from core.scene import generators
from core.scene.model import Scene
from tests.core.shared import assert_matches_brute, mixed_scene, random_rays, random_scene

GRIDS = (("regular", {}), ("regular", {"resolution": "axis", "density": 3.0}), ("adaptive", {}),
         ("adaptive", {"max_levels": 2, "max_objects": 4}))


def shuffled(scene: Scene, seed: int = 1) -> Scene:
    """``scene`` with its triangles in a random order (the rest kept)."""
    return reordered(scene, np.random.default_rng(seed).permutation(scene.n_triangles))


def points(p: np.ndarray) -> np.ndarray:
    """Boxes (k, 6) that are the points ``p`` (k, 3)."""
    return np.ascontiguousarray(np.concatenate([p, p], axis=1), dtype=np.float64)


def test_morton_codes_interleave_x_then_y_then_z():
    root = np.array([0.0, 0, 0, 1, 1, 1])
    corners = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], float)
    # x in bit 0, y in bit 1, z in bit 2 of each triple; a corner at 1 sets every bit of its axes.
    want = [sum(((c >> a) & 1) * sum(1 << (3 * b + a) for b in range(21)) for a in range(3)) for c in range(8)]
    assert morton_codes(points(corners), root).tolist() == want
    # One step on an axis is its lowest bit; along one axis the code grows, and clamps outside the box.
    step = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]) / ((1 << 21) - 1)
    assert morton_codes(points(step), root).tolist() == [1, 2, 4]
    xs = np.linspace(-0.5, 1.5, 41)
    codes = morton_codes(points(np.stack([xs, np.full(41, 0.3), np.full(41, 0.7)], axis=1)), root)
    assert np.all(np.diff(codes.astype(np.float64)) >= 0) and codes[0] == codes[10] and codes[-1] == codes[-11]
    # A flat root (a planar mesh) puts its points at 0 on that axis.
    flat = morton_codes(points(np.array([[0.5, 0.0, 0.5]])), np.array([0.0, 0, 0, 1, 0, 1]))
    assert flat[0] == morton_codes(points(np.array([[0.5, 0.0, 0.5]])), root)[0]


def test_morton_order_is_a_stable_sort_of_the_triangles_codes():
    scene = shuffled(generators.generate("teapot", 3))
    perm = _order.morton_order(scene)
    assert np.array_equal(np.sort(perm), np.arange(scene.n_triangles))
    box = scene.prim_bounds()[:scene.n_triangles]
    codes = morton_codes(box, np.concatenate([box[:, :3].min(axis=0), box[:, 3:].max(axis=0)]))[perm]
    assert np.all(codes[1:] >= codes[:-1])
    tie = np.flatnonzero(codes[1:] == codes[:-1])
    assert np.all(perm[tie] < perm[tie + 1])  # equal codes keep the scene's order
    # Spatial order: consecutive triangles lie much closer than at random.
    c = scene.tri_vertices.mean(axis=1)
    near = np.linalg.norm(np.diff(c[perm], axis=0), axis=1).mean()
    assert near < 0.2 * np.linalg.norm(np.diff(c, axis=0), axis=1).mean()
    # A far sphere does not move the triangles' codes: the box is theirs.
    far = Scene.from_arrays(tri_vertices=scene.tri_vertices, spheres=np.array([[1e6, 1e6, 1e6, 1.0]]))
    assert np.array_equal(_order.morton_order(far), _order.morton_order(scene))
    assert _order.morton_order(Scene.from_arrays()).shape == (0,)


@pytest.mark.parametrize("kind,params", GRIDS)
def test_slots_list_the_same_primitives_in_the_same_order(kind, params):
    scene = shuffled(random_scene(np.random.default_rng(4), 400, 30, 12, clusters=3))
    own = build_accel(scene, kind, order="morton", **params).arrays
    given = build_accel(scene, kind, order="scene", **params).arrays
    nt = scene.n_triangles
    assert len(given.slot_prim) == len(given.slot_tri) == 0
    assert own.slot_prim.shape == (scene.n_prims,) and own.slot_tri.shape == (nt, 3, 3)
    assert not np.array_equal(own.slot_prim[:nt], np.arange(nt))  # the triangles moved
    assert np.array_equal(own.slot_prim[nt:], np.arange(nt, scene.n_prims))  # spheres and cones did not
    assert np.array_equal(own.slot_tri, scene.tri_vertices[own.slot_prim[:nt]])
    assert np.array_equal(own.prim_slot[own.slot_prim], np.arange(scene.n_prims))
    # Every voxel lists the same items in the same order, by other names.
    assert np.array_equal(own.cell_start, given.cell_start) and np.array_equal(own.grid_box, given.grid_box)
    assert np.array_equal(scene_items(own), scene_items(given)) and np.array_equal(scene_items(given), given.items)
    assert not np.array_equal(own.items, given.items)
    check_grid_accel(own, scene.n_prims)
    _order.check_slots(own, scene)
    if kind == "adaptive":
        check_accel(own, scene)


@pytest.mark.parametrize("kind,params", GRIDS)
def test_answers_and_counters_do_not_depend_on_the_order(kind, params):
    rng = np.random.default_rng(7)
    scene = shuffled(random_scene(rng, 500, 25, 10, clusters=4))
    o, d = random_rays(rng, scene.bounds(), 3000)
    reach = rng.uniform(0.0, 2.0, len(o))  # shadow rays end before or past the first hit
    got = {}
    for order in _order.ORDERS:
        acc = build_accel(scene, kind, order=order, **params)
        for packets in (False, True):
            c = np.zeros(NSTATS, np.int64)
            t, p = intersect_prims(scene, acc, o, d, counters=c, packets=packets)
            shadow = occluded(scene, acc, o, d, 0.0, reach * np.where(p >= 0, t, 1.0), counters=c, packets=packets)
            got[order, packets] = (t, p, shadow, c)
    tb, pb = assert_matches_brute(scene, acc, o, d)
    assert np.array_equal(got["scene", False][1], pb) and (pb >= 0).sum() > 300
    for packets in (False, True):
        for order in ("auto", "morton"):
            for a, b in zip(got[order, packets], got["scene", packets]):
                assert np.array_equal(a, b), (order, packets)
    assert 0 < got["scene", False][2].sum() < len(o)


def coplanar_patches(rng, n):
    """n overlapping triangles in the plane z = 0 with vertices on a grid of
    halves, and rays straight down from z = 4 onto points of a grid of
    eighths: every test's arithmetic is exact, so each ray meets every
    triangle covering its point at t = 4 exactly (ties)."""
    a = rng.integers(0, 16, (n, 2)) / 2.0
    size = rng.integers(2, 12, (n, 1)) / 2.0
    tri = np.zeros((n, 3, 3))
    tri[:, 0, :2] = a
    tri[:, 1, :2] = a + size * [1.0, 0.0]
    tri[:, 2, :2] = a + size * [0.0, 1.0]
    xy = rng.integers(1, 8 * 14, (4000, 2)) / 8.0 + 1.0 / 16.0
    o = np.c_[xy, np.full(len(xy), 4.0)]
    d = np.tile([0.0, 0.0, -1.0], (len(xy), 1))
    return Scene.from_arrays(tri_vertices=tri), o, d


@pytest.mark.parametrize("kind,params", GRIDS)
def test_a_tie_goes_to_the_smaller_scene_index_not_the_smaller_slot(kind, params):
    scene, o, d = coplanar_patches(np.random.default_rng(11), 300)
    acc = build_accel(scene, kind, order="morton", **params)
    tb, pb = assert_matches_brute(scene, acc, o, d)
    hit = pb >= 0
    assert hit.sum() > 2000 and np.all(tb[hit] == 4.0)
    # The rule decided something: on many rays a triangle of a smaller slot
    # but a larger scene index ties with the winner.
    ps = acc.arrays.prim_slot
    corner, size = scene.tri_vertices[:, 0, :2], scene.tri_vertices[:, 1, 0] - scene.tri_vertices[:, 0, 0]
    rel = o[:, None, :2] - corner[None]
    covered = (rel >= 0).all(axis=2) & (rel.sum(axis=2) <= size)  # (rays, triangles)
    assert np.array_equal(covered.any(axis=1), hit)
    beaten = [(ps[np.flatnonzero(c)] < ps[w]).any() for c, w in zip(covered[hit], pb[hit])]
    assert sum(beaten) > 500
    t, p = intersect_prims(scene, acc, o, d, packets=True)
    assert np.array_equal(p, pb) and np.array_equal(t, tb)


def test_renders_and_their_statistics_do_not_depend_on_the_order():
    scene = shuffled(mixed_scene())
    options = RenderOptions(sampling="corners")
    rgb, st = render_image(scene, build_accel(scene, "adaptive", order="scene"), options=options)
    rgb2, st2 = render_image(scene, build_accel(scene, "adaptive", order="morton"), options=options)
    np.testing.assert_array_equal(rgb, rgb2)
    assert st2 == st and st["rays"]["shadow"] > 0


def test_broken_slot_maps_are_refused():
    scene = shuffled(random_scene(np.random.default_rng(2), 200, 10))
    good = build_accel(scene, "adaptive", order="morton")
    a = good.arrays
    nt = scene.n_triangles
    swap = a.slot_prim.copy()
    swap[[0, 1]] = swap[[1, 0]]
    sphere_moved = a.slot_prim.copy()
    sphere_moved[[nt - 1, nt]] = sphere_moved[[nt, nt - 1]]
    repeated = a.slot_prim.copy()
    repeated[0] = repeated[1]
    fields = {f: getattr(a, f) for f in ("grid_box", "grid_res", "grid_cell0", "grid_level", "cell_start", "items")}
    broken = {
        "prim_slot": a._replace(prim_slot=a.prim_slot[::-1].copy()),
        "repeated": a._replace(slot_prim=repeated.astype(np.int32)),
        "sphere": make_accel(KIND_GRID, **fields, slot_prim=sphere_moved, slot_tri=a.slot_tri),
        "half": a._replace(slot_tri=np.zeros((0, 3, 3))),
        "short": a._replace(slot_prim=a.slot_prim[:-1].copy()),
    }
    for name, arrays in broken.items():
        with pytest.raises(ValueError, match="invalid grid accel"):
            check_grid_accel(arrays, scene.n_prims)
        with pytest.raises(CorruptAccel, match="inconsistent"):
            accel_from_bytes(accel_to_bytes(replace(good, arrays=arrays)))
    # Consistent maps whose vertices are not the scene's: the scene check sees it.
    other = make_accel(KIND_GRID, **fields, slot_prim=swap, slot_tri=a.slot_tri)
    check_grid_accel(other, scene.n_prims)
    with pytest.raises(ValueError, match="slot_tri"):
        _order.check_slots(other, scene)
    with pytest.raises(InvariantError, match="slot_tri"):
        check_accel(other, scene)
    assert np.array_equal(accel_from_bytes(accel_to_bytes(good)).arrays.slot_tri, a.slot_tri)


def test_the_order_parameter_names_its_choices():
    scene = random_scene(np.random.default_rng(1), 10)
    for kind in ("regular", "adaptive"):
        with pytest.raises(ParamError, match="order='hilbert' is not one of auto, morton, scene"):
            build_accel(scene, kind, order="hilbert")
    with pytest.raises(ParamError, match="takes no parameter order"):
        build_accel(scene, "bvh", order="morton")


def naive_lines(items, cell_start, nt):
    """touched_lines the slow way: a set of cache lines per voxel."""
    total = 0
    for c in range(len(cell_start) - 1):
        lines = set()
        for s in items[cell_start[c]:cell_start[c + 1]]:
            if 0 <= s < nt:
                lines.update(range(72 * s // 64, (72 * s + 71) // 64 + 1))
        total += len(lines)
    return total


@pytest.mark.parametrize("kind", ["regular", "adaptive"])
def test_auto_takes_morton_order_where_it_touches_fewer_cache_lines(kind):
    base = generators.generate("teapot", 6)  # a surface: neighbours share voxels
    sorted_ = reordered(base, _order.morton_order(base))  # already as good as Morton order
    mixed = shuffled(base)
    for scene, want in ((sorted_, "scene"), (mixed, "morton")):
        acc = build_accel(scene, kind)
        given = build_accel(scene, kind, order="scene").arrays
        morton = build_accel(scene, kind, order="morton").arrays
        st, nt = acc.stats, scene.n_triangles
        assert st["order_lines_scene"] == naive_lines(given.items, given.cell_start, nt)
        assert st["order_lines_morton"] == naive_lines(morton.items, morton.cell_start, nt)
        assert st["order"] == want
        assert (st["order_lines_morton"] <= (1 - _order.MORTON_GAIN) * st["order_lines_scene"]) == (want == "morton")
        took = morton if want == "morton" else given
        assert np.array_equal(acc.arrays.items, took.items) and np.array_equal(acc.arrays.slot_tri, took.slot_tri)
    assert build_accel(sorted_, kind, order="morton").stats["order"] == "morton"
    assert build_accel(mixed, kind, order="scene").stats["order"] == "scene"
