"""Stress suite, hard rays with analytic answers (issue 7): axis-parallel rays
onto a plane exactly in z = 0, spheres far from the origin against a
high-precision (decimal) reference, far rays onto flat scenes, and
directions with denormal and huge components."""

from __future__ import annotations

from decimal import Decimal, getcontext

import numpy as np
import pytest

from core.accel.query import intersect_prims, occluded
from core.bench.stress import build_all, stress_rays
from core.scene.model import Scene
from core.scene.stress_scenes import STRESS_SCENES, flat_one_axis, flat_two_axes, plane_patch


@pytest.fixture(scope="module")
def patch_built():
    scene = plane_patch()
    return scene, build_all(scene)


def test_axis_parallel_rays_onto_the_plane_hit_at_the_exact_distance(patch_built):
    # Rays straight down / up through every triangle's centroid, the other
    # components exactly 0.0 or -0.0.  The plane is z = 0 exactly, so the
    # watertight test's t = (u az + v bz + w cz) / (u + v + w) has
    # az = bz = cz = |oz|; with |oz| a power of two every product and sum is
    # that power times the exact sums, so t is |oz| exactly, and the
    # triangle hit is the centroid's own.
    scene, built = patch_built
    cen = scene.tri_vertices.mean(axis=1)
    nt = len(cen)
    rng = np.random.default_rng(0)
    height = np.where(rng.random(nt) < 0.5, 2.0, -4.0)
    height[::7] = 2.0**27  # from very far above
    o = cen.copy()
    o[:, 2] = height
    d = np.where(rng.random((nt, 3)) < 0.5, 0.0, -0.0)
    d[:, 2] = -np.sign(height)
    for label, st in built.items():
        t, p = intersect_prims(scene, st, o, d)
        assert np.array_equal(p, np.arange(nt)), label
        assert np.array_equal(t, np.abs(height)), label
        assert occluded(scene, st, o, d).all(), label


def test_rays_in_the_plane_of_the_patch_miss(patch_built):
    # Rays lying in z = 0 (dz exactly 0): a zero-thickness box must not trap
    # them, and a triangle seen edge-on is not hit.
    scene, built = patch_built
    rng = np.random.default_rng(1)
    o = np.concatenate([rng.uniform(-3, 3, (64, 2)), np.zeros((64, 1))], axis=1)
    d = np.concatenate([rng.standard_normal((64, 2)), np.full((64, 1), -0.0)], axis=1)
    for label, st in built.items():
        t, p = intersect_prims(scene, st, o, d)
        assert np.all(p == -1) and np.all(np.isinf(t)), label


def _sphere_t(o, d, c, r):
    """Exact-ish nearest positive root of |o + t d - c| = r in 60-digit decimal
    (the float64 inputs are converted exactly); None on a miss."""
    getcontext().prec = 60
    o = [Decimal(float(x)) for x in o]
    d = [Decimal(float(x)) for x in d]
    c = [Decimal(float(x)) for x in c]
    r = Decimal(float(r))
    f = [oi - ci for oi, ci in zip(o, c)]
    a = sum(x * x for x in d)
    b = sum(x * y for x, y in zip(f, d))
    cc = sum(x * x for x in f) - r * r
    disc = b * b - a * cc
    if disc < 0:
        return None
    root = disc.sqrt()
    for t in ((-b - root) / a, (-b + root) / a):
        if t > 0:
            return float(t)
    return None


