"""Samples per pixel and adaptive area sampling (core.render.sampling):
pattern, determinism and tile independence, the limits (threshold 0 is
``corners``, a huge threshold traces the coarse lattice only), a slow naive
adaptive sampler as the oracle, ray counts, options and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from core.accel.query import intersect_prims
from core.accel.factory import build_accel
from core.errors import AdagridError
from core.render._kernels import render_points
from core.render.camera import camera_frame, eye_rays
from core.render.options import RenderOptions
from core.render.sampling import sample_offsets
from core.render.tiles import render_image, render_tile, tile_rects
from core.render.trace import render_arrays
from core.scene.model import Camera, Scene
from core.accel.layout import geometry_of
from core.render.stats import NCOUNTS, SAMPLING_COUNTS, empty_stats, merge_stats
from tests.core.shared import mixed_scene

W, H = 45, 38  # not multiples of the spacings: clipped squares at the right and bottom


@pytest.fixture(scope="module")
def scene():
    cam = Camera(eye=(0.3, -6.0, 2.0), at=(0.0, 0.0, -0.3), up=(0, 0, 1), angle=45.0, hither=0.01, width=W, height=H)
    return mixed_scene(cam)


@pytest.fixture(scope="module")
def accel(scene):
    return build_accel(scene, "regular")


def adaptive(threshold, spacing=8):
    return RenderOptions(sampling="adaptive", threshold=threshold, spacing=spacing)


# --- the sample pattern ---------------------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 4, 8, 16, 64])
def test_sample_offsets_are_stratified_inside_the_pixel(n):
    ox, oy = sample_offsets(n)
    assert ox.shape == oy.shape == (n,)
    assert np.all((ox > 0) & (ox < 1) & (oy > 0) & (oy < 1))
    # one sample in every column and every row stratum of width 1/n
    np.testing.assert_array_equal(np.sort(np.floor(ox * n)), np.arange(n))
    np.testing.assert_array_equal(np.sort(np.floor(oy * n)), np.arange(n))
    r = int(round(np.sqrt(n)))
    if r * r == n:  # and one in every cell of the r x r grid
        cells = np.floor(ox * r) * r + np.floor(oy * r)
        np.testing.assert_array_equal(np.sort(cells), np.arange(n))
    if n == 1:
        assert (ox[0], oy[0]) == (0.5, 0.5)


def test_sample_offsets_for_other_counts_stay_inside_and_distinct():
    for n in (3, 5, 7, 12):
        ox, oy = sample_offsets(n)
        assert np.all((ox > 0) & (ox < 1) & (oy > 0) & (oy < 1))
        assert len(set(zip(ox, oy))) == n


# --- samples per pixel ---------------------------------------------------------


def test_one_sample_is_center_sampling_exactly(scene, accel):
    a, sa = render_image(scene, accel, options=RenderOptions(sampling="center"))
    # samples=1 goes the normal way; force the sampled path with the same pattern.
    from core.render.sampling import render_tile_samples

    b, sb = render_tile_samples(scene, accel, scene.camera, 0, 0, W, H, RenderOptions(sampling="center"))
    np.testing.assert_array_equal(a, b)
    assert sa["rays"] == sb["rays"] and sa["tests"] == sb["tests"]


@pytest.mark.parametrize("sampling", ["center", "corners"])
def test_supersampled_pixels_are_the_mean_of_their_samples(scene, accel, sampling):
    """Against a naive loop: each sample's lattice point computed by hand,
    traced one by one, averaged in float64."""
    n = 4
    cam = scene.camera.with_size(9, 7)
    rgb, stats = render_image(scene, accel, cam, RenderOptions(sampling=sampling, samples=n))
    assert stats["rays"]["eye"] == 9 * 7 * n
    assert stats["sampling"]["samples"] == n and stats["sampling"]["traced_points"] == 9 * 7 * n
    cf = camera_frame(cam, sampling)
    ox, oy = sample_offsets(n)
    mats, pm, lights, bg = render_arrays(scene)
    want = np.zeros((7, 9, 3))
    for y in range(7):
        for x in range(9):
            li = np.array([x - 9 / 2 + ox[k] for k in range(n)])
            lj = np.array([y - 7 / 2 + oy[k] for k in range(n)])
            out = np.zeros((n, 3))
            render_points(geometry_of(scene), accel.arrays, mats, pm, lights, bg, cf.frame, li, lj,
                          np.ones(n, np.uint8), 5, 0.1, n, out, np.zeros((1, NCOUNTS), np.int64))
            want[y, x] = out.mean(axis=0)
    np.testing.assert_allclose(rgb, want, rtol=1e-6, atol=1e-6)


def test_more_samples_approach_the_many_sample_image(scene, accel):
    ref, _ = render_image(scene, accel, options=RenderOptions(sampling="corners", samples=64))
    err = [np.sqrt(np.mean((render_image(scene, accel, options=RenderOptions(sampling="corners", samples=n))[0] - ref) ** 2))
           for n in (2, 16)]
    assert err[1] < err[0]


# --- tile independence ------------------------------------------------------------


@pytest.mark.parametrize("options", [
    RenderOptions(sampling="center", samples=4),
    RenderOptions(sampling="corners", samples=3),
    adaptive(0.05, 8),
    adaptive(0.02, 4),
    adaptive(10.0, 16),
])
def test_images_and_counts_are_bit_identical_whatever_the_tile(scene, accel, options):
    whole, s_whole = render_image(scene, accel, options=options, tile=64)
    for tile in (7, 16, 13):
        img, s = render_image(scene, accel, options=options, tile=tile)
        np.testing.assert_array_equal(img, whole)
        assert s["rays"] == s_whole["rays"] and s["tests"] == s_whole["tests"]
        assert s["sampling"] == s_whole["sampling"]
    # and twice the same: deterministic
    again, _ = render_image(scene, accel, options=options, tile=64)
    np.testing.assert_array_equal(again, whole)


@pytest.mark.parametrize("options", [RenderOptions(sampling="corners", samples=3), adaptive(0.05, 8)])
def test_merge_stats_sums_the_sampling_blocks_of_tiles(scene, accel, options):
    """What a stitch does (the service merges tile stats with merge_stats):
    the ``sampling`` block survives and its counts add up to the image's."""
    _, whole = render_image(scene, accel, options=options, tile=64)
    tiles = [render_tile(scene, accel, scene.camera, *r, options)[1] for r in tile_rects(W, H, 16)]
    merged = tiles[0]
    for t in tiles[1:]:
        merged = merge_stats(merged, t)
    assert merged == whole and merged["sampling"]["mode"] == whole["sampling"]["mode"]
    for k in SAMPLING_COUNTS:
        assert merged["sampling"][k] == sum(t["sampling"][k] for t in tiles)
    assert merged["sampling"]["traced_points"] > 0 and merged["sampling"]["lattice_points"] > 0
    assert merge_stats(empty_stats(), tiles[0]) == tiles[0]
    assert "sampling" not in merge_stats(empty_stats(), empty_stats())
    other = dict(tiles[1], sampling=dict(tiles[1]["sampling"], mode="other"))
    with pytest.raises(ValueError, match="mode"):
        merge_stats(tiles[0], other)


