"""The HTTP API on the embedded executor (no Redis): uploads, renders,
errors, limits and API keys."""

from __future__ import annotations

import io
import threading
import time

import numpy as np
import pytest
from PIL import Image

from core.accel.factory import build_accel
from core.render.image import png_bytes
from core.render.options import RenderOptions
from core.render.tiles import render_image
from core.scene.io import load_scene_bytes
from service.scenes import upload_id
from tests.service.conftest import OTHER_SCENE, SCENE, make_client, wait_done

KIND = "regular"


def upload(client, data=SCENE, filename="scene.nff", headers=None):
    return client.post(f"/v1/scenes?filename={filename}", content=data, headers=headers)


def reference_png(data: bytes, camera=None, sampling="center", kind=KIND) -> tuple[bytes, dict]:
    """What `adagrid render` makes of the same scene, view and options: core's
    render_image with its default 64-pixel tiles."""
    scene = load_scene_bytes(data, "scene.nff")
    rgb, stats = render_image(scene, build_accel(scene, kind), camera or scene.camera,
                              RenderOptions(sampling=sampling))
    return png_bytes(rgb), stats


def assert_error(resp, status: int, error: str) -> dict:
    assert resp.status_code == status, resp.text
    body = resp.json()
    assert set(body) == {"error", "detail"} and body["error"] == error, body
    return body


# -- scenes ----------------------------------------------------------------------
def test_upload_returns_hash_counts_and_camera_and_is_idempotent(client):
    scene = load_scene_bytes(SCENE, "scene.nff")
    first = upload(client)
    assert first.status_code == 201, first.text
    body = first.json()
    assert body["content_hash"] == scene.content_hash()
    assert body["scene_id"] == upload_id(scene) != body["content_hash"]
    assert (body["n_prims"], body["n_spheres"], body["n_triangles"]) == (scene.n_prims, 2, scene.n_triangles)
    assert body["sources"] == scene.source_counts()
    assert body["camera"]["from"] == [0, -6, 2] and (body["camera"]["width"], body["camera"]["height"]) == (40, 30)
    np.testing.assert_allclose(body["bounds"], scene.bounds())

    # The same scene again, as a multipart file this time: same id, 200, stored once.
    again = client.post("/v1/scenes", files={"file": ("again.nff", SCENE)})
    assert again.status_code == 200 and again.json()["scene_id"] == body["scene_id"]
    assert client.get(f"/v1/scenes/{body['scene_id']}").json() == body
    assert len(client.app.state.store._scenes) == 1


def test_malformed_scene_is_422_naming_the_line(client):
    bad = SCENE.replace(b"s 1.2 0.5 0.5 0.5", b"s 1.2 0.5 oops 0.5")
    line = bad.splitlines().index(b"s 1.2 0.5 oops 0.5") + 1
    body = assert_error(upload(client, bad, "bad.nff"), 422, "scene_error")
    assert body["detail"]["line"] == line
    assert f"bad.nff:{line}" in body["detail"]["message"]


@pytest.mark.parametrize("line", [b"s 1e308 1e308 1e308 1", b"l 1e308 1e308 1", b"s 0 0 0 1e308"])
def test_unrepresentable_magnitudes_are_422_naming_the_line_not_500(client, line):
    """Numbers whose products overflow float64 (core.scene.model.MAX_COORD)
    are refused at upload, with their line, before anything is stored."""
    bad = SCENE + line + b"\n"
    body = assert_error(upload(client, bad, "big.nff"), 422, "scene_error")
    assert body["detail"]["line"] == len(bad.splitlines()) and "beyond" in body["detail"]["message"]
    assert client.app.state.store._scenes == {}


@pytest.mark.parametrize("method,url,kw,status,allow", [
    ("get", "/nope", {}, 404, None),
    ("put", "/v1/renders/abc", {}, 405, "DELETE, GET"),
    ("post", "/v1/health", {}, 405, "GET"),
    ("delete", "/v1/scenes", {}, 405, "POST"),
    ("post", "/v1/scenes", {"content": b"x", "headers": {"content-type": "multipart/form-data"}}, 400, None),
    ("post", "/v1/scenes", {"content": b"garbage", "headers": {"content-type": "multipart/form-data; boundary=b"}},
     400, None),
])
def test_router_and_parser_errors_are_json_too(client, method, url, kw, status, allow):
    """Unmatched routes, wrong methods (Allow naming every method of the path)
    and unreadable multipart bodies answer {"error", "detail"} like the rest."""
    resp = getattr(client, method)(url, **kw)
    body = assert_error(resp, status, {400: "bad_request", 404: "not_found", 405: "method_not_allowed"}[status])
    assert resp.headers.get("allow") == allow
    if status == 400:
        assert "form field 'file'" in body["detail"]


