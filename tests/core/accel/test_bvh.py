"""The binned-SAH BVH: accel invariants, and nearest / any hits equal to
brute force on random scenes, axis-parallel rays, ties and the SPD files."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.accel._bvh_kernels import build_kernel
from core.accel._robust import slab
from core.accel.bvh import check_bvh, node_depths
from core.accel.layout import (
    KIND_BVH,
    NSTATS,
    STACK,
    STAT_QUERIES,
    STAT_STEPS,
    STAT_TESTS_CONE,
    STAT_TESTS_SPHERE,
    STAT_TESTS_TRI,
)
from core.accel.query import intersect_prims, occluded
from core.accel.factory import build_accel
from core.errors import AdagridError
from core.scene.model import Scene

HYPO = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# --- scenes and rays ---------------------------------------------------------


def random_scene(seed: int, nt: int, ns: int, nc: int, clustered: bool) -> Scene:
    """Triangles, spheres and open cones in the unit cube; ``clustered`` packs
    most of them into a few tight clumps of very different sizes."""
    rng = np.random.default_rng(seed)

    def centres(k):
        if not clustered or k == 0:
            return rng.random((k, 3))
        hubs = rng.random((3, 3))
        scale = np.array([1e-1, 1e-3, 1e-6])[:, None]
        which = rng.integers(0, 3, k)
        return hubs[which] + scale[which] * rng.standard_normal((k, 3))

    size = 1e-4 if clustered else 0.05
    tri = centres(nt)[:, None, :] + size * rng.standard_normal((nt, 3, 3))
    sph = np.concatenate([centres(ns), size * (0.2 + rng.random((ns, 1)))], axis=1)
    base = centres(nc)
    apex = base + 4 * size * rng.standard_normal((nc, 3))
    cones = np.concatenate([base, size * rng.random((nc, 1)), apex, size * rng.random((nc, 1))], axis=1)
    cones[:, 3] += size * 0.1  # radii not both zero
    return Scene.from_arrays(
        tri_vertices=tri, spheres=sph, cones=cones,
        sphere_inside=rng.random(ns) < 0.2, cone_inside=rng.random(nc) < 0.2,
    )


def random_rays(scene: Scene, n: int, seed: int):
    """Rays from in and around the scene box: half aimed at primitive centres
    (so most hit), a quarter with one or two direction components set to 0.0
    or -0.0 exactly."""
    rng = np.random.default_rng(seed)
    b = scene.bounds()
    lo, hi = b[:3], b[3:]
    span = np.maximum(hi - lo, 1e-9)
    o = lo - 0.3 * span + 1.6 * span * rng.random((n, 3))
    d = rng.standard_normal((n, 3))
    pb = scene.prim_bounds()
    if len(pb):
        aim = rng.random(n) < 0.5
        target = pb[rng.integers(0, len(pb), n)]
        d[aim] = 0.5 * (target[aim, :3] + target[aim, 3:]) - o[aim]
    flat = rng.random(n) < 0.25
    zero = rng.random((n, 3)) < 0.5
    zero[np.all(zero, axis=1), 0] = False
    sign = np.where(rng.random((n, 3)) < 0.5, -0.0, 0.0)
    d = np.where(flat[:, None] & zero, sign, d)
    d[~np.any(d != 0.0, axis=1)] = (1.0, 0.0, 0.0)
    return o, d


def assert_same_hits(scene, rays, tmin=0.0, tmax=np.inf, **params):
    """BVH nearest hits and shadow answers equal brute force's, bit for bit."""
    o, d = rays
    brute = build_accel(scene, "brute")
    bvh = build_accel(scene, "bvh", **params)
    tb, pb = intersect_prims(scene, brute, o, d, tmin, tmax)
    tv, pv = intersect_prims(scene, bvh, o, d, tmin, tmax)
    bad = np.flatnonzero((tb != tv) | (pb != pv))
    assert len(bad) == 0, f"{len(bad)} rays differ, first {bad[0]}: brute {tb[bad[0]], pb[bad[0]]}, bvh {tv[bad[0]], pv[bad[0]]}"
    # Shadow segments ending short of, at and beyond the nearest hit.
    seg = np.where(np.isfinite(tb), tb, 1.0) * np.array([0.5, 1.0, 2.0])[np.arange(len(tb)) % 3]
    seg = np.minimum(seg, tmax)
    assert np.array_equal(occluded(scene, brute, o, d, tmin, seg), occluded(scene, bvh, o, d, tmin, seg))
    return tb, pb


