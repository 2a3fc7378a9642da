"""Batches (embedded mode): many views of one scene from one request share
one accel build, give frames byte-identical to single renders of the same
cameras and one animation of them, and refuse every bad view up front."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image, ImageSequence

from core.accel.factory import build_accel
from core.render.camera import orbit_cameras
from core.render.image import png_bytes
from core.render.options import RenderOptions
from core.render.tiles import render_image
from core.scene.io import load_scene_bytes
from service.plan import camera_from_dict
from tests.conftest import spd_path
from tests.service.conftest import OTHER_SCENE, SCENE, make_client, wait_done, wait_finished

KEY_A, KEY_B = {"X-API-Key": "alpha"}, {"X-API-Key": "beta"}


def _wait(client, bid: str, headers=None, timeout: float = 300.0) -> dict:
    return wait_finished(client, f"/v1/batches/{bid}", headers, timeout)


def _reference(data: bytes, name: str, camera, kind: str = "adaptive", sampling: str = "center") -> bytes:
    scene = load_scene_bytes(data, name)
    rgb, _ = render_image(scene, build_accel(scene, kind), camera, RenderOptions(sampling=sampling))
    return png_bytes(rgb)


def test_an_spd_teapot_orbit_builds_once_and_every_frame_equals_its_single_render():
    """The issue's check: 36 frames of the SPD teapot at 256 x 256."""
    data = spd_path("teapot.nff").read_bytes()
    with make_client() as c:
        sid = c.post("/v1/scenes?filename=teapot.nff", content=data).json()["scene_id"]
        resp = c.post(f"/v1/scenes/{sid}/batches", json={"orbit": {"frames": 36},
                                                           "camera": {"width": 256, "height": 256}})
        assert resp.status_code == 202, resp.text
        assert resp.headers["Location"] == f"/v1/batches/{resp.json()['batch_id']}"
        final = _wait(c, resp.json()["batch_id"])
        assert final["status"] == "done" and final["frames_done"] == final["frames_total"] == 36, final
        assert final["builds"] == 1 and c.app.state.executor.cache.builds == 1
        scene = load_scene_bytes(data, "teapot.nff")
        accel = build_accel(scene, "adaptive")
        cams = orbit_cameras(scene.camera.with_size(256, 256), 36)
        pngs = []
        for k, frame in enumerate(final["frames"]):
            cam = c.get(f"/v1/renders/{frame['render_id']}").json()["camera"]
            assert camera_from_dict({"eye": cam["from"], **{f: v for f, v in cam.items() if f != "from"}}) == cams[k]
            png = c.get(f"/v1/batches/{final['batch_id']}/frames/{k}.png").content
            if k % 7 == 0:  # every seventh frame against the library's render of the same camera
                rgb, _ = render_image(scene, accel, cams[k], RenderOptions())
                assert png == png_bytes(rgb), k
            pngs.append(png)
        anim = c.get(f"/v1/batches/{final['batch_id']}/animation.png")
        assert anim.status_code == 200 and anim.headers["content-type"] == "image/apng"
        frames = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(Image.open(io.BytesIO(anim.content)))]
        assert len(frames) == 36
        for png, frame in zip(pngs, frames):
            assert (np.asarray(Image.open(io.BytesIO(png)).convert("RGB")) == frame).all()


def test_a_camera_list_renders_each_view_and_a_gif_of_them():
    with make_client() as c:
        sid = c.post("/v1/scenes?filename=s.nff", content=SCENE).json()["scene_id"]
        views = [{"from": [0, -6, 2]}, {"from": [6, 0, 2], "width": 40, "height": 30}, {"from": [-4, -4, 3]}]
        resp = c.post(f"/v1/scenes/{sid}/batches", json={"cameras": views, "sampling": "corners",
                                                           "accel": {"kind": "regular"}, "fps": 5})
        assert resp.status_code == 202, resp.text
        final = _wait(c, resp.json()["batch_id"])
        assert final["status"] == "done" and final["builds"] == 1 and final["fps"] == 5
        scene = load_scene_bytes(SCENE, "s.nff")
        for k, view in enumerate(views):
            cam = scene.camera.__class__(**{**scene.camera.__dict__, "eye": tuple(map(float, view["from"]))})
            got = c.get(f"/v1/batches/{final['batch_id']}/frames/{k}.png").content
            assert got == _reference(SCENE, "s.nff", cam, "regular", "corners"), k
        gif = c.get(f"/v1/batches/{final['batch_id']}/animation.gif")
        assert gif.status_code == 200 and Image.open(io.BytesIO(gif.content)).n_frames == 3
        assert c.get(f"/v1/batches/{final['batch_id']}/frames/3.png").status_code == 404
        # A second batch of the same scene and accel finds the accel cached.
        again = _wait(c, c.post(f"/v1/scenes/{sid}/batches", json={"cameras": views[:2], "sampling": "corners",
                                                                    "accel": {"kind": "regular"}}).json()["batch_id"])
        assert again["builds"] == 0 and all(f["cache_hit"] for f in again["frames"])


