"""Stress suite through the renderer (issue 7): no NaN or Inf pixel on any
stress scene, the same image and ray counts on every accel, and no
self-intersection of secondary rays at any scale (no shadow acne on convex
objects, no refraction leaking out of a small glass sphere far from the
origin)."""

from __future__ import annotations

import numpy as np
import pytest

from core.accel.factory import build_accel
from core.bench.stress import ACCELS
from core.render.camera import framing_camera
from core.render.options import RenderOptions
from core.render.tiles import render_image
from core.scene.model import Camera, Scene
from core.scene.stress_scenes import STRESS_SCENES, sphere_mesh, translate

SIZE = 20
RENDER_CASES = ["teapot_in_stadium", "mixed_scales", "offset_1e6", "offset_1e7", "plane_patch", "sliver",
                "flat_one_axis", "flat_two_axes", "single_cone", "empty", "sphere_mesh"]


def _camera(scene):
    cam = scene.camera if scene.camera is not None else framing_camera(scene)
    return cam.with_size(SIZE, SIZE)


@pytest.mark.parametrize("case", RENDER_CASES)
def test_renders_are_finite_and_the_same_on_every_accel(case):
    scene = STRESS_SCENES[case]()
    cam = _camera(scene)
    ref_img, ref_stats = None, None
    for label, kind, params in ACCELS:
        img, stats = render_image(scene, build_accel(scene, kind, **params), cam, RenderOptions(max_depth=4), tile=8)
        assert np.all(np.isfinite(img)), f"{case}/{label}: NaN or Inf pixels"
        assert img.min() >= 0.0, f"{case}/{label}"
        if ref_img is None:
            ref_img, ref_stats = img, stats
            continue
        assert stats["rays"] == ref_stats["rays"], f"{case}/{label}"
        assert np.array_equal(img, ref_img), f"{case}/{label}: image differs from brute force"


def _lit(scene: Scene, lights, camera) -> Scene:
    lights = np.asarray(lights, dtype=np.float64).reshape(-1, 3)
    return Scene.from_arrays(
        tri_vertices=scene.tri_vertices, spheres=scene.spheres, materials=scene.materials,
        prim_material=scene.prim_material, lights=np.concatenate([lights, np.ones_like(lights)], axis=1),
        camera=camera,
    )


def _sphere_scene(offset: float, radius: float, material) -> Scene:
    c = np.array([offset, -offset, 0.5 * offset])
    cam = Camera(eye=tuple(c + radius * np.array([0.3, -4.0, 1.2])), at=tuple(c), up=(0.0, 0.0, 1.0),
                 angle=40.0, hither=1e-3 * radius, width=SIZE, height=SIZE)
    lights = [c + radius * np.array([3.0, -2.0, 4.0]), c + radius * np.array([-4.0, -1.0, 0.5])]
    return _lit(Scene.from_arrays(spheres=[[*c, radius]], materials=[material]), lights, cam)


OPAQUE = [0.9, 0.8, 0.7, 0.8, 0.2, 20.0, 0.0, 1.0]
GLASS = [1.0, 1.0, 1.0, 0.1, 0.1, 30.0, 0.9, 1.5]
PLACES = [(0.0, 1.0), (0.0, 1e-4), (0.0, 1e4), (1e6, 1.0), (1e7, 1.0), (1e6, 1e-3), (1e7, 1e-2)]


@pytest.mark.parametrize("offset,radius", PLACES)
def test_no_shadow_acne_on_a_convex_object(offset, radius):
    # A point of a convex surface that faces the light sees it: every shadow
    # ray from the lone sphere, and from a closed convex mesh, is unblocked.
    scene = _sphere_scene(offset, radius, OPAQUE)
    for kind in ("brute", "adaptive"):
        _, stats = render_image(scene, build_accel(scene, kind), options=RenderOptions(max_depth=1), tile=SIZE)
        assert stats["rays"]["shadow"] > 0
        assert stats["rays"]["shadow_blocked"] == 0, f"{kind}: {stats['rays']}"
    mesh = translate(sphere_mesh(2, radius=radius), (offset, -offset, 0.5 * offset))
    mesh = _lit(mesh, scene.lights[:, :3], scene.camera)
    _, stats = render_image(mesh, build_accel(mesh, "regular"), options=RenderOptions(max_depth=1), tile=SIZE)
    assert stats["rays"]["shadow"] > 0 and stats["rays"]["shadow_blocked"] == 0, stats["rays"]


@pytest.mark.parametrize("offset,radius", PLACES)
def test_refraction_does_not_leak_out_of_a_glass_sphere(offset, radius):
    # With max_depth 2 every refracted ray starts just inside the sphere (the
    # eye ray enters it; from outside, ior 1.5 never reflects totally), and a
    # ray inside a sphere always hits it: refracted hits == refracted rays.
    scene = _sphere_scene(offset, radius, GLASS)
    for kind in ("brute", "adaptive", "bvh"):
        _, stats = render_image(scene, build_accel(scene, kind), options=RenderOptions(max_depth=2), tile=SIZE)
        r = stats["rays"]
        assert r["refracted"] > 0 and r["refracted_hits"] == r["refracted"], f"{kind}: {r}"


def test_plane_patch_lit_from_above_has_no_acne():
    scene = STRESS_SCENES["plane_patch"]()
    for kind in ("brute", "regular", "adaptive"):
        _, stats = render_image(scene, build_accel(scene, kind), _camera(scene), RenderOptions(max_depth=1))
        assert stats["rays"]["shadow"] > 0 and stats["rays"]["shadow_blocked"] == 0, stats["rays"]


@pytest.mark.xfail(strict=True, reason=(
    "core/render/_kernels.py offset_coord moves secondary-ray origins by 2^20 ulps of each coordinate "
    "(2^-33 absolute below 1/32): more than the diameter of a glass sphere of radius < ~2e-10 x its "
    "coordinates' magnitude (1e-9 at 1e3, 1e-12 at the origin), so refracted rays start outside it and leak; "
    "a fix needs an offset below the floor for tiny primitives (the far-eye acne fix, which scales the offset "
    "with |o| + |t d|, only ever raises it).  Beyond the suite's 1e-6..1e6 scales."))
@pytest.mark.parametrize("offset,radius", [(1e3, 1e-9), (0.0, 1e-12)])
def test_refraction_in_glass_spheres_below_the_offset_scale(offset, radius):
    scene = _sphere_scene(offset, radius, GLASS)
    _, stats = render_image(scene, build_accel(scene, "brute"), options=RenderOptions(max_depth=2), tile=SIZE)
    assert stats["rays"]["refracted_hits"] == stats["rays"]["refracted"] > 0


@pytest.mark.parametrize("distance", [1e6, 1e8])
def test_no_shadow_acne_with_the_eye_far_away(distance):
    cam = Camera(eye=(0.1 * distance, -distance, 0.3 * distance), at=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0),
                 angle=2 * 57.3 * 0.25 / distance, hither=1e-3, width=SIZE, height=SIZE)
    scene = _lit(Scene.from_arrays(spheres=[[0.0, 0.0, 0.0, 1.0]], materials=[OPAQUE]),
                 [(3.0, -2.0, 4.0), (-4.0, -1.0, 0.5)], cam)
    _, stats = render_image(scene, build_accel(scene, "brute"), options=RenderOptions(max_depth=1), tile=SIZE)
    assert stats["rays"]["eye_hits"] > 0 and stats["rays"]["shadow_blocked"] == 0, stats["rays"]