def test_a_pixel_traced_alone_is_the_pixel_of_the_image(scene, accel):
    options = adaptive(0.03, 8)
    whole, _ = render_image(scene, accel, options=options)
    for x, y in ((0, 0), (17, 9), (44, 37), (8, 8), (23, 30)):
        px, _ = render_tile(scene, accel, None, x, y, x + 1, y + 1, options)
        np.testing.assert_array_equal(px[0, 0], whole[y, x])


# --- adaptive limits ------------------------------------------------------------------


@pytest.mark.parametrize("spacing", [1, 4, 8])
def test_threshold_zero_is_corners_sampling_exactly(scene, accel, spacing):
    c, sc = render_image(scene, accel, options=RenderOptions(sampling="corners"), tile=16)
    a, sa = render_image(scene, accel, options=adaptive(0.0, spacing), tile=16)
    np.testing.assert_array_equal(a, c)
    assert sa["rays"] == sc["rays"] and sa["tests"] == sc["tests"]
    assert sa["sampling"]["traced_points"] == (W + 1) * (H + 1) and sa["sampling"]["id_queries"] == 0


def one_plane_scene(width=40, height=24):
    """A single triangle filling the whole view, lit unevenly: colours vary,
    every eye ray hits the same primitive."""
    return Scene.from_arrays(
        tri_vertices=[[[-100, -100, 0], [100, -100, 0], [0, 100, 0]]],
        lights=[[1.0, 0.5, 2.0, 1, 1, 1]],
        camera=Camera(eye=(0, 0, 3), at=(0, 0, 0), up=(0, 1, 0), angle=40, hither=0.01, width=width, height=height),
    )


