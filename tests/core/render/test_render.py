"""The Whitted renderer: shading against hand computation and against a slow
recursive reference, ray-count rules, independence of accel, tiling and
threads, options, stats, PNG output and the ``adagrid render`` command."""

from __future__ import annotations

import importlib.util
import io
import json
import math

import numpy as np
import pytest
from PIL import Image

from core.accel.query import intersect_prims
from core.accel.factory import BUILDERS, build_accel
from core.errors import AdagridError
from core.render.camera import eye_rays
from core.render.image import png_bytes, to_8bit, to_png
from core.render.options import RenderOptions
from core.render.stats import empty_stats, merge_stats
from core.render.tiles import render_image, render_tile
from core.scene.model import Camera, Scene
from tests.core.shared import mixed_scene

@pytest.fixture(scope="module")
def scene():
    return mixed_scene()


@pytest.fixture(scope="module")
def regular(scene):
    return build_accel(scene, "regular")


# --- a slow, obviously written reference ---------------------------------------


def _normals(scene, p, point, d):
    nt, ns = scene.n_triangles, scene.n_spheres
    if p < nt:
        v = scene.tri_vertices[p]
        ng = np.cross(v[1] - v[0], v[2] - v[0])
        ng /= np.linalg.norm(ng)
        if not scene.tri_smooth[p]:
            return ng, ng.copy()
        a = np.array([v[1] - v[0], v[2] - v[0]]).T
        b1, b2 = np.linalg.lstsq(a, point - v[0], rcond=None)[0]
        b1, b2 = min(max(b1, 0), 1), min(max(b2, 0), 1)
        if b1 + b2 > 1:
            b1, b2 = b1 / (b1 + b2), b2 / (b1 + b2)
        n = (1 - b1 - b2) * scene.tri_normals[p, 0] + b1 * scene.tri_normals[p, 1] + b2 * scene.tri_normals[p, 2]
        return ng, n / np.linalg.norm(n)
    if p < nt + ns:
        n = point - scene.spheres[p - nt, :3]
        n /= np.linalg.norm(n)
        return n, n.copy()
    c = scene.cones[p - nt - ns]
    w = c[4:7] - c[0:3]
    length = np.linalg.norm(w)
    w /= length
    q = point - c[0:3]
    radial = q - (q @ w) * w
    radial /= np.linalg.norm(radial)
    n = radial - (c[7] - c[3]) / length * w
    n /= np.linalg.norm(n)
    return n, n.copy()


