"""Every accel's nearest hit equals brute force: property-based over random
scenes and rays, and on the SPD scenes; plus the intersect facade's contract."""

from __future__ import annotations


import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.accel import build_accel
from core.accel.layout import NSTATS, STAT_QUERIES, STAT_TESTS_SPHERE, STAT_TESTS_TRI
from core.accel.query import intersect, intersect_prims, occluded
from core.errors import AdagridError
from core.scene.model import Scene
from tests.conftest import spd_path
from tests.core.shared import ACCELS, IDS, assert_matches_brute, random_rays, random_scene

PROFILE = settings(derandomize=True, max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _grid_rays(accel, rng, n):
    """Rays through voxel corners and along voxel edges of a grid accel."""
    a = accel.arrays
    if len(a.grid_box) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    g = rng.integers(0, len(a.grid_box))
    lo, hi, res = a.grid_box[g, :3], a.grid_box[g, 3:], a.grid_res[g]
    cs = (hi - lo) / res
    corner = lo + rng.integers(0, res + 1, (n, 3)) * cs
    d = rng.choice([-1.0, -0.0, 0.0, 1.0], (n, 3)) * cs
    d[~np.any(d != 0, axis=1), 0] = 1.0
    d[: n // 2] = rng.integers(-2, 3, (n // 2, 3)) * cs  # lattice diagonals
    d[: n // 2][~np.any(d[: n // 2] != 0, axis=1)] = cs
    return corner - 3.0 * d, d


scenes = st.builds(
    lambda seed, mix, clusters, size: (seed, mix, clusters, size),
    st.integers(0, 2**32 - 1),
    st.sampled_from([(60, 0, 0), (0, 60, 0), (0, 0, 40), (40, 30, 20), (150, 80, 30), (1, 0, 0), (0, 1, 1)]),
    st.sampled_from([0, 1, 3]),
    st.sampled_from([0.05, 0.5, 2.0]),
)


@pytest.mark.parametrize("kind,params", ACCELS, ids=IDS)
@PROFILE
@given(case=scenes)
def test_nearest_hit_equals_brute_force(kind, params, case):
    seed, (nt, ns, nc), clusters, size = case
    rng = np.random.default_rng(seed)
    scene = random_scene(rng, nt, ns, nc, spread=10.0, size=size, clusters=clusters)
    accel = build_accel(scene, kind, **params)
    box = scene.bounds()
    o1, d1 = random_rays(rng, box, 300)
    o2, d2 = _grid_rays(accel, rng, 200)
    # Rays starting inside primitives' boxes (so inside spheres and cones).
    b = scene.prim_bounds()[rng.integers(0, scene.n_prims, 100)]
    o3 = b[:, :3] + rng.random((100, 3)) * (b[:, 3:] - b[:, :3])
    d3 = rng.normal(size=(100, 3))
    o, d = np.concatenate([o1, o2, o3]), np.concatenate([d1, d2, d3])
    assert_matches_brute(scene, accel, o, d)
    tmin = rng.random(len(o)) * 3
    assert_matches_brute(scene, accel, o, d, tmin, tmin + rng.random(len(o)) * 10)


@pytest.mark.parametrize("name", ["balls.nff", "teapot.nff", "tetra.nff"])
def test_spd_scenes_match_brute_force(name):
    from core.scene.io import load_scene

    scene = load_scene(spd_path(name))
    rng = np.random.default_rng(12)
    box = scene.bounds()
    o, d = random_rays(rng, box, 1500)
    cam = scene.camera
    eye = np.array(cam.eye)
    # Eye rays towards the scene, the SPD renders' main load.
    d_eye = np.array(cam.at) - eye + rng.normal(size=(1500, 3)) * np.linalg.norm(np.array(cam.at) - eye) * 0.3
    o = np.concatenate([o, np.tile(eye, (1500, 1))])
    d = np.concatenate([d, d_eye])
    ref = intersect_prims(scene, build_accel(scene, "brute"), o, d)
    for kind, params in ACCELS:
        assert_matches_brute(scene, build_accel(scene, kind, **params), o, d, reference=ref)
    assert np.sum(ref[1] >= 0) > 500


# --- the facade ---------------------------------------------------------------


@pytest.fixture(scope="module")
def small():
    rng = np.random.default_rng(0)
    scene = random_scene(rng, 30, 20, 5, spread=4.0)
    return scene, build_accel(scene, "regular")


def test_intersect_returns_source_primitives():
    # A quad (two triangles, one source) and a sphere (source 1).
    tri = [[[0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0, 0, 0], [1, 1, 0], [0, 1, 0]]]
    scene = Scene.from_arrays(
        tri_vertices=tri, spheres=[[5.0, 0.0, 0.0, 1.0]], prim_source=[0, 0, 1], source_kind=[1, 3]
    )
    st_ = build_accel(scene, "regular")
    o = np.array([[0.7, 0.2, 1.0], [0.2, 0.7, 1.0], [5.0, 0.0, 3.0], [9.0, 9.0, 9.0]])
    d = np.array([[0, 0, -1.0], [0, 0, -1.0], [0, 0, -1.0], [0, 0, 1.0]])
    t, src = intersect(scene, st_, o, d)
    assert src.tolist() == [0, 0, 1, -1]
    assert t[:3] == pytest.approx([1.0, 1.0, 2.0]) and t[3] == np.inf
    _, prim = intersect_prims(scene, st_, o, d)
    assert prim.tolist() == [0, 1, 2, -1]


def test_counters_are_summed(small):
    scene, st_ = small
    rng = np.random.default_rng(1)
    o, d = random_rays(rng, scene.bounds(), 700)
    c = np.zeros(NSTATS, np.int64)
    intersect_prims(scene, build_accel(scene, "brute"), o, d, counters=c)
    assert c[STAT_QUERIES] == 700
    assert c[STAT_TESTS_TRI] == 700 * scene.n_triangles and c[STAT_TESTS_SPHERE] == 700 * scene.n_spheres
    c2 = np.zeros(NSTATS, np.int64)
    intersect_prims(scene, st_, o, d, counters=c2)
    occluded(scene, st_, o, d, counters=c2)
    assert c2[STAT_QUERIES] == 1400 and 0 < c2[STAT_TESTS_TRI] < c[STAT_TESTS_TRI]


def test_results_do_not_depend_on_the_batch(small):
    scene, st_ = small
    rng = np.random.default_rng(2)
    o, d = random_rays(rng, scene.bounds(), 1000)
    t, p = intersect_prims(scene, st_, o, d)
    for lo, hi in ((0, 1), (3, 70), (500, 1000)):
        t2, p2 = intersect_prims(scene, st_, o[lo:hi], d[lo:hi])
        assert np.array_equal(t2, t[lo:hi]) and np.array_equal(p2, p[lo:hi])
    t3, p3 = intersect_prims(scene, st_, o[:0], d[:0])
    assert t3.shape == (0,) and p3.shape == (0,)


def test_results_and_counters_do_not_depend_on_the_thread_count(small):
    """One thread runs the serial worker, two the parallel kernel (core._parallel)."""
    from core.render.tiles import num_threads

    scene, st_ = small
    o, d = random_rays(np.random.default_rng(3), scene.bounds(), 5000)
    got = []
    for threads in (1, 2):
        c = np.zeros(NSTATS, np.int64)
        with num_threads(threads):
            t, p = intersect_prims(scene, st_, o, d, counters=c)
            blocked = occluded(scene, st_, o, d, counters=c)
        got.append((t, p, blocked, c))
    for a, b in zip(*got):
        assert np.array_equal(a, b)


@pytest.mark.parametrize(
    "o,d,kw,match",
    [
        (np.zeros((2, 3)), np.zeros((3, 3)), {}, r"\(n, 3\)"),
        (np.zeros((2, 2)), np.zeros((2, 2)), {}, r"\(n, 3\)"),
        (np.zeros((2, 3)), np.array([[1.0, 0, 0], [0, 0, 0]]), {}, "direction 1 is zero"),
        (np.array([[np.nan, 0, 0]]), np.ones((1, 3)), {}, "finite"),
        (np.zeros((1, 3)), np.array([[np.inf, 0, 0]]), {}, "finite"),
        (np.zeros((3, 3)), np.array([[1.0, 0, 0], [0, 1.0, 0], [0, -np.inf, 1.0]]), {}, "ray 2 is not finite"),
        (np.array([[0.0, 0, 0], [0, np.nan, 0]]), np.ones((2, 3)), {}, "ray 1 is not finite"),
        (np.zeros((1, 3)), np.ones((1, 3)), {"tmin": np.nan}, "tmin holds NaN"),
        (np.zeros((2, 3)), np.ones((2, 3)), {"tmax": np.ones(3)}, "tmax must be"),
    ],
)
def test_bad_rays_name_the_fix(small, o, d, kw, match):
    scene, st_ = small
    with pytest.raises(AdagridError, match=match):
        intersect(scene, st_, o, d, **kw)


@pytest.mark.parametrize("threads", [1, 2])
def test_the_first_bad_ray_of_a_big_batch_is_named_on_any_thread_count(small, threads):
    """Bad rays in several chunks of two workers (a zero direction late, a
    NaN in a chunk the other worker takes, an inf later still): the error
    names the first, checked against numpy, on 1 and 2 threads."""
    from core.render.tiles import num_threads

    scene, st_ = small
    n = 200_000
    rng = np.random.default_rng(5)
    o = rng.normal(size=(n, 3))
    d = rng.normal(size=(n, 3))
    d[150_123] = 0.0
    o[97_777, 2] = np.nan
    d[180_000, 0] = np.inf
    bad = ~np.isfinite(o).all(axis=1) | ~np.isfinite(d).all(axis=1) | ~d.any(axis=1)
    first = int(np.flatnonzero(bad)[0])
    with num_threads(threads), pytest.raises(AdagridError, match=f"ray {first} is not finite"):
        occluded(scene, st_, o, d)
    o[97_777, 2] = 0.0
    with num_threads(threads), pytest.raises(AdagridError, match="direction 150123 is zero"):
        intersect(scene, st_, o, d)


def test_an_accel_of_another_scene_is_rejected(small):
    scene, st_ = small
    other = Scene.from_arrays(spheres=[[0.0, 0.0, 0.0, 1.0]])
    with pytest.raises(AdagridError, match="another scene"):
        intersect(other, st_, np.zeros((1, 3)), np.ones((1, 3)))
    # A bare AccelArrays cannot be checked against the scene: refused, as render_tile refuses it.
    with pytest.raises(AdagridError, match=r"^occluded: pass the Accel .* not its \.arrays"):
        occluded(scene, st_.arrays, np.zeros((1, 3)), np.ones((1, 3)))
    with pytest.raises(AdagridError, match="counters"):
        intersect(scene, st_, np.zeros((1, 3)), np.ones((1, 3)), counters=np.zeros(3))