@pytest.mark.parametrize("spacing", [4, 8, 16])
def test_huge_threshold_traces_only_the_coarse_lattice(spacing):
    scene = one_plane_scene()
    accel = build_accel(scene, "regular")
    img, stats = render_image(scene, accel, options=adaptive(1e9, spacing), tile=16)
    coarse = (-(-40 // spacing) + 1) * (-(-24 // spacing) + 1)
    assert stats["sampling"]["traced_points"] == coarse
    assert stats["sampling"]["id_queries"] == coarse
    # rays.eye counts the shaded eye rays and the id queries: all rays traced
    assert stats["rays"]["eye"] == 2 * coarse == stats["rays"]["eye_hits"]
    assert stats["rays"]["shadow"] == coarse  # one light, every corner faces it
    # the plane's shading is smooth: interpolation is close but not exact
    ref, _ = render_image(scene, accel, options=RenderOptions(sampling="corners"))
    assert 0 < np.abs(img - ref).max() < 0.05


def test_different_primitives_subdivide_even_with_a_huge_threshold(scene, accel):
    """The id test alone: every pixel square whose corners see different
    source primitives (per the camera module's eye rays) is traced, so those
    pixels equal corners sampling."""
    c, _ = render_image(scene, accel, options=RenderOptions(sampling="corners"))
    a, st = render_image(scene, accel, options=adaptive(1e9, 8))
    o, d, tmin = eye_rays(scene.camera, "corners")
    _, p = intersect_prims(scene, accel, o, d, tmin)
    src = np.where(p >= 0, scene.prim_source[np.maximum(p, 0)], -1).reshape(H + 1, W + 1)
    edge = ((src[:-1, :-1] != src[:-1, 1:]) | (src[:-1, :-1] != src[1:, :-1]) | (src[:-1, :-1] != src[1:, 1:]))
    assert edge.sum() > 20
    np.testing.assert_array_equal(a[edge], c[edge])
    assert st["sampling"]["traced_points"] < (W + 1) * (H + 1)


# --- a slow, obviously written adaptive sampler ----------------------------------------


def naive_adaptive(corner_rgb, corner_src, w, h, spacing, threshold):
    """The whole image at once, recursively: corner_rgb float64 (h+1, w+1, 3)
    (every corner traced: the oracle for a traced point), corner_src int64
    (h+1, w+1).  Returns (pixels, traced points set)."""
    traced = set()
    leaves = []

    def visit(x0, y0, x1, y1):
        for p in ((x0, y0), (x1, y0), (x0, y1), (x1, y1)):
            traced.add(p)
        if x1 - x0 <= 1 and y1 - y0 <= 1:
            return
        cs = [corner_rgb[y, x] for x, y in ((x0, y0), (x1, y0), (x0, y1), (x1, y1))]
        ids = {corner_src[y, x] for x, y in ((x0, y0), (x1, y0), (x0, y1), (x1, y1))}
        diff = max(abs(a[c] - b[c]) for a in cs for b in cs for c in range(3))
        if diff < threshold and len(ids) == 1:
            leaves.append((x0, y0, x1, y1))
            return
        xm = (x0 + x1) // 2 if x1 - x0 > 1 else x1
        ym = (y0 + y1) // 2 if y1 - y0 > 1 else y1
        for a, b, c, d in ((x0, y0, xm, ym), (xm, y0, x1, ym), (x0, ym, xm, y1), (xm, ym, x1, y1)):
            if c > a and d > b:
                visit(a, b, c, d)

    for y in range(0, h, spacing):
        for x in range(0, w, spacing):
            visit(x, y, min(x + spacing, w), min(y + spacing, h))
    val = {p: corner_rgb[p[1], p[0]] for p in traced}
    best = {}  # point -> priority of the square that sets it: smaller area, later (y, x)
    for x0, y0, x1, y1 in leaves:
        prio = (-(x1 - x0) * (y1 - y0), y0, x0)
        for y in range(y0, y1 + 1):
            for x in range(x0, x1 + 1):
                if (x, y) in traced or ((x, y) in best and best[(x, y)][0] > prio):
                    continue
                fx, fy = (x - x0) / (x1 - x0), (y - y0) / (y1 - y0)
                v = ((1 - fx) * (1 - fy) * corner_rgb[y0, x0] + fx * (1 - fy) * corner_rgb[y0, x1]
                     + (1 - fx) * fy * corner_rgb[y1, x0] + fx * fy * corner_rgb[y1, x1])
                best[(x, y)] = (prio, v)
    pts = np.zeros((h + 1, w + 1, 3))
    for (x, y), v in val.items():
        pts[y, x] = v
    for (x, y), (_, v) in best.items():
        pts[y, x] = v
    pix = (pts[:-1, :-1] + pts[:-1, 1:] + pts[1:, :-1] + pts[1:, 1:]) / 4
    return pix, traced


@pytest.mark.parametrize("spacing,threshold", [(8, 0.05), (4, 0.02), (16, 0.2), (2, 0.1)])
def test_adaptive_matches_the_naive_sampler(scene, accel, spacing, threshold):
    cf = camera_frame(scene.camera, "corners")
    li = np.tile(np.arange(W + 1) - W / 2.0, H + 1)
    lj = np.repeat(np.arange(H + 1) - H / 2.0, W + 1)
    mats, pm, lights, bg = render_arrays(scene)
    corner_rgb = np.zeros((len(li), 3))
    render_points(geometry_of(scene), accel.arrays, mats, pm, lights, bg, cf.frame, li, lj,
                  np.ones(len(li), np.uint8), 5, 0.1, len(li), corner_rgb, np.zeros((1, NCOUNTS), np.int64))
    o, d, tmin = eye_rays(scene.camera, "corners")
    _, p = intersect_prims(scene, accel, o, d, tmin)
    src = np.where(p >= 0, scene.prim_source[np.maximum(p, 0)], -1)
    want, traced = naive_adaptive(corner_rgb.reshape(H + 1, W + 1, 3), src.reshape(H + 1, W + 1), W, H, spacing, threshold)
    got, stats = render_image(scene, accel, options=adaptive(threshold, spacing), tile=16)
    assert stats["sampling"]["traced_points"] == len(traced) < (W + 1) * (H + 1)
    assert stats["sampling"]["lattice_points"] == (W + 1) * (H + 1)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
    # rays actually traced: the shaded corners' eye rays plus the id queries
    assert stats["rays"]["eye"] == len(traced) + stats["sampling"]["id_queries"]


# --- options, reference and CLI ----------------------------------------------------------


def test_options_validate_and_round_trip():
    for opts in (RenderOptions(sampling="corners", samples=16), adaptive(0.1, 4), RenderOptions()):
        assert RenderOptions.from_dict(opts.to_dict()) == opts
    bad = [dict(samples=0), dict(samples=2.5), dict(samples=True), dict(sampling="adaptive", threshold=-1),
           dict(sampling="adaptive", threshold=float("nan")), dict(sampling="adaptive", spacing=0),
           dict(sampling="adaptive", samples=4), dict(sampling="center", threshold=0.5),
           dict(sampling="corners", spacing=4), dict(sampling="stratified")]
    for kw in bad:
        with pytest.raises(AdagridError):
            RenderOptions(**kw)


def test_render_image_reports_the_error_against_a_reference(scene, accel):
    from core.render.error import image_error

    ref, plain = render_image(scene, accel, options=RenderOptions(sampling="corners"))
    assert "error" not in plain
    img, stats = render_image(scene, accel, options=adaptive(0.05, 8), reference=ref)
    assert stats["error"] == image_error(img, ref)
    assert stats["error"]["max_abs"] > 0


def test_cli_adaptive_render_with_reference(tmp_path):
    from core.cli import main
    from core.scene.nff import write_nff

    src = tmp_path / "mixed.nff"
    write_nff(mixed_scene(), src)
    common = [str(src), "--accel", "regular", "--width", "20", "--height", "12", "--tile", "8", "--threads", "1"]
    ref_png, ref_stats = tmp_path / "ref.png", tmp_path / "ref.json"
    assert main(["render", *common, "-o", str(ref_png), "--sampling", "corners", "--stats", str(ref_stats)]) == 0
    out, stats = tmp_path / "a.png", tmp_path / "a.json"
    assert main(["render", *common, "-o", str(out), "--sampling", "adaptive", "--threshold", "0",
                 "--spacing", "4", "--reference", str(ref_png), "--stats", str(stats)]) == 0
    report = json.loads(stats.read_text())
    assert report["options"]["sampling"] == "adaptive" and report["options"]["spacing"] == 4
    assert report["sampling"]["traced_points"] == 21 * 13
    # threshold 0 is the corners image: against its own PNG only the 8-bit rounding remains
    assert 0 < report["error"]["max_abs"] <= 0.5 / 255 + 1e-7 and report["error"]["frac_over_1_255"] == 0.0
    assert report["rays"] == json.loads(ref_stats.read_text())["rays"]
    ss = tmp_path / "s.json"
    assert main(["render", *common, "-o", str(tmp_path / "s.png"), "--samples", "4", "--stats", str(ss)]) == 0
    assert json.loads(ss.read_text())["rays"]["eye"] == 20 * 12 * 4
    # a reference of the wrong size names the fix
    assert main(["render", *common[:3], "--width", "10", "--height", "6", "-o", str(out),
                 "--reference", str(ref_png)]) == 2
    assert main(["render", *common, "-o", str(out), "--threshold", "0.1"]) == 2
