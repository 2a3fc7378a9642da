"""Error metrics against numpy hand computations, reference loading, the
error-vs-time sweep on a small scene, the target summary, and the exact
accels against brute force."""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image

from core.accel.factory import build_accel
from core.bench.error import adaptive_target, error_curve, exactness
from core.errors import AdagridError
from core.render.error import image_error, load_reference
from core.render.image import to_png
from core.scene.model import Camera
from tests.core.shared import mixed_scene


def test_metrics_match_hand_computation():
    rng = np.random.default_rng(7)
    ref = rng.uniform(-0.2, 1.2, (9, 11, 3))  # outside [0, 1]: clamped first
    img = ref + rng.normal(0, 0.01, ref.shape)
    a, b = np.clip(img, 0, 1), np.clip(ref, 0, 1)
    mse = np.mean((a - b) ** 2)
    e = image_error(img.astype(np.float32), ref)
    assert e["rmse"] == pytest.approx(math.sqrt(mse), rel=1e-6)
    assert e["max_abs"] == pytest.approx(np.max(np.abs(a - b)), rel=1e-5)
    assert e["psnr_db"] == pytest.approx(-10 * math.log10(mse), rel=1e-6)
    over = np.any(np.abs(a - b) > 1 / 255, axis=2)
    assert e["frac_over_1_255"] == pytest.approx(over.mean(), abs=1 / over.size)


def test_frac_over_counts_pixels_not_channels():
    ref = np.zeros((4, 5, 3))
    img = ref.copy()
    img[0, 0, 2] = 2 / 255  # one channel of one pixel
    img[1, 1, :] = 2 / 255  # all channels of another
    img[2, 2, 0] = 0.5 / 255  # below the bar
    e = image_error(img, ref)
    assert e["frac_over_1_255"] == 2 / 20
    assert e["max_abs"] == pytest.approx(2 / 255)


def test_identical_images_and_bad_shapes():
    a = np.full((3, 4, 3), 0.3)
    e = image_error(a, a.copy())
    assert e == {"rmse": 0.0, "max_abs": 0.0, "psnr_db": math.inf, "frac_over_1_255": 0.0}
    # clamped: values beyond 1 all read as 1
    assert image_error(np.full((2, 2, 3), 3.0), np.ones((2, 2, 3)))["max_abs"] == 0.0
    with pytest.raises(AdagridError, match="same size"):
        image_error(np.zeros((3, 4, 3)), np.zeros((4, 3, 3)))
    with pytest.raises(AdagridError, match=r"\(H, W, 3\)"):
        image_error(np.zeros((3, 4)), np.zeros((3, 4)))


def test_load_reference_png_and_npy(tmp_path):
    rng = np.random.default_rng(1)
    img = rng.uniform(0, 1, (5, 6, 3))
    to_png(img, tmp_path / "r.png")
    got = load_reference(tmp_path / "r.png")
    np.testing.assert_array_equal(got, np.asarray(Image.open(tmp_path / "r.png"), dtype=np.float64) / 255)
    assert np.max(np.abs(got - img)) <= 0.5 / 255 + 1e-12
    np.save(tmp_path / "r.npy", img)
    np.testing.assert_array_equal(load_reference(tmp_path / "r.npy"), img)
    for bad in ("missing.png", "r.txt"):
        (tmp_path / "r.txt").write_text("x")
        with pytest.raises(AdagridError, match=r"\.png or \.npy"):
            load_reference(tmp_path / bad)


@pytest.fixture(scope="module")
def small():
    cam = Camera(eye=(0.3, -6.0, 2.0), at=(0.0, 0.0, -0.3), up=(0, 0, 1), angle=45.0, hither=0.01, width=24, height=20)
    scene = mixed_scene(cam)
    return scene, build_accel(scene, "regular")


def test_error_curve_points(small):
    scene, accel = small
    seen = []
    curve = error_curve(scene, accel, None, samples=(1, 4), thresholds=(0.0, 0.05), spacings=(4,),
                        reference_samples=16, repeats=1, report=seen.append)
    pts = curve["points"]
    assert seen == pts and [p["method"] for p in pts] == ["samples", "samples", "adaptive", "adaptive"]
    assert (curve["width"], curve["height"], curve["kind"]) == (24, 20, "regular")
    for p in pts:
        assert p["seconds_min"] <= p["seconds"] <= p["seconds_max"]
        assert set(p["error"]) == {"spp", "corners"}
    one, four, t0, t5 = pts
    # one sample per pixel on the corners lattice is the corners reference itself
    assert one["error"]["corners"]["max_abs"] == 0.0 and one["eye_rays"] == 25 * 21
    assert four["eye_rays"] == 24 * 20 * 4
    assert four["error"]["spp"]["rmse"] < one["error"]["spp"]["rmse"]
    # adaptive with threshold 0 traces every corner: the corners image
    assert t0["error"]["corners"]["max_abs"] == 0.0 and t0["traced_points"] == 25 * 21
    assert t5["traced_points"] < 25 * 21 and t5["error"]["corners"]["max_abs"] > 0
    assert t5["eye_rays"] == t5["traced_points"] + t5["id_queries"]
    assert curve["references"]["corners"]["rays"] == one["rays"]
    with pytest.raises(AdagridError, match="unknown method"):
        error_curve(scene, accel, None, methods=("jitter",))


def test_adaptive_target_picks_the_fewest_rays_above_the_bar():
    def pt(method, eye, rays, psnr):
        return {"method": method, "eye_rays": eye, "rays": rays, "label": f"{method}{eye}",
                "error": {"corners": {"psnr_db": psnr}}}

    curve = {"width": 10, "height": 10, "references": {"corners": {"rays": 300}},
             "points": [pt("adaptive", 60, 150, 45.0), pt("adaptive", 40, 100, 41.0),
                        pt("adaptive", 20, 50, 39.0), pt("samples", 10, 10, 99.0)]}
    t = adaptive_target(curve)
    assert t["best"]["eye_rays"] == 40 and t["ratio_eye"] == 100 / 40 and t["ratio_total"] == 3.0 and t["met"]
    assert adaptive_target(curve, psnr_db=50)["best"] is None


def test_exact_accels_equal_brute_force(small):
    scene, _ = small
    out = exactness(scene, ("regular", "adaptive", "bvh"), size=12, full_size=True)
    assert [r["kind"] for r in out["rows"]] == ["regular", "adaptive", "bvh"]
    for row in out["rows"]:
        assert row["max_abs_vs_brute"] == 0.0 and row["identical"] and row["same_rays"]
        assert row["max_abs_vs_regular_full"] == 0.0
