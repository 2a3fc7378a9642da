"""Camera geometry: the eye-ray lattice, the field-of-view convention, the
orthogonalised up vector, hither, and the errors for unusable cameras."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.errors import AdagridError
from core.render.camera import camera_frame, eye_rays, lattice
from core.scene.model import Camera


def _angle(a, b) -> float:
    a = np.asarray(a) / np.linalg.norm(a)
    b = np.asarray(b) / np.linalg.norm(b)
    return math.degrees(math.acos(min(1.0, max(-1.0, float(a @ b)))))


def _unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


CAM = Camera(eye=(1.0, -4.0, 2.0), at=(0.5, 0.5, 0.0), up=(0.0, 0.0, 1.0), angle=50.0, hither=0.3, width=9, height=7)


@pytest.mark.parametrize("sampling", ["center", "corners"])
def test_central_ray_is_the_view_direction(sampling):
    # Odd sizes put a pixel centre (center) on the screen centre; even sizes a corner.
    w, h = (9, 7) if sampling == "center" else (8, 6)
    cam = Camera(**{**CAM.__dict__, "width": w, "height": h})
    o, d, _ = eye_rays(cam, sampling)
    nx = w if sampling == "center" else w + 1
    mid = (h // 2) * nx + (w // 2)
    fwd = _unit(np.subtract(cam.at, cam.eye))
    np.testing.assert_allclose(d[mid], fwd, atol=1e-15)
    np.testing.assert_allclose(o, np.broadcast_to(cam.eye, o.shape))
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-15)


@pytest.mark.parametrize("sampling,w,h", [("center", 9, 9), ("corners", 8, 8), ("center", 15, 9), ("corners", 16, 10)])
def test_outermost_traced_rays_span_the_angle(sampling, w, h):
    """The first and last traced column (and, on the narrower side, row) of
    rays through the screen centre make exactly +-angle/2 with the view."""
    cam = Camera(**{**CAM.__dict__, "width": w, "height": h})
    _, d, _ = eye_rays(cam, sampling)
    nx = w if sampling == "center" else w + 1
    ny = h if sampling == "center" else h + 1
    d = d.reshape(ny, nx, 3)
    fwd = _unit(np.subtract(cam.at, cam.eye))
    narrow_axis_rays = (d[0, nx // 2], d[-1, nx // 2]) if h <= w else (d[ny // 2, 0], d[ny // 2, -1])
    for ray in narrow_axis_rays:
        assert _angle(ray, fwd) == pytest.approx(cam.angle / 2, abs=1e-9)
    assert _angle(*narrow_axis_rays) == pytest.approx(cam.angle, abs=1e-9)
    if w != h:
        # Square pixels: the wider side sees more than angle.
        wide = (d[ny // 2, 0], d[ny // 2, -1]) if h <= w else (d[0, nx // 2], d[-1, nx // 2])
        n_narrow, n_wide = (ny, nx) if h <= w else (nx, ny)
        expect = 2 * math.degrees(math.atan(math.tan(math.radians(cam.angle / 2)) * (n_wide - 1) / (n_narrow - 1)))
        assert _angle(*wide) == pytest.approx(expect, abs=1e-9)


def test_corner_lattice_step_is_one_more_point_than_centres():
    # SPD: the 513 corner rays of a 512-pixel image span the angle.
    cam = Camera(**{**CAM.__dict__, "width": 512, "height": 512, "angle": 45.0})
    t = math.tan(math.radians(22.5))
    assert camera_frame(cam, "corners").step == pytest.approx(2 * t / 512, rel=1e-15)
    assert camera_frame(cam, "center").step == pytest.approx(2 * t / 511, rel=1e-15)


def test_image_orientation_row0_top_column0_left():
    cam = Camera(eye=(0, 0, 5), at=(0, 0, 0), up=(0, 1, 0), angle=60, hither=0.0, width=4, height=4)
    _, d, _ = eye_rays(cam, "center")
    d = d.reshape(4, 4, 3)
    assert d[0, 1, 1] > 0 and d[-1, 1, 1] < 0  # top row looks towards +up
    assert d[1, 0, 0] < 0 and d[1, -1, 0] > 0  # column 0 towards -right, right = forward x up = +x


def test_up_need_not_be_perpendicular():
    fwd = _unit(np.subtract(CAM.at, CAM.eye))
    # Tilt up towards the view direction; its perpendicular part is unchanged.
    tilted = Camera(**{**CAM.__dict__, "up": tuple(np.array(CAM.up) * 3.0 + 2.5 * fwd)})
    for sampling in ("center", "corners"):
        _, d0, _ = eye_rays(CAM, sampling)
        _, d1, _ = eye_rays(tilted, sampling)
        np.testing.assert_allclose(d1, d0, atol=1e-14)
    f = camera_frame(tilted).frame
    basis = np.stack([f[3:6], f[6:9], f[9:12]])
    np.testing.assert_allclose(basis @ basis.T, np.eye(3), atol=1e-14)


def test_hither_is_a_plane_along_the_view_direction():
    o, d, tmin = eye_rays(CAM, "corners")
    fwd = _unit(np.subtract(CAM.at, CAM.eye))
    depth = ((o + tmin[:, None] * d) - np.asarray(CAM.eye)) @ fwd
    np.testing.assert_allclose(depth, CAM.hither, rtol=1e-14)


def test_lattice_points_do_not_depend_on_the_tile():
    full_i, full_j, nx, ny = lattice(10, 6, 0, 0, 10, 6, "corners")
    ti, tj, tnx, tny = lattice(10, 6, 3, 2, 7, 6, "corners")
    assert (nx, ny, tnx, tny) == (11, 7, 5, 5)
    np.testing.assert_array_equal(full_i.reshape(ny, nx)[2:7, 3:8].ravel(), ti)
    np.testing.assert_array_equal(full_j.reshape(ny, nx)[2:7, 3:8].ravel(), tj)


@pytest.mark.parametrize("change,word", [
    ({"up": (0.0, 0.0, 0.0)}, "up"),
    ({"at": CAM.eye}, "from"),
    ({"up": tuple(np.subtract(CAM.at, CAM.eye))}, "parallel"),
    ({"angle": 0.0}, "angle"),
    ({"angle": 180.0}, "angle"),
    ({"width": 0}, "resolution"),
    ({"hither": -1.0}, "hither"),
])
def test_unusable_cameras_are_rejected_with_the_fix(change, word):
    with pytest.raises(AdagridError, match=word):
        camera_frame(Camera(**{**CAM.__dict__, **change}))