def reference_render(scene, accel, camera, options):
    """Per-lattice-point colours and ray counts by plain recursion, one ray at
    a time through the public intersect_prims facade."""
    from core.render._kernels import offset_coord

    off = offset_coord.py_func
    counts = dict.fromkeys(("eye", "eye_hits", "shadow", "shadow_blocked", "reflected",
                            "reflected_hits", "refracted", "refracted_hits"), 0)
    lights = scene.lights
    intensity = math.sqrt(len(lights)) / (2 * len(lights)) if len(lights) else 0.0

    def moved(point, n, direction):
        side = 1.0 if n @ direction >= 0 else -1.0
        return np.array([off(point[k], side * n[k]) for k in range(3)])

    def trace(o, d, depth, kind, tmin):
        counts[kind] += 1
        t, p = intersect_prims(scene, accel, o[None], d[None], tmin)
        if p[0] < 0:
            return scene.background.copy()
        counts[kind + "_hits"] += 1
        t, p = float(t[0]), int(p[0])
        point = o + t * d
        ng, ns = _normals(scene, p, point, d)
        m = scene.materials[scene.prim_material[p]]
        col = m[:3]
        kd, ks, shine, tr, ior = (float(x) for x in m[3:8])
        entering = ng @ d < 0
        if not entering:
            ng, ns = -ng, -ns
        if tr <= 0 and ns @ d > 0:
            ns = -ns
        out = options.ambient * kd * col
        for light in (lights if entering or tr > 0 else []):
            to_light = light[:3] - point
            dist = np.linalg.norm(to_light)
            L = to_light / dist
            if ns @ L <= 0:
                continue
            counts["shadow"] += 1
            t_s, _ = intersect_prims(scene, accel, moved(point, ng, L)[None], L[None], 0.0, dist)
            if np.isfinite(t_s[0]):
                counts["shadow_blocked"] += 1
                continue
            r = 2 * (ns @ L) * ns - L
            spec = ks * max(0.0, r @ -d) ** shine if ks > 0 and r @ -d > 0 else 0.0
            out = out + intensity * light[3:6] * (kd * col * (ns @ L) + spec)
        if depth < options.max_depth:
            mirror = d - 2 * (d @ ns) * ns
            mirror /= np.linalg.norm(mirror)
            # SPD rules 8 and 9: reflective or transmitting -> a reflection ray;
            # transmitting -> also a refraction ray, unless totally reflected.
            weight = ks
            if tr > 0:
                eta = 1 / ior if entering else ior
                cosi = -(d @ ns)
                k = 1 - eta * eta * (1 - cosi * cosi)
                if k < 0:
                    weight = ks + tr
                else:
                    q = eta * d + (eta * cosi - math.sqrt(k)) * ns
                    q /= np.linalg.norm(q)
                    out = out + tr * trace(moved(point, ng, q), q, depth + 1, "refracted", 0.0)
            if ks > 0 or tr > 0:
                out = out + weight * trace(moved(point, ng, mirror), mirror, depth + 1, "reflected", 0.0)
        return out

    o, d, tmin = eye_rays(camera, options.sampling)
    rgb = np.array([trace(o[k], d[k], 1, "eye", tmin[k]) for k in range(len(o))])
    return rgb, counts


# --- shading ---------------------------------------------------------------


def one_sphere(material, lights, blocker=False, background=(0.2, 0.4, 0.6)):
    spheres = [[0.0, 0.0, 0.0, 1.0]] + ([[1.5, 0.0, 3.0, 0.3]] if blocker else [])
    return Scene.from_arrays(
        spheres=spheres, prim_material=[0] * len(spheres), materials=[material],
        lights=lights, background=background,
        camera=Camera(eye=(0, 0, 5), at=(0, 0, 0), up=(0, 1, 0), angle=30, hither=0.01, width=1, height=1),
    )


def test_single_sphere_single_light_pixel_by_hand():
    # Centre ray hits (0, 0, 1), normal (0, 0, 1); light along (0.6, 0, 0.8).
    colour, kd, ks, shine, ambient = np.array([1.0, 0.5, 0.25]), 0.6, 0.3, 2.0, 0.1
    scene = one_sphere([*colour, kd, ks, shine, 0, 1], [[3.0, 0.0, 5.0, 1.0, 1.0, 1.0]])
    rgb, st = render_image(scene, build_accel(scene, "brute"), options=RenderOptions(ambient=ambient))
    n_dot_l = 0.8
    r_dot_v = 0.8  # R = 2 (N.L) N - L = (-0.6, 0, 0.8), V = (0, 0, 1)
    intensity = 0.5  # sqrt(1) / (2 * 1)
    bg = np.array([0.2, 0.4, 0.6])  # the mirror ray goes straight back up and misses
    expect = ambient * kd * colour + intensity * (kd * colour * n_dot_l + ks * r_dot_v ** shine) + ks * bg
    np.testing.assert_allclose(rgb[0, 0], expect, rtol=1e-6)
    assert st["rays"] == {"eye": 1, "eye_hits": 1, "shadow": 1, "shadow_blocked": 0, "reflected": 1,
                          "reflected_hits": 0, "refracted": 0, "refracted_hits": 0, "total": 3}


def test_blocked_light_leaves_ambient_and_reflection():
    colour, kd, ks = np.array([1.0, 0.5, 0.25]), 0.6, 0.3
    scene = one_sphere([*colour, kd, ks, 2.0, 0, 1], [[3.0, 0.0, 5.0, 1.0, 1.0, 1.0]], blocker=True)
    rgb, st = render_image(scene, build_accel(scene, "brute"), options=RenderOptions(ambient=0.1))
    np.testing.assert_allclose(rgb[0, 0], 0.1 * kd * colour + ks * np.array([0.2, 0.4, 0.6]), rtol=1e-6)
    assert st["rays"]["shadow"] == 1 and st["rays"]["shadow_blocked"] == 1


