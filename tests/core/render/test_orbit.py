"""Turntables: ``orbit_cameras`` (the circle of views), ``animation_bytes``
(APNG / GIF of the frames) and ``adagrid render --orbit``, whose frames are
exactly the single renders of the same cameras."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
from PIL import Image, ImageSequence

from core.accel.factory import build_accel
from core.cli import main
from core.errors import AdagridError
from core.render.camera import orbit_cameras
from core.render.image import animation_bytes, to_8bit
from core.render.options import RenderOptions
from core.render.tiles import render_image
from core.scene.io import load_scene_bytes
from core.scene.model import Camera
from tests.service.conftest import SCENE


def _frames(data: bytes) -> list[np.ndarray]:
    return [np.array(f.convert("RGB")) for f in ImageSequence.Iterator(Image.open(io.BytesIO(data)))]


@pytest.mark.parametrize("up", [(0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (1.0, 2.0, -0.5)])
def test_orbit_keeps_centre_radius_elevation_and_steps_evenly(up):
    base = Camera(eye=(3.0, -4.0, 2.0), at=(0.5, 0.2, 0.1), up=up, angle=40.0, width=64, height=48)
    cams = orbit_cameras(base, 12)
    axis = np.array(up) / np.linalg.norm(up)
    at = np.array(base.at)
    v0 = np.array(base.eye) - at
    r0 = np.linalg.norm(v0)
    el0 = math.asin(float(v0 @ axis) / r0)
    assert len(cams) == 12
    assert cams[0] == base  # frame 0 is the camera's own view, exactly
    flats = []
    for c in cams:
        assert c.at == base.at and c.up == base.up and (c.angle, c.width, c.height) == (40.0, 64, 48)
        v = np.array(c.eye) - at
        assert np.linalg.norm(v) == pytest.approx(r0, rel=1e-12)
        assert math.asin(float(v @ axis) / np.linalg.norm(v)) == pytest.approx(el0, abs=1e-12)
        flats.append(v - (v @ axis) * axis)
    for a, b in zip(flats, flats[1:] + flats[:1]):  # 30 degrees apart, counter-clockwise about up
        turn = math.atan2(float(np.cross(a, b) @ axis), float(a @ b))
        assert turn == pytest.approx(2 * math.pi / 12, abs=1e-9)


def test_orbit_takes_radius_elevation_and_centre_and_rejects_impossible_circles():
    base = Camera(eye=(0.0, -5.0, 0.0), at=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0))
    cams = orbit_cameras(base, 4, centre=(1.0, 1.0, 1.0), radius=2.0, elevation=30.0)
    for c in cams:
        v = np.array(c.eye) - 1.0
        assert np.linalg.norm(v) == pytest.approx(2.0) and v[2] == pytest.approx(1.0)  # 2 sin 30
        assert c.at == (1.0, 1.0, 1.0)
    top = Camera(eye=(0.0, 0.0, 5.0), at=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0))  # eye along... y-up: fine
    assert len(orbit_cameras(top, 3)) == 3
    with pytest.raises(AdagridError, match="radius"):
        orbit_cameras(base, 3, radius=0.0)
    with pytest.raises(AdagridError, match="elevation"):
        orbit_cameras(base, 3, elevation=90.0)
    with pytest.raises(AdagridError, match="frames"):
        orbit_cameras(base, 0)


def test_animation_round_trips_every_frame_exactly_as_png_and_plays_as_gif():
    rng = np.random.default_rng(7)
    frames = [rng.integers(0, 256, (20, 30, 3), dtype=np.uint8) for _ in range(5)]
    apng = animation_bytes(frames, "png", fps=10)
    got = _frames(apng)
    assert len(got) == 5 and all((a == b).all() for a, b in zip(got, frames))
    im = Image.open(io.BytesIO(apng))
    assert im.info["loop"] == 0 and im.info["duration"] == 100
    gif = Image.open(io.BytesIO(animation_bytes(frames, "gif")))
    assert gif.format == "GIF" and gif.n_frames == 5
    with pytest.raises(ValueError, match="one size"):
        animation_bytes([frames[0], frames[0][:10]], "png")
    with pytest.raises(ValueError, match="png or gif"):
        animation_bytes(frames, "jpg")


def test_cli_orbit_frames_equal_single_renders_of_the_same_cameras(tmp_path, capsys):
    path = tmp_path / "scene.nff"
    path.write_bytes(SCENE)
    out = tmp_path / "spin.png"
    assert main(["render", str(path), "--orbit", "4", "--width", "32", "--height", "24", "--accel", "regular",
                 "-o", str(out), "--frames-dir", str(tmp_path / "frames"), "--threads", "1"]) == 0
    assert "4 frames of 32x24" in capsys.readouterr().err
    scene = load_scene_bytes(SCENE, "scene.nff")
    accel = build_accel(scene, "regular")
    cams = orbit_cameras(scene.camera.with_size(32, 24), 4)
    got = _frames(out.read_bytes())
    assert len(got) == 4
    for k, cam in enumerate(cams):
        rgb, _ = render_image(scene, accel, cam, RenderOptions())
        assert (got[k] == to_8bit(rgb)).all(), k
        assert (np.array(Image.open(tmp_path / "frames" / f"frame-{k:03d}.png")) == got[k]).all()
    assert not (got[0] == got[1]).all()  # the views do differ


def test_cli_orbit_errors_are_one_line_with_exit_code_2(tmp_path, capsys):
    path = tmp_path / "scene.nff"
    path.write_bytes(SCENE)
    assert main(["render", str(path), "--orbit", "3", "-o", str(tmp_path / "a.jpg")]) == 2
    assert "NAME.png or NAME.gif" in capsys.readouterr().err
    assert main(["render", str(path), "--orbit", "3", "--elevation", "95", "-o", str(tmp_path / "a.png")]) == 2
    assert "elevation" in capsys.readouterr().err