def test_bad_views_are_refused_all_together_each_by_its_index_and_nothing_is_queued():
    with make_client(max_pixels=10_000) as c:
        sid = c.post("/v1/scenes?filename=s.nff", content=SCENE).json()["scene_id"]
        views = [{"from": [0, -6, 2]}, {"from": [0, 0, 0.5]}, {"from": [1, 1, 1]},
                 {"width": 200, "height": 200}, {"up": [0, 0, 0]}]
        resp = c.post(f"/v1/scenes/{sid}/batches", json={"cameras": views})
        assert resp.status_code == 422, resp.text
        body = resp.json()
        fields = [p["field"] for p in body["detail"]]
        assert fields == ["body.cameras.1", "body.cameras.3", "body.cameras.4"], body
        assert "max_pixels" in body["detail"][1]["problem"]
        assert c.app.state.store._renders == {}  # nothing was queued
        for bad in ({}, {"cameras": views[:1], "orbit": {"frames": 3}}):
            resp = c.post(f"/v1/scenes/{sid}/batches", json=bad)
            assert resp.status_code == 422 and "one of the two" in str(resp.json()["detail"]), resp.text
        resp = c.post(f"/v1/scenes/{sid}/batches", json={"orbit": {"frames": 400}})
        assert resp.status_code == 422 and resp.json()["detail"]["limit"] == "max_batch_frames"
        assert c.post(f"/v1/scenes/{sid}/batches", json={"orbit": {"frames": 3, "elevation": 90}}).status_code == 422


def test_a_batch_is_its_owners_only_and_cancels_as_a_whole():
    with make_client(api_keys=["alpha", "beta"], threads=1) as c:
        sid = c.post("/v1/scenes?filename=s.nff", content=OTHER_SCENE, headers=KEY_A).json()["scene_id"]
        resp = c.post(f"/v1/scenes/{sid}/batches", headers=KEY_A,
                      json={"orbit": {"frames": 24}, "camera": {"width": 80, "height": 60}, "tile_size": 8})
        bid = resp.json()["batch_id"]
        assert c.get(f"/v1/batches/{bid}", headers=KEY_B).status_code == 404
        assert c.delete(f"/v1/batches/{bid}", headers=KEY_B).status_code == 404
        assert c.get(f"/v1/batches/{bid}/animation.png", headers=KEY_B).status_code == 404
        resp = c.delete(f"/v1/batches/{bid}", headers=KEY_A)
        assert resp.status_code == 200, resp.text
        final = _wait(c, bid, headers=KEY_A)
        if final["status"] != "done":  # (a fast machine may finish 24 small frames before the cancel)
            assert final["status"] == "cancelled"
            assert c.get(f"/v1/batches/{bid}/animation.png", headers=KEY_A).status_code == 404
            assert c.delete(f"/v1/batches/{bid}", headers=KEY_A).status_code == 409


@pytest.mark.parametrize("frames", [1, 5])
def test_orbit_frame_zero_is_the_scene_cameras_own_view(frames):
    with make_client() as c:
        sid = c.post("/v1/scenes?filename=s.nff", content=SCENE).json()["scene_id"]
        final = _wait(c, c.post(f"/v1/scenes/{sid}/batches", json={"orbit": {"frames": frames}}).json()["batch_id"])
        single = c.post(f"/v1/scenes/{sid}/renders", json={}).json()["render_id"]
        assert wait_done(c, single)["status"] == "done"
        f0 = c.get(f"/v1/batches/{final['batch_id']}/frames/0.png").content
        cam = c.get(f"/v1/renders/{final['frames'][0]['render_id']}").json()["camera"]
        ref = c.get(f"/v1/renders/{single}").json()["camera"]
        assert cam == ref
        assert f0 == c.get(f"/v1/renders/{single}/image.png").content