def test_a_scene_is_deleted_per_key_and_expires_after_its_ttl():
    a, b = {"X-API-Key": "key-a"}, {"X-API-Key": "key-b"}
    with make_client(api_keys=["key-a", "key-b"]) as c:
        sid = upload(c, headers=a).json()["scene_id"]
        assert upload(c, headers=b).status_code == 201
        assert_error(c.delete("/v1/scenes/nope", headers=a), 404, "not_found")
        assert c.delete(f"/v1/scenes/{sid}", headers=a).status_code == 204
        assert_error(c.get(f"/v1/scenes/{sid}", headers=a), 404, "not_found")
        assert_error(c.post(f"/v1/scenes/{sid}/renders", json={}, headers=a), 404, "not_found")
        assert c.get(f"/v1/scenes/{sid}", headers=b).status_code == 200  # b's upload stays
        assert c.delete(f"/v1/scenes/{sid}", headers=b).status_code == 204
        assert c.app.state.store._scenes == {}  # the bytes went with the last owner
    with make_client(scene_ttl_s=1) as c:
        store = c.app.state.store
        sid = upload(c).json()["scene_id"]
        entry = store._scenes[sid]
        entry["expires"] -= 2  # as if 2 s had passed: no sleeping in tests
        entry["until"] = {k: v - 2 for k, v in entry["until"].items()}
        assert_error(c.get(f"/v1/scenes/{sid}"), 404, "not_found")
        assert store._scenes == {}


def test_each_keys_upload_expires_by_its_own_use_not_another_keys():
    """Two keys upload one scene; only the first keeps using it.  The
    second's upload expires on its own schedule (nothing a key reads depends
    on another key's activity), while the bytes stay for the first."""
    a, b = {"X-API-Key": "key-a"}, {"X-API-Key": "key-b"}
    with make_client(api_keys=["key-a", "key-b"], scene_ttl_s=100) as c:
        store = c.app.state.store
        sid = upload(c, headers=a).json()["scene_id"]
        assert upload(c, headers=b).status_code == 201
        owner_b = next(o for o in store._scenes[sid]["until"] if o != next(iter(store._scenes[sid]["until"])))
        store._scenes[sid]["until"][owner_b] -= 200  # b's 100 s have passed; a used it since
        assert c.post(f"/v1/scenes/{sid}/renders", json={}, headers=a).status_code == 202
        assert_error(c.get(f"/v1/scenes/{sid}", headers=b), 404, "not_found")
        assert_error(c.post(f"/v1/scenes/{sid}/renders", json={}, headers=b), 404, "not_found")
        assert c.get(f"/v1/scenes/{sid}", headers=a).status_code == 200
        assert upload(c, headers=b).status_code == 201  # new to b again
        assert c.delete(f"/v1/scenes/{sid}", headers=a).status_code == 204
        assert c.get(f"/v1/scenes/{sid}", headers=b).status_code == 200


def test_embedded_renders_are_freed_result_ttl_after_they_finish():
    with make_client(result_ttl_s=60) as c:
        sid = upload(c).json()["scene_id"]
        first = c.post(f"/v1/scenes/{sid}/renders", json={"accel": {"kind": KIND}}).json()["render_id"]
        assert wait_done(c, first)["status"] == "done"
        c.app.state.store._renders[first]["state"]["finished"] -= 61  # as if a minute had passed
        second = c.post(f"/v1/scenes/{sid}/renders", json={"accel": {"kind": KIND}}).json()["render_id"]
        assert_error(c.get(f"/v1/renders/{first}"), 404, "not_found")
        assert wait_done(c, second)["status"] == "done" and list(c.app.state.store._renders) == [second]