def test_no_shadow_ray_towards_a_light_behind_the_surface():
    scene = one_sphere([1, 1, 1, 0.6, 0, 1, 0, 1], [[0.0, 0.0, -5.0, 1.0, 1.0, 1.0], [0.0, 0.0, 5.0, 1.0, 1.0, 1.0]])
    rgb, st = render_image(scene, build_accel(scene, "brute"), options=RenderOptions(ambient=0.0))
    assert st["rays"]["shadow"] == 1  # only the light in front
    np.testing.assert_allclose(rgb[0, 0], math.sqrt(2) / 4 * 0.6, rtol=1e-6)


def test_back_face_of_an_opaque_surface_gets_ambient_only():
    # A triangle facing +z seen from below, the light below too: the viewer
    # sees its back, which casts no shadow ray; the same triangle turned over
    # (front face seen) is lit.
    cam = Camera(eye=(0.2, 0.1, -3), at=(0.2, 0.1, 0), up=(0, 1, 0), angle=20, hither=0.01, width=1, height=1)
    tri = np.array([[[-2, -2, 0], [2, -2, 0], [0, 2, 0]]], float)
    lights = [[1.0, 0.0, -4.0, 1, 1, 1]]
    for verts, lit in ((tri, False), (tri[:, ::-1], True)):
        s = Scene.from_arrays(tri_vertices=verts, materials=[[1, 1, 1, 0.7, 0, 1, 0, 1]], lights=lights, camera=cam)
        rgb, st = render_image(s, build_accel(s, "brute"), options=RenderOptions(ambient=0.1))
        assert st["rays"]["shadow"] == int(lit)
        assert (rgb[0, 0, 0] > 0.1 * 0.7 + 1e-3) == lit


def test_refraction_straight_through_a_glass_sphere():
    # The centre ray enters and leaves along the axis; no lights, no Ks.  SPD
    # rules 8 and 9: every hit on the glass also spawns a reflection ray (of
    # weight Ks = 0), so the tree is: eye -> front; reflected R2 (misses) and
    # refracted T2 -> back; there R3 bounces inside (-> front, -> back, -> front
    # at depth 5: 3 hits) and every inside hit refracts out and misses (T3, T4,
    # T5).  Only the weight-0.9 path eye -> T2 -> T3 carries colour.
    scene = one_sphere([1, 1, 1, 0.0, 0.0, 1, 0.9, 1.5], np.zeros((0, 6)))
    rgb, st = render_image(scene, build_accel(scene, "brute"), options=RenderOptions(ambient=0.0))
    r = st["rays"]
    assert (r["refracted"], r["refracted_hits"], r["reflected"], r["reflected_hits"], r["shadow"]) == (4, 1, 4, 3, 0)
    np.testing.assert_allclose(rgb[0, 0], 0.81 * np.array([0.2, 0.4, 0.6]), rtol=1e-6)


def test_total_internal_reflection_becomes_a_reflected_ray():
    # From inside a sphere of index 1.5, grazing at sin 0.9 > 1/1.5: total
    # internal reflection at every bounce, down to max depth 5.
    scene = Scene.from_arrays(
        spheres=[[0, 0, 0, 1.0]], materials=[[1, 1, 1, 0.0, 0.0, 1, 1.0, 1.5]], background=(1, 1, 1),
        camera=Camera(eye=(0.9, 0, 0), at=(0.9, 1, 0), up=(0, 0, 1), angle=10, hither=0.0, width=1, height=1),
    )
    _, st = render_image(scene, build_accel(scene, "brute"), options=RenderOptions(max_depth=5))
    r = st["rays"]
    assert (r["eye_hits"], r["refracted"], r["reflected"], r["reflected_hits"]) == (1, 0, 4, 4)