@pytest.mark.parametrize("offset", [0.0, 1e6, 1e7, 1e9])
def test_spheres_far_from_the_origin_match_a_decimal_reference(offset):
    rng = np.random.default_rng(int(offset) % 97)
    centres = offset + rng.uniform(-5, 5, (6, 3))
    radii = np.array([1e-3, 0.01, 0.3, 1.0, 2.5, 1e-2])
    scene = Scene.from_arrays(spheres=np.concatenate([centres, radii[:, None]], axis=1))
    built = build_all(scene)
    # Origins near the spheres and 1e8 away; directions at a random point of a sphere.
    k = 48
    which = rng.integers(0, 6, k)
    target = centres[which] + 0.9 * radii[which, None] * rng.uniform(-1, 1, (k, 3)) / np.sqrt(3)
    o = centres[which] + rng.standard_normal((k, 3)) * 20.0
    o[::3] = target[::3] + 1e8 * rng.standard_normal((len(o[::3]), 3))
    d = target - o
    ref = np.full(k, np.inf)
    ref_p = np.full(k, -1)
    for i in range(k):
        for j in range(6):
            tj = _sphere_t(o[i], d[i], centres[j], radii[j])
            if tj is not None and tj < ref[i]:
                ref[i], ref_p[i] = tj, j
    assert np.all(ref_p >= 0)  # every ray is aimed inside a sphere
    for label, st in built.items():
        t, p = intersect_prims(scene, st, o, d)
        assert np.array_equal(p, ref_p), label
        assert np.all(np.abs(t - ref) <= 1e-9 * ref), f"{label}: worst {np.max(np.abs(t - ref) / ref):.3g}"


@pytest.mark.parametrize("case", ["plane_patch", "flat_one_axis", "flat_two_axes", "sliver"])
def test_far_rays_onto_thin_scenes_are_not_lost(case):
    # From 1e8 away the ray crosses a box of thickness ~1e-9 within less than
    # one ulp of t: rounding must not make the box interval empty.
    scene = STRESS_SCENES[case]()
    built = build_all(scene)
    rng = np.random.default_rng(4)
    tri = scene.tri_vertices
    w = rng.dirichlet([1.0, 1.0, 1.0], 400)
    i = rng.integers(0, len(tri), 400)
    target = np.einsum("nk,nkj->nj", w, tri[i])
    u = rng.standard_normal((400, 3))
    o = target + 1e8 * u / np.linalg.norm(u, axis=1, keepdims=True)
    d = target - o
    ref_t, ref_p = intersect_prims(scene, built["brute"], o, d)
    if case in ("plane_patch", "flat_one_axis"):
        # Aimed inside ordinary triangles: (almost) all hit.  (Slivers 1e-9 and
        # 1e-12 wide are thinner than the far ray's rounding: many miss.)
        assert np.mean(ref_p >= 0) > 0.9
    for label, st in built.items():
        t, p = intersect_prims(scene, st, o, d)
        assert np.array_equal(p, ref_p) and np.array_equal(t, ref_t), f"{case}/{label}: {(p != ref_p).sum()} differ"


@pytest.mark.parametrize("case", ["offset_1e6", "mixed_scales", "single_cone", "sliver"])
@pytest.mark.parametrize("k", [-1060, -1000, -500, 500, 1000, 1020])
def test_direction_magnitude_does_not_change_the_hit(case, k):
    # t is in units of the direction: scaling every direction by 2^k must hit
    # the same primitives at t 2^-k (rounded once, where it leaves the normal
    # range), from subnormal directions to ones near float64's largest value.
    # Where t 2^-k passes float64's range the hit lies beyond every finite
    # tmax: a miss (core.accel.query's documented rule).
    scene = STRESS_SCENES[case]()
    built = build_all(scene)
    rays = stress_rays(scene, None, n=48, seed=9)
    keep = rays.family == "random"
    o, d = rays.o[keep], rays.d[keep]
    d = d / np.abs(d).max(axis=1, keepdims=True)  # largest component 1: 2^k d is exact
    ref_t, ref_p = intersect_prims(scene, built["brute"], o, d)
    want_t = np.ldexp(ref_t, -k)
    want_p = np.where(np.isinf(want_t), -1, ref_p)
    if k == -1060:
        assert np.all(want_p == -1)  # every t ~ 1e319
    for label, st in built.items():
        t, p = intersect_prims(scene, st, o, np.ldexp(d, k))
        if k == -1060:
            # Subnormal directions keep only ~14 bits, so only the overflow rule is exact here.
            assert np.all(p == -1) and np.all(np.isinf(t)), label
            continue
        assert np.array_equal(p, want_p), f"{label}: {(p != want_p).sum()} of {len(p)} differ"
        assert np.array_equal(t, want_t), label
        assert np.array_equal(occluded(scene, st, o, np.ldexp(d, k)), ref_p >= 0), label