def test_an_upload_flood_gets_429_and_never_holds_health(monkeypatch):
    """With every upload slot parsing, another upload is refused at once (429,
    Retry-After) and health still answers: parsing has a pool of its own."""
    import service.scenes as scenes_mod

    started, release = threading.Event(), threading.Event()
    real = scenes_mod.load_scene

    def slow(*args, **kwargs):
        started.set()
        assert release.wait(60)
        return real(*args, **kwargs)

    monkeypatch.setattr(scenes_mod, "load_scene", slow)
    with make_client(max_parallel_uploads=1) as c:
        first = {}
        t = threading.Thread(target=lambda: first.setdefault("resp", upload(c)))
        t.start()
        try:
            assert started.wait(30)
            resp = upload(c, OTHER_SCENE)
            body = assert_error(resp, 429, "too_many_requests")
            assert resp.headers["retry-after"] == "1" and "ADAGRID_MAX_PARALLEL_UPLOADS" in body["detail"]
            assert c.get("/v1/health").status_code == 200 and not release.is_set()  # answered meanwhile
        finally:
            release.set()
            t.join(60)
        assert first["resp"].status_code == 201
        assert upload(c, OTHER_SCENE).status_code == 201  # the slot is free again


def test_unknown_scene_and_render_are_404_json(client):
    assert_error(client.get("/v1/scenes/nope"), 404, "not_found")
    assert_error(client.get("/v1/renders/nope"), 404, "not_found")
    assert_error(client.post("/v1/scenes/nope/renders", json={}), 404, "not_found")


# -- renders ---------------------------------------------------------------------
def test_render_is_bit_identical_to_the_cli_and_second_view_hits_the_cache(client):
    sid = upload(client).json()["scene_id"]
    resp = client.post(f"/v1/scenes/{sid}/renders", json={"accel": {"kind": KIND}, "tile_size": 16})
    assert resp.status_code == 202, resp.text
    rid = resp.json()["render_id"]
    assert resp.headers["location"] == f"/v1/renders/{rid}"
    body = wait_done(client, rid)
    assert body["status"] == "done", body
    assert (body["tiles_done"], body["tiles_total"]) == (6, 6)  # 40 x 30 in 16-pixel tiles
    assert body["cache_hit"] is False and body["timings"]["build_s"] > 0

    png, stats = reference_png(SCENE)
    image = client.get(f"/v1/renders/{rid}/image.png")
    assert image.status_code == 200 and image.headers["content-type"] == "image/png"
    assert image.content == png  # other tile size than the CLI's 64, same bytes
    assert body["stats"]["rays"] == stats["rays"] and body["stats"]["tests"] == stats["tests"]

    # A second view of the same scene reuses the accel.
    view = {"from": [3, -5, 3], "width": 24, "height": 20}
    second = client.post(f"/v1/scenes/{sid}/renders", json={"camera": view, "accel": {"kind": KIND},
                                                             "sampling": "corners"}).json()
    body2 = wait_done(client, second["render_id"])
    assert body2["status"] == "done" and body2["cache_hit"] is True and body2["timings"]["build_s"] == 0
    assert client.app.state.executor.cache.builds == 1
    cam = load_scene_bytes(SCENE, "s.nff").camera
    from dataclasses import replace

    want, _ = reference_png(SCENE, replace(cam, eye=(3, -5, 3), width=24, height=20), "corners")
    assert client.get(f"/v1/renders/{second['render_id']}/image.png").content == want


def test_schema_offers_every_sampling_mode_of_render_options(client):
    from typing import get_args

    from core.render.options import SAMPLING_MODES
    from service.plan import SAMPLING_FIELDS
    from service.schemas import RenderCreate, SamplingMode

    assert set(get_args(SamplingMode)) == set(SAMPLING_MODES)
    assert set(SAMPLING_FIELDS) <= set(RenderCreate.model_fields) & set(RenderOptions.__dataclass_fields__)
    props = client.get("/openapi.json").json()["components"]["schemas"]["RenderCreate"]["properties"]
    assert set(props["sampling"]["anyOf"][0]["enum"]) == set(SAMPLING_MODES)
    for name in ("samples", "threshold", "spacing"):
        assert props[name]["description"], name