def test_matches_the_slow_recursive_reference(scene, regular):
    camera = scene.camera.with_size(9, 7)
    for options in (RenderOptions(), RenderOptions(sampling="corners", max_depth=3, ambient=0.2)):
        rgb_ref, counts_ref = reference_render(scene, regular, camera, options)
        rgb, st = render_image(scene, regular, camera, options)
        counts = {k: v for k, v in st["rays"].items() if k != "total"}
        assert counts == counts_ref
        if options.sampling == "corners":
            rgb_ref = rgb_ref.reshape(8, 10, 3)
            rgb_ref = (rgb_ref[:-1, :-1] + rgb_ref[:-1, 1:] + rgb_ref[1:, :-1] + rgb_ref[1:, 1:]) / 4
        np.testing.assert_allclose(rgb, rgb_ref.reshape(rgb.shape), rtol=1e-5, atol=1e-6)
        assert counts["reflected"] > 0 and counts["refracted"] > 0 and counts["shadow_blocked"] > 0


def test_eye_rays_of_the_kernel_are_the_camera_module_rays(scene, regular):
    """The kernel builds its eye rays itself; they must be eye_rays()'s: the
    same hit count, and background exactly where those rays miss."""
    camera = scene.camera.with_size(31, 17)
    no_light = mixed_scene(camera, lights=())
    accel = build_accel(no_light, "regular")
    for sampling in ("center", "corners"):
        o, d, tmin = eye_rays(camera, sampling)
        _, p = intersect_prims(no_light, accel, o, d, tmin)
        rgb, st = render_tile(no_light, accel, camera, 0, 0, 31, 17,
                              RenderOptions(sampling=sampling, max_depth=1, ambient=0.0))
        assert st["rays"]["eye"] == len(p) and st["rays"]["eye_hits"] == int((p >= 0).sum())
        assert 0 < st["rays"]["eye_hits"] < len(p)
        if sampling == "center":
            miss = np.all(rgb == no_light.background.astype(np.float32), axis=2)
            np.testing.assert_array_equal(miss.ravel(), p < 0)


# --- ray-count rules --------------------------------------------------------


def test_leave_out_what_the_scene_does_not_need():
    base = mixed_scene()
    dull = base.materials.copy()
    dull[:, 4] = 0.0  # no Ks: no reflectors
    dull[:, 6] = 0.0  # no T: no transmitters
    cases = {
        "no lights": (mixed_scene(lights=()), ("shadow", "shadow_blocked")),
        "no reflectors or transmitters": (
            Scene.from_arrays(**{**_fields(base), "materials": dull}), ("reflected", "refracted")),
    }
    for label, (s, zero) in cases.items():
        _, st = render_image(s, build_accel(s, "regular"))
        for key in zero:
            assert st["rays"][key] == 0, label
        assert st["rays"]["eye_hits"] > 0
    _, st = render_image(base, build_accel(base, "regular"), options=RenderOptions(max_depth=1))
    assert st["rays"]["reflected"] == st["rays"]["refracted"] == 0 and st["rays"]["shadow"] > 0


def _fields(s: Scene) -> dict:
    return dict(tri_vertices=s.tri_vertices, tri_normals=s.tri_normals, tri_smooth=s.tri_smooth,
                spheres=s.spheres, cones=s.cones, prim_material=s.prim_material, materials=s.materials,
                lights=s.lights, background=s.background, camera=s.camera)


def _kinds():
    """brute and regular, plus every other registered kind whose module exists."""
    kinds = ["brute", "regular"]
    for kind, target in BUILDERS.items():
        if kind not in kinds and importlib.util.find_spec(target.split(":")[0]) is not None:
            kinds.append(kind)
    return kinds


def test_counts_and_pixels_do_not_depend_on_the_accel(scene):
    options = RenderOptions(sampling="corners")
    ref_rgb, ref = render_image(scene, build_accel(scene, "brute"), options=options)
    assert ref["tests"]["traversal_steps"] == 0
    for kind in _kinds()[1:]:
        rgb, st = render_image(scene, build_accel(scene, kind), options=options)
        assert st["rays"] == ref["rays"], kind
        np.testing.assert_array_equal(rgb, ref_rgb, err_msg=kind)
        assert st["tests"]["intersections"] < ref["tests"]["intersections"], kind