scenes = st.builds(
    random_scene,
    seed=st.integers(0, 2**32 - 1),
    nt=st.integers(0, 120),
    ns=st.integers(0, 60),
    nc=st.integers(0, 20),
    clustered=st.booleans(),
)


# --- accel ---------------------------------------------------------------


@HYPO
@given(scene=scenes, leaf_size=st.integers(1, 8), bins=st.integers(2, 32))
def test_accel_invariants(scene, leaf_size, bins):
    s = build_accel(scene, "bvh", leaf_size=leaf_size, bins=bins)
    check_bvh(s.arrays, scene.prim_bounds())
    n = scene.n_prims
    assert s.stats["nodes"] == len(s.arrays.node_info) <= max(2 * n - 1, 1)
    assert s.stats["max_depth"] == node_depths(s.arrays).max()
    info = s.arrays.node_info
    leaf = info[:, 0] >= 0
    assert s.stats["leaves"] == int(leaf.sum())
    # A leaf over MAX_LEAF (255) is only one whose centroids coincide.
    b = scene.prim_bounds()
    for first, count, _ in info[leaf & (info[:, 1] > 255)]:
        c = b[s.arrays.node_prims[first:first + count]]
        c = c[:, :3] + c[:, 3:]
        assert np.all(c == c[0])


def test_check_bvh_catches_broken_accels():
    scene = random_scene(7, 60, 30, 5, False)
    acc = build_accel(scene, "bvh").arrays
    bounds = scene.prim_bounds()
    check_bvh(acc, bounds)
    prims = acc.node_prims.copy()
    prims[[0, -1]] = prims[[0, 0]]
    with pytest.raises(AssertionError, match="permutation"):
        check_bvh(acc._replace(node_prims=prims), bounds)
    box = acc.node_box.copy()
    box[1, 3:] = box[0, 3:] + 1.0
    with pytest.raises(AssertionError, match="sticks out"):
        check_bvh(acc._replace(node_box=box), bounds)


def test_empty_scene_misses_everything():
    scene = Scene.from_arrays()
    s = build_accel(scene, "bvh")
    assert s.arrays.kind[0] == KIND_BVH
    check_bvh(s.arrays, scene.prim_bounds())
    o = np.zeros((5, 3))
    d = np.eye(3)[[0, 1, 2, 0, 1]]
    t, p = intersect_prims(scene, s, o, d)
    assert np.all(np.isinf(t)) and np.all(p == -1)
    assert not occluded(scene, s, o, d).any()


def geometric_spheres(n=400, rate=0.5):
    """Spheres shrinking geometrically toward the origin: SAH peels one or two
    off per level, far deeper than the traversal stack unless bounded."""
    x = np.exp(-np.arange(n) * rate)
    return Scene.from_arrays(spheres=np.stack([x, 0 * x, 0 * x, 0.1 * x], axis=1))


def test_depth_is_bounded_by_the_stack_and_deep_trees_trace_exactly():
    scene = geometric_spheres()
    bounds = scene.prim_bounds()
    unbounded_depth = build_kernel(bounds, 4, 16, 0.5, 10_000)[3]
    assert unbounded_depth >= STACK, "the scene no longer exercises the depth bound"
    s = build_accel(scene, "bvh")
    check_bvh(s.arrays, bounds)
    assert s.stats["max_depth"] < STACK
    # Rays from above at every sphere, the deepest ones included.
    c = scene.spheres[:, :3]
    o = np.tile([0.0, 2.0, 0.0], (len(c), 1))
    assert_same_hits(scene, (o, c - o))


def test_parameters_are_checked():
    scene = random_scene(1, 10, 0, 0, False)
    for bad in (dict(leaf_size=0), dict(bins=1), dict(leaf_size=2.5), dict(traversal_cost=-1.0)):
        with pytest.raises(AdagridError, match="bvh: "):
            build_accel(scene, "bvh", **bad)
    with pytest.raises(ValueError, match="leaf_size"):
        build_accel(scene, "bvh", leaf=4)