@pytest.mark.parametrize("body, options", [
    ({"sampling": "adaptive", "threshold": 0.05, "spacing": 4},
     RenderOptions(sampling="adaptive", threshold=0.05, spacing=4)),
    ({"options": {"sampling": "adaptive", "threshold": 0.0, "spacing": 8}},
     RenderOptions(sampling="adaptive", threshold=0.0, spacing=8)),
    ({"sampling": "adaptive"}, RenderOptions(sampling="adaptive")),
    ({"sampling": "corners", "samples": 4}, RenderOptions(sampling="corners", samples=4)),
])
def test_sampled_renders_through_the_api_equal_the_cli_bit_for_bit(client, tmp_path, body, options):
    """Image bytes and every statistic, the summed ``sampling`` block included,
    equal `adagrid render` of the same options (64-pixel tiles; the API's 16)."""
    import json

    from core.cli import main

    sid = upload(client).json()["scene_id"]
    rid = client.post(f"/v1/scenes/{sid}/renders", json={**body, "accel": {"kind": KIND}, "tile_size": 16}).json()
    done = wait_done(client, rid["render_id"])
    assert done["status"] == "done", done
    src, png, stats = tmp_path / "scene.nff", tmp_path / "cli.png", tmp_path / "cli.json"
    src.write_bytes(SCENE)
    flags = ["--sampling", options.sampling]
    if options.samples != 1:
        flags += ["--samples", str(options.samples)]
    if options.sampling == "adaptive":
        flags += ["--threshold", repr(options.threshold), "--spacing", str(options.spacing)]
    assert main(["render", str(src), "--accel", KIND, "-o", str(png), "--stats", str(stats), *flags]) == 0
    cli = json.loads(stats.read_text())
    assert client.get(f"/v1/renders/{rid['render_id']}/image.png").content == png.read_bytes()
    for block in ("rays", "tests", "per_ray", "sampling"):
        assert done["stats"][block] == cli[block], block
    assert done["stats"]["sampling"]["mode"] == ("adaptive" if options.sampling == "adaptive" else "samples")


def test_concurrent_renders_of_a_new_scene_build_once(client):
    sid = upload(client, OTHER_SCENE).json()["scene_id"]
    ids = []
    barrier = threading.Barrier(3)

    def post():
        barrier.wait()
        ids.append(client.post(f"/v1/scenes/{sid}/renders", json={"accel": {"kind": KIND}}).json()["render_id"])

    threads = [threading.Thread(target=post) for _ in range(3)]
    [t.start() for t in threads]
    [t.join() for t in threads]
    bodies = [wait_done(client, rid) for rid in ids]
    assert all(b["status"] == "done" for b in bodies)
    assert client.app.state.executor.cache.builds == 1
    assert sorted(b["cache_hit"] for b in bodies) == [False, True, True]


def test_the_same_geometry_with_another_camera_is_its_own_upload_sharing_one_accel(client):
    """An upload's camera is what it gets back and what its renders use by
    default; the accel (view-independent) is built once for both."""
    other_view = SCENE.replace(b"from 0 -6 2", b"from 5 -4 3")
    assert other_view != SCENE
    first, second = upload(client).json(), upload(client, other_view).json()
    assert upload(client, other_view).status_code == 200  # idempotent per upload
    assert first["scene_id"] != second["scene_id"] and first["content_hash"] == second["content_hash"]
    assert second["camera"]["from"] == [5, -4, 3] and first["camera"]["from"] == [0, -6, 2]
    assert client.get(f"/v1/scenes/{first['scene_id']}").json()["camera"]["from"] == [0, -6, 2]
    done = []
    for data, sid in ((SCENE, first["scene_id"]), (other_view, second["scene_id"])):
        rid = client.post(f"/v1/scenes/{sid}/renders", json={"accel": {"kind": KIND}}).json()["render_id"]
        done.append(wait_done(client, rid))
        png = client.get(f"/v1/renders/{rid}/image.png").content
        assert png == reference_png(data)[0]  # rendered from this upload's own camera
    assert [d["camera"]["from"] for d in done] == [[0, -6, 2], [5, -4, 3]]
    assert [d["cache_hit"] for d in done] == [False, True]
    assert client.app.state.executor.cache.builds == 1


def test_grouped_and_ungrouped_files_of_one_geometry_get_their_own_accels(client):
    """The adaptive build reads the OBJ groups: the groups are part of the
    accel's key, and the two builds differ."""
    plain = b"".join(b"v %d 0 0\nv %d 1 0\nv %d 0 1\n" % (i, i, i) for i in range(8))
    faces = b"".join(b"f %d %d %d\n" % (3 * i + 1, 3 * i + 2, 3 * i + 3) for i in range(8))
    grouped = plain + b"g left\n" + faces[: faces.index(b"f 13")] + b"g right\n" + faces[faces.index(b"f 13"):]
    a = upload(client, plain + faces, "m.obj").json()
    b = upload(client, grouped, "m.obj").json()
    assert a["content_hash"] != b["content_hash"] and a["scene_id"] != b["scene_id"]
    for sid in (a["scene_id"], b["scene_id"]):
        rid = client.post(f"/v1/scenes/{sid}/renders", json={"accel": {"kind": "adaptive"}}).json()["render_id"]
        assert wait_done(client, rid)["cache_hit"] is False
    assert client.app.state.executor.cache.builds == 2