@pytest.mark.parametrize("sampling", ["center", "corners"])
def test_image_and_stats_are_bit_identical_whatever_the_tile(scene, regular, sampling):
    camera = scene.camera.with_size(37, 29)
    options = RenderOptions(sampling=sampling)
    whole, st = render_image(scene, regular, camera, options, tile=64)
    for tile in (5, 16):
        rgb, st_t = render_image(scene, regular, camera, options, tile=tile)
        np.testing.assert_array_equal(rgb, whole, err_msg=f"tile {tile}")
        assert st_t == st, f"tile {tile}"
    # One-pixel tiles (every corner shared by four tiles) on a smaller image.
    small = camera.with_size(7, 5)
    whole_small, st_small = render_image(scene, regular, small, options, tile=8)
    rgb, st_t = render_image(scene, regular, small, options, tile=1)
    np.testing.assert_array_equal(rgb, whole_small)
    assert st_t == st_small
    # A tile alone equals its region of the whole image.
    rgb, _ = render_tile(scene, regular, camera, 5, 3, 21, 12, options)
    np.testing.assert_array_equal(rgb, whole[3:12, 5:21])
    assert rgb.dtype == np.float32 and rgb.shape == (9, 16, 3)


@pytest.mark.parametrize("options", [RenderOptions(sampling="corners"), RenderOptions(sampling="corners", samples=4),
                                     RenderOptions(sampling="adaptive", spacing=4)])
def test_threads_do_not_change_the_result(scene, regular, options):
    """Whole renders on 1 and 2 threads: bands of rows in parallel regions,
    and sampled renders' tiles on parallel Python threads (small tiles, so
    there are many)."""
    one, st1 = render_image(scene, regular, options=options, threads=1, tile=8)
    two, st2 = render_image(scene, regular, options=options, threads=2, tile=8)
    np.testing.assert_array_equal(one, two)
    assert st1 == st2


@pytest.mark.parametrize("sampling", ["center", "corners"])
def test_bands_of_rows_equal_stitched_tiles_on_any_thread_count(scene, regular, sampling, monkeypatch):
    """render_image traces bands of whole rows (several parallel regions when
    BAND_POINTS is small); that image and its stats equal the tiles of
    render_tile stitched and merged, each tile traced on one thread (the
    serial worker) or two (the parallel kernel)."""
    import core.render.tiles as tiles
    from core.render.stats import empty_stats, merge_stats
    from core.render.tiles import num_threads, tile_rects

    camera = scene.camera.with_size(37, 29)
    options = RenderOptions(sampling=sampling)
    monkeypatch.setattr(tiles, "BAND_POINTS", 200)  # bands of 5 rows
    banded, st_banded = render_image(scene, regular, camera, options)
    for threads in (1, 2):
        stitched, st = np.zeros_like(banded), empty_stats()
        with num_threads(threads):
            for x0, y0, x1, y1 in tile_rects(37, 29, 8):
                rgb, s = render_tile(scene, regular, camera, x0, y0, x1, y1, options)
                stitched[y0:y1, x0:x1] = rgb
                st = merge_stats(st, s)
        np.testing.assert_array_equal(stitched, banded, err_msg=f"{threads} thread(s)")
        assert st == st_banded, f"{threads} thread(s)"


def test_render_tile_rejects_bad_rectangles_and_foreign_accels(scene, regular):
    for rect in ((0, 0, 0, 5), (3, 0, 2, 5), (0, 0, 24, 5), (-1, 0, 4, 4)):
        with pytest.raises(AdagridError, match="tile"):
            render_tile(scene, regular, None, *rect)
    other = mixed_scene(lights=())
    with pytest.raises(AdagridError, match="^render: the accel was built for another scene"):
        render_tile(other, regular, None, 0, 0, 4, 4)
    with pytest.raises(AdagridError, match=r"^render: pass the Accel .* not its \.arrays"):
        render_tile(scene, regular.arrays, None, 0, 0, 4, 4)