@pytest.mark.parametrize("big", [1e300, 1e150, 1e-150, 1e-300])
def test_huge_and_tiny_directions_match_the_unit_ray(big):
    scene = STRESS_SCENES["offset_1e7"]()
    built = build_all(scene)
    rays = stress_rays(scene, None, n=48, seed=10)
    keep = rays.family == "random"
    o, d = rays.o[keep], rays.d[keep]
    ref_t, ref_p = intersect_prims(scene, built["brute"], o, d)
    for label, st in built.items():
        t, p = intersect_prims(scene, st, o, d * big)
        assert np.array_equal(p, ref_p), label
        hit = p >= 0
        assert np.all(np.abs(t[hit] * big - ref_t[hit]) <= 1e-12 * ref_t[hit]), label


def test_denormal_components_beside_ordinary_ones():
    # A 1e-300 component is a real (if tiny) slope and 5e-324 one the facade
    # takes as 0 (core.accel.query): either way the answer is the one of the
    # ray with that component exactly 0, for rays not through an edge.
    scene = STRESS_SCENES["teapot_in_stadium"]()
    built = build_all(scene)
    rays = stress_rays(scene, None, n=64, seed=11)
    keep = rays.family == "random"
    o, d = rays.o[keep], rays.d[keep].copy()
    d[:, 1] = 0.0
    ref_t, ref_p = intersect_prims(scene, built["brute"], o, d)
    for tiny in (5e-324, -5e-324, 1e-300):
        dt = d.copy()
        dt[:, 1] = tiny
        for label, st in built.items():
            t, p = intersect_prims(scene, st, o, dt)
            assert np.array_equal(p, ref_p), f"{label} {tiny}"
            assert np.allclose(t, ref_t, rtol=1e-12), f"{label} {tiny}"


def test_rays_from_inside_a_sphere_and_on_its_surface():
    scene = STRESS_SCENES["single_sphere"]()
    c, r = scene.spheres[0, :3], scene.spheres[0, 3]
    built = build_all(scene)
    rng = np.random.default_rng(12)
    u = rng.standard_normal((64, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    o = np.repeat(c[None], 64, axis=0)
    for label, st in built.items():
        t, p = intersect_prims(scene, st, o, u)
        assert np.all(p == 0) and np.allclose(t, r, rtol=1e-14), label  # from the centre: t = r
        # From the surface point going inwards: the far side, at 2 r cos(angle)
        # (tmin past the start, which lies on the sphere within rounding).
        s = c + r * u
        din = -u + 0.3 * rng.standard_normal((64, 3))
        t2, p2 = intersect_prims(scene, st, s, din, 1e-9)
        cosang = np.einsum("ij,ij->i", -u, din) / np.linalg.norm(din, axis=1)
        going_in = cosang > 0.05
        assert np.all(p2[going_in] == 0), label
        assert np.allclose(t2[going_in] * np.linalg.norm(din[going_in], axis=1), 2 * r * cosang[going_in], rtol=1e-9)


def test_flat_scenes_keep_every_hit_of_the_stress_rays():
    for scene in (flat_one_axis(), flat_two_axes()):
        built = build_all(scene)
        rays = stress_rays(scene, built, n=64, seed=13)
        ref_t, ref_p = intersect_prims(scene, built["brute"], rays.o, rays.d, rays.tmin)
        for label, st in built.items():
            t, p = intersect_prims(scene, st, rays.o, rays.d, rays.tmin)
            assert np.array_equal(p, ref_p) and np.array_equal(t, ref_t), f"{scene.name}/{label}"