def test_cancel_and_partial_image(client):
    sid = upload(client).json()["scene_id"]
    rid = client.post(f"/v1/scenes/{sid}/renders", json={"accel": {"kind": KIND}, "tile_size": 8,
                                                          "camera": {"width": 400, "height": 300}}).json()["render_id"]
    resp = client.delete(f"/v1/renders/{rid}")
    if resp.status_code == 409:  # it finished first: nothing to cancel, and that is what it said
        assert resp.json()["error"] == "conflict"
        return
    assert resp.status_code == 200 and resp.json()["status"] == "cancelled"
    assert wait_done(client, rid)["status"] == "cancelled"
    assert_error(client.get(f"/v1/renders/{rid}/image.png"), 404, "not_found")
    partial = client.get(f"/v1/renders/{rid}/image.png?partial=1")
    assert partial.status_code == 200
    assert Image.open(io.BytesIO(partial.content)).size == (400, 300)
    assert_error(client.delete(f"/v1/renders/{rid}"), 409, "conflict")


def test_closing_the_app_mid_render_lets_its_render_thread_end():
    """Shutting down with tiles still queued: the render thread must not wait
    forever on tiles that will never run (it would block interpreter exit)."""
    with make_client() as c:
        sid = upload(c).json()["scene_id"]
        c.post(f"/v1/scenes/{sid}/renders", json={"accel": {"kind": KIND}, "tile_size": 8,
                                                  "camera": {"width": 400, "height": 300}})
        executor = c.app.state.executor
        deadline = time.monotonic() + 30
        while not executor.store.render_state(None, next(iter(executor.store._renders)))["tiles_done"]:
            assert time.monotonic() < deadline  # tiles have been queued and are running
            time.sleep(0.005)
    for thread in list(executor._renders._threads):
        thread.join(timeout=30)
        assert not thread.is_alive()


@pytest.mark.parametrize("body, needle", [
    ({"accel": {"kind": "octree"}}, "octree"),
    ({"accel": {"kind": KIND, "params": {"bogus": 1}}}, "bogus"),
    ({"sampling": "jittered"}, "sampling"),
    ({"sampling": "adaptive", "samples": 4}, "adaptive"),
    ({"sampling": "center", "threshold": 0.1}, "threshold"),
    ({"spacing": 4}, "spacing"),
    ({"spacing": 0}, "spacing"),
    ({"threshold": -1}, "threshold"),
    ({"sampling": "center", "options": {"sampling": "corners"}}, "twice"),
    ({"options": {"max_depth": 0}}, "max_depth"),
    ({"camera": {"from": [0, 0, 0.5]}}, "zero length"),  # eye at the look-at point
    # build parameters: checked when the render is asked for (core.accel.factory.resolve_params)
    ({"accel": {"kind": "adaptive", "params": {"f": -1}}}, "f=-1"),
    ({"accel": {"kind": "adaptive", "params": {"m": 0}}}, "m=0"),
    ({"accel": {"kind": "adaptive", "params": {"max_cells": 0}}}, "max_cells"),
    ({"accel": {"kind": "adaptive", "params": {"big_item": 2}}}, "big_item"),
    ({"accel": {"kind": "adaptive", "params": {"merge_by_density": "yes"}}}, "merge_by_density"),
    ({"accel": {"kind": "bvh", "params": {"leaf_size": 0}}}, "leaf_size"),
    ({"accel": {"kind": "bvh", "params": {"bins": 1_000_000_000}}}, "bins"),
    ({"accel": {"kind": "regular", "params": {"resolution": "octal"}}}, "resolution"),
])
def test_bad_render_requests_are_422_saying_what_to_change(client, body, needle):
    sid = upload(client).json()["scene_id"]
    resp = assert_error(client.post(f"/v1/scenes/{sid}/renders", json=body), 422, "invalid_request")
    assert needle in str(resp["detail"])