# --- exactness against brute force --------------------------------------------


@HYPO
@given(scene=scenes, seed=st.integers(0, 2**32 - 1), leaf_size=st.sampled_from([1, 4, 16]))
def test_random_scenes_match_brute_force(scene, seed, leaf_size):
    assert_same_hits(scene, random_rays(scene, 300, seed), leaf_size=leaf_size)


def test_ray_intervals_match_brute_force():
    scene = random_scene(3, 200, 100, 30, False)
    o, d = random_rays(scene, 2000, 4)
    rng = np.random.default_rng(5)
    tmin = rng.random(len(o)) * 0.5
    tmax = tmin + rng.random(len(o)) * 2.0
    assert_same_hits(scene, (o, d), tmin, tmax)


def test_axis_parallel_rays_on_box_planes():
    """Axis-aligned unit squares and spheres on an integer lattice; rays with
    exact +-0.0 components start on the planes of primitive and node boxes."""
    quads = []
    for x in range(4):
        for y in range(4):
            z = float((x + y) % 3)
            a, b, c, e = (x, y, z), (x + 1, y, z), (x + 1, y + 1, z), (x, y + 1, z)
            quads += [(a, b, c), (a, c, e)]
    tri = np.array(quads, dtype=np.float64)
    sph = np.array([(x + 0.5, y + 0.5, 4.0, 0.5) for x in range(4) for y in range(4)])
    scene = Scene.from_arrays(tri_vertices=tri, spheres=sph)
    grid = np.arange(-0.5, 5.0, 0.5)
    o, d = [], []
    for u in grid:
        for v in grid:
            for w in (-1.0, 0.0, 2.0, 4.5, 6.0):
                for axis in range(3):
                    for sign in (1.0, -1.0):
                        p = np.roll([u, v, w], axis)
                        q = np.where(np.arange(3) == axis, sign, sign * 0.0)
                        o.append(p)
                        d.append(q)
    o, d = np.array(o), np.array(d)
    assert np.any(np.signbit(d) & (d == 0.0)), "no -0.0 components"
    t, p = assert_same_hits(scene, (o, d))
    assert (p >= 0).sum() > 200, "too few rays hit anything to test much"


def test_slab_interval_on_box_planes_with_zero_components():
    """The box test against a closed-box oracle, origins on the box's planes
    and direction components +-0.0 (where 0 * inf = NaN must not lose the box)."""
    box = np.array([[0.0, 0.0, 0.0, 1.0, 1.0, 1.0]])
    coords = (-0.5, 0.0, 0.5, 1.0, 1.5)
    comps = (-1.0, -0.0, 0.0, 2.0)
    checked = 0
    for o in np.array(np.meshgrid(coords, coords, coords)).reshape(3, -1).T:
        for d in np.array(np.meshgrid(comps, comps, comps)).reshape(3, -1).T:
            if not np.any(d != 0.0):
                continue
            # Oracle: the line o + t d, t real, meets the closed box.
            lo, hi = -np.inf, np.inf
            for a in range(3):
                if d[a] == 0.0:
                    if not 0.0 <= o[a] <= 1.0:
                        lo, hi = 1.0, 0.0
                else:
                    ta, tb = sorted(((0.0 - o[a]) / d[a], (1.0 - o[a]) / d[a]))
                    lo, hi = max(lo, ta), min(hi, tb)
            with np.errstate(divide="ignore"):
                inv = 1.0 / d  # +-inf for +-0.0, as the kernels compute it
            ok, tn, tf = slab(box, 0, *o, *inv, -np.inf, np.inf)
            assert ok == (lo <= hi), (o, d, tn, tf)
            if lo <= hi:
                assert tn <= lo and tf >= hi
            checked += 1
    assert checked > 5000