def test_scene_without_camera_gets_a_framing_one():
    s = Scene.from_arrays(spheres=[[10, 20, 30, 2.0]], lights=[[10, 0, 40, 1, 1, 1]])
    rgb, st = render_image(s, build_accel(s, "brute"), None, tile=512)
    assert rgb.shape == (512, 512, 3)
    assert 0 < st["rays"]["eye_hits"] < st["rays"]["eye"]


# --- options and stats ------------------------------------------------------


def test_options_round_trip_and_reject_unknown_keys():
    o = RenderOptions(sampling="corners", max_depth=3, ambient=0.25)
    assert RenderOptions.from_dict(json.loads(json.dumps(o.to_dict()))) == o
    assert RenderOptions.from_dict({}) == RenderOptions()
    with pytest.raises(AdagridError, match="unknown render option.*'depth'.*max_depth"):
        RenderOptions.from_dict({"depth": 3})
    for bad in ({"sampling": "random"}, {"max_depth": 0}, {"max_depth": 2.5}, {"ambient": -1}, {"ambient": float("nan")}):
        with pytest.raises(AdagridError, match=next(iter(bad))):
            RenderOptions.from_dict(bad)


def test_merge_stats_sums_counts_and_recomputes_averages(scene, regular):
    camera = scene.camera
    _, a = render_tile(scene, regular, camera, 0, 0, 23, 10)
    _, b = render_tile(scene, regular, camera, 0, 10, 23, 19)
    _, whole = render_tile(scene, regular, camera, 0, 0, 23, 19)
    m = merge_stats(a, b)
    assert m == whole
    assert merge_stats(empty_stats(), a) == a
    total = m["rays"]["total"]
    assert total == sum(m["rays"][k] for k in ("eye", "shadow", "reflected", "refracted"))
    assert m["per_ray"]["N_IT"] == pytest.approx(m["tests"]["intersections"] / total)
    assert m["per_ray"]["N_TS"] == pytest.approx(m["tests"]["traversal_steps"] / total)
    assert m["tests"]["intersections"] == sum(m["tests"][k] for k in ("triangle", "sphere", "cone"))


# --- image output and the CLI -----------------------------------------------


def test_png_is_clamped_8bit_without_gamma(tmp_path):
    rgb = np.array([[[-0.5, 0.0, 0.5], [1.0, 2.0, 0.25]]], np.float32)
    want = np.array([[[0, 0, 128], [255, 255, 64]]], np.uint8)
    np.testing.assert_array_equal(to_8bit(rgb), want)
    np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(png_bytes(rgb)))), want)
    path = to_png(rgb, tmp_path / "x.png")
    np.testing.assert_array_equal(np.asarray(Image.open(path)), want)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_to_8bit_equals_numpy_clip_and_rint(dtype):
    """The quantising kernel against the obvious numpy formula: NaN and -inf
    to 0, +inf to 1, clamp, times 255, round half to even (every k + 1/2
    level is in the image), on a strided view too."""
    rng = np.random.default_rng(7)
    rgb = rng.uniform(-0.5, 1.5, (9, 40, 3))
    rgb.flat[:256] = (np.arange(256) + 0.5) / 255.0
    rgb.flat[256:262] = [np.nan, np.inf, -np.inf, -0.0, 1.0, 0.0]
    rgb = rgb.astype(dtype)
    for img in (rgb, rgb[:, ::3]):
        a = np.nan_to_num(np.array(img, np.float64), nan=0.0, posinf=1.0, neginf=0.0)
        want = np.rint(np.clip(a, 0.0, 1.0) * 255.0).astype(np.uint8)
        np.testing.assert_array_equal(to_8bit(img), want)