def test_schema_violations_are_422_json(client):
    sid = upload(client).json()["scene_id"]
    body = assert_error(client.post(f"/v1/scenes/{sid}/renders", json={"tile_size": 2}), 422, "invalid_request")
    assert body["detail"][0]["field"].endswith("tile_size")
    assert_error(client.post(f"/v1/scenes/{sid}/renders", json={"colour": 1}), 422, "invalid_request")


# -- limits ------------------------------------------------------------------------
def test_limits_are_enforced_before_work_and_named():
    with make_client(max_upload_bytes=len(SCENE) - 1) as c:
        body = assert_error(upload(c), 413, "payload_too_large")
        assert "max_upload_bytes" in body["detail"]
    with make_client(max_prims=2) as c:
        body = assert_error(upload(c), 422, "limit_exceeded")
        assert body["detail"]["limit"] == "max_prims" and body["detail"]["setting"] == "ADAGRID_MAX_PRIMS"
    with make_client(max_pixels=1200, max_tiles=4) as c:
        sid = upload(c).json()["scene_id"]
        big = assert_error(c.post(f"/v1/scenes/{sid}/renders", json={"camera": {"width": 100, "height": 13}}),
                           422, "limit_exceeded")
        assert big["detail"]["limit"] == "max_pixels"
        many = assert_error(c.post(f"/v1/scenes/{sid}/renders", json={"tile_size": 8}), 422, "limit_exceeded")
        assert many["detail"]["limit"] == "max_tiles" and "tile_size" in many["detail"]["message"]
        assert c.app.state.store._renders == {}  # nothing was queued
    with make_client(max_polygon_vertices=4) as c:
        body = assert_error(upload(c, b"p 5\n0 0 0\n2 0 0\n2 2 0\n1 0.5 0\n0 2 0\n"), 422, "limit_exceeded")
        assert body["detail"]["limit"] == "max_polygon_vertices"
        assert body["detail"]["setting"] == "ADAGRID_MAX_POLYGON_VERTICES"


# -- API keys ------------------------------------------------------------------------
def test_api_keys_isolate_owners():
    a, b = {"X-API-Key": "key-a"}, {"X-API-Key": "key-b"}
    with make_client(api_keys=["key-a", "key-b"]) as c:
        assert c.get("/v1/health").status_code == 200
        assert_error(upload(c), 401, "unauthorized")
        assert_error(upload(c, headers={"X-API-Key": "wrong"}), 401, "unauthorized")
        sid = upload(c, headers=a).json()["scene_id"]
        rid = c.post(f"/v1/scenes/{sid}/renders", json={"accel": {"kind": KIND}}, headers=a).json()["render_id"]
        assert_error(c.get(f"/v1/scenes/{sid}", headers=b), 404, "not_found")
        assert_error(c.post(f"/v1/scenes/{sid}/renders", json={}, headers=b), 404, "not_found")
        assert_error(c.get(f"/v1/renders/{rid}", headers=b), 404, "not_found")
        assert_error(c.get(f"/v1/renders/{rid}/image.png?partial=1", headers=b), 404, "not_found")
        assert_error(c.delete(f"/v1/renders/{rid}", headers=b), 404, "not_found")
        assert wait_done(c, rid, headers=a)["status"] == "done"
        # b uploading the same scene makes it b's too (201: new to b), without a
        # second copy; b sees the file name it gave, not a's.
        assert upload(c, headers=b, filename="mine.nff").status_code == 201
        assert c.get(f"/v1/scenes/{sid}", headers=b).json()["filename"] == "mine.nff"
        assert c.get(f"/v1/scenes/{sid}", headers=a).json()["filename"] == "scene.nff"
        assert len(c.app.state.store._scenes) == 1


# -- health, docs, internal errors -------------------------------------------------------
def test_health_docs_and_no_traceback(client, monkeypatch):
    health = client.get("/v1/health").json()
    assert health["status"] == "ok" and health["mode"] == "embedded"
    assert client.get("/docs").status_code == 200
    assert "/v1/scenes/{scene_id}/renders" in client.get("/openapi.json").json()["paths"]

    def boom(*args, **kwargs):
        raise RuntimeError("secret internals")

    monkeypatch.setattr(client.app.state.store, "scene_meta", boom)
    resp = client.get("/v1/scenes/x")
    body = assert_error(resp, 500, "internal_error")
    assert "secret internals" not in resp.text and "Traceback" not in resp.text