def test_grazing_rays_along_sphere_box_faces():
    """Rays in the planes of the spheres' box faces, one ulp either side:
    the tangent hits brute force reports must survive the box tests."""
    rng = np.random.default_rng(21)
    sph = np.concatenate([rng.random((200, 3)) * 10 - 5, 0.01 + rng.random((200, 1))], axis=1)
    scene = Scene.from_arrays(spheres=sph)
    o, d = [], []
    for cx, cy, cz, r in sph:
        for z in (cz + r, cz - r):
            for zz in (np.nextafter(z, -np.inf), z, np.nextafter(z, np.inf)):
                o += [(cx - 20.0, cy, zz), (cx, cy + 20.0, zz)]
                d += [(1.0, 0.0, 0.0), (-0.0, -1.0, 0.0)]
    assert_same_hits(scene, (np.array(o), np.array(d)))


def test_ties_go_to_the_smaller_index():
    """Pairs of overlapping coplanar triangles hit at exactly t = 1; the larger
    index lies at smaller x, where the near-first order visits it first."""
    tri = []
    for k in range(16):
        x = 4.0 * k
        tri.append([(x + 1, 0, 0), (x + 3, 0, 0), (x + 1, 2, 0)])  # smaller index, right
        tri.append([(x, 0, 0), (x + 2, 0, 0), (x, 2, 0)])  # larger index, left
    tri = np.array(tri, dtype=np.float64)
    scene = Scene.from_arrays(tri_vertices=tri)
    o = np.array([(4.0 * k + 1.25, 0.25, -1.0) for k in range(16)])
    d = np.tile([0.0, 0.0, 1.0], (16, 1))
    t, p = assert_same_hits(scene, (o, d), leaf_size=1)
    assert np.all(t == 1.0)
    assert np.array_equal(p, 2 * np.arange(16))


@pytest.mark.parametrize("name", ["balls.nff", "teapot.nff", "tetra.nff"])
def test_spd_scenes_match_brute_force(spd, name):
    from core.render.camera import eye_rays
    from core.scene.io import load_scene

    scene = load_scene(spd(name))
    cam = scene.camera.with_size(32, 32)
    o, d, tmin = eye_rays(cam)
    ro, rd = random_rays(scene, 1200, 11)
    t, p = assert_same_hits(scene, (np.concatenate([o, ro]), np.concatenate([d, rd])),
                            np.concatenate([tmin, np.zeros(len(ro))]))
    assert (p >= 0).sum() > 100
    # Shadow rays from the eye rays' hit points toward each light.
    hit = np.flatnonzero(p[: len(o)] >= 0)[:300]
    pts = o[hit] + t[hit, None] * d[hit]
    brute = build_accel(scene, "brute")
    bvh = build_accel(scene, "bvh")
    for light in scene.lights[:, :3]:
        sd = light - pts
        assert np.array_equal(occluded(scene, brute, pts, sd, 1e-6, 1.0), occluded(scene, bvh, pts, sd, 1e-6, 1.0))


# --- statistics --------------------------------------------------------------


def test_counters_count_bvh_work():
    scene = random_scene(9, 0, 2000, 0, False)
    o, d = random_rays(scene, 500, 10)
    far = np.tile([50.0, 50.0, 50.0], (100, 1))  # rays from far away, pointing off
    o = np.concatenate([o, far])
    d = np.concatenate([d, np.tile([1.0, 0.0, 0.0], (100, 1))])
    brute_c = np.zeros(NSTATS, np.int64)
    bvh_c = np.zeros(NSTATS, np.int64)
    intersect_prims(scene, build_accel(scene, "brute"), o, d, counters=brute_c)
    intersect_prims(scene, build_accel(scene, "bvh"), o, d, counters=bvh_c)
    assert bvh_c[STAT_QUERIES] == len(o)
    assert bvh_c[STAT_TESTS_TRI] == 0 and bvh_c[STAT_TESTS_CONE] == 0
    assert 0 < bvh_c[STAT_TESTS_SPHERE] < brute_c[STAT_TESTS_SPHERE] / 20
    assert bvh_c[STAT_STEPS] > 0
    # The rays that miss the root box cost no steps and no tests.
    miss_c = np.zeros(NSTATS, np.int64)
    intersect_prims(scene, build_accel(scene, "bvh"), far, d[-100:], counters=miss_c)
    assert miss_c[STAT_QUERIES] == 100 and miss_c[STAT_STEPS] == 0 and miss_c[STAT_TESTS_SPHERE] == 0