def test_cli_render_writes_png_and_stats(tmp_path):
    from core.cli import main
    from core.scene.nff import write_nff

    src = tmp_path / "mixed.nff"
    write_nff(mixed_scene(), src)
    out, stats = tmp_path / "out.png", tmp_path / "stats.json"
    code = main(["render", str(src), "-o", str(out), "--accel", "regular", "--sampling", "corners",
                 "--width", "20", "--height", "12", "--tile", "8", "--stats", str(stats), "--threads", "1"])
    assert code == 0
    assert Image.open(out).size == (20, 12)
    report = json.loads(stats.read_text())
    assert report["rays"]["eye"] == 21 * 13
    assert set(report["tests"]) >= {"intersections", "traversal_steps", "empty_steps"}
    assert set(report["timing"]) >= {"load_s", "build_s", "trace_s", "total_s", "compile_s"}
    assert report["accel"]["kind"] == "regular" and report["accel"]["voxels"] >= 1
    assert report["accel"]["memory_bytes"] > 0 and report["threads"] == 1


def test_cli_render_errors_name_the_fix(tmp_path, capsys):
    from core.cli import main

    assert main(["render", str(tmp_path / "missing.nff"), "-o", str(tmp_path / "o.png"), "--accel", "regular"]) == 2
    assert "no such file" in capsys.readouterr().err


def test_bench_rows_report_throughput_and_compile_apart():
    from core.bench.primary import machine, run_bench

    rows = run_bench(("tetra",), ("brute", "regular"), quick=True, report=lambda row: None)
    assert [(r["kind"], r["measure"]) for r in rows] == [
        ("brute", "primary"), ("brute", "render"), ("regular", "primary"), ("regular", "render")]
    for r in rows:
        assert r["seconds"] > 0 and r["mrays_s"] == pytest.approx(r["rays"] / r["seconds"] / 1e6)
        assert r["mrays_s_per_thread"] == pytest.approx(r["mrays_s"] / r["threads"])
    brute_primary = rows[0]
    assert brute_primary["rays"] <= 4096 and brute_primary["note"]
    assert machine()["cpu"]


def test_offset_coord_moves_by_2_20_ulps_of_the_larger_term():
    """offset_coord's libm-free ulp equals the frexp/ldexp definition, at
    powers of two and their neighbours too, and for hit points carrying a
    large |o| + |t d|."""
    from core.render._kernels import OFFSET_ABS, OFFSET_ORIGIN, SUM_SCALE, offset_coord

    def want(p, n, terms):
        scale = max(abs(p), terms * SUM_SCALE)
        if scale < OFFSET_ORIGIN:
            return p + OFFSET_ABS * n
        return p + n * math.ldexp(2.0**20, math.frexp(scale)[1] - 53)

    rng = np.random.default_rng(7)
    pows = 2.0 ** np.arange(-6, 1020, dtype=np.float64)
    ps = np.concatenate([pows, np.nextafter(pows, 0.0), np.nextafter(pows, np.inf),
                         rng.uniform(-1e3, 1e3, 2000), 10.0 ** rng.uniform(-3, 300, 2000), [1.7e308, -1.7e308]])
    for i, p in enumerate(ps):
        n = (-1.0) ** i * rng.uniform(0.0, 1.0)
        terms = 0.0 if i % 3 else abs(p) * 2.0 ** rng.integers(0, 40)
        assert offset_coord(p, n, terms) == want(p, n, terms), (p, n, terms)


def test_png_writer_any_banding_gives_png_bytes_and_decodes_to_to_8bit():
    """PngWriter's bands (the embedded executor's rows of tiles) give the
    same file as png_bytes in one band, and it decodes to to_8bit."""
    import io

    from PIL import Image

    from core.render.image import PngWriter, png_bytes, to_8bit

    rng = np.random.default_rng(5)
    img = (rng.random((53, 31, 3)) * 1.4 - 0.2).astype(np.float32)  # values outside [0, 1] too
    whole = png_bytes(img)
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(whole)).convert("RGB")), to_8bit(img))
    for band in (1, 7, 53):
        w = PngWriter(31, 53)
        for y in range(0, 53, band):
            w.add(img[y:y + band])
        assert w.data() == whole
    w = PngWriter(31, 53)
    w.add(img[:10])
    with pytest.raises(ValueError):
        w.data()  # rows missing
    with pytest.raises(ValueError):
        w.add(img[:50])  # more rows than the image has
