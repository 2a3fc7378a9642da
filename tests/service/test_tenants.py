"""Tenants share built accels but learn nothing of each other's use of
the cache (issue 16, item 5), on the embedded executor: ``cache_hit`` is true
only for an owner that has had the accel before; to an owner new to it
its first render reports the build it would have paid for."""

from __future__ import annotations

import threading
from types import SimpleNamespace

from service.cache import AccelCache
from service.store import render_public
from tests.service.conftest import OTHER_SCENE, SCENE, make_client, render, upload, wait_done

K1, K2 = {"X-API-Key": "key-1"}, {"X-API-Key": "key-2"}
BODY = {"accel": {"kind": "regular"}, "tile_size": 16}






def test_a_second_tenant_is_told_of_its_own_first_build_not_of_the_first_tenants():
    with make_client(api_keys=["key-1", "key-2"]) as c:
        cache = c.app.state.executor.cache
        sid = upload(c, SCENE, K1)
        first = render(c, sid, BODY, K1)
        assert first["cache_hit"] is False and first["timings"]["build_s"] > 0
        assert cache.builds == 1

        assert upload(c, SCENE, K2) == sid  # the same bytes: the same upload id, shared accel
        k2_first = render(c, sid, BODY, K2)
        # Served from k1's build (no second build), but told as k2's own build.
        assert cache.builds == 1
        assert k2_first["cache_hit"] is False
        assert k2_first["timings"]["build_s"] == first["timings"]["build_s"]
        k2_second = render(c, sid, BODY, K2)
        assert k2_second["cache_hit"] is True and k2_second["timings"]["build_s"] == 0

        # k1 is unaffected: its first render still reads as the build, its next as a hit.
        again = c.get(f"/v1/renders/{first['render_id']}", headers=K1).json()
        assert again["cache_hit"] is False and again["timings"]["build_s"] == first["timings"]["build_s"]
        k1_second = render(c, sid, BODY, K1)
        assert k1_second["cache_hit"] is True and k1_second["timings"]["build_s"] == 0
        assert cache.builds == 1


def test_concurrent_first_renders_look_the_same_whoever_built_the_accel():
    """Three renders at once of an accel new to the tenant: one build and
    two hits, whether the tenant builds it or another tenant already had."""
    def three_at_once(c, sid, headers) -> list[dict]:
        ids, barrier = [], threading.Barrier(3)

        def post():
            barrier.wait()
            ids.append(c.post(f"/v1/scenes/{sid}/renders", json=BODY, headers=headers).json()["render_id"])

        threads = [threading.Thread(target=post) for _ in range(3)]
        [t.start() for t in threads]
        [t.join() for t in threads]
        return sorted((wait_done(c, rid, headers=headers) for rid in ids), key=lambda b: b["cache_hit"])

    with make_client(api_keys=["key-1", "key-2"]) as c:
        sid = upload(c, OTHER_SCENE, K1)
        alone = three_at_once(c, sid, K1)  # k1 builds it
        assert upload(c, OTHER_SCENE, K2) == sid
        after = three_at_once(c, sid, K2)  # k2 finds it built
        assert c.app.state.executor.cache.builds == 1
        for bodies in (alone, after):
            assert [b["cache_hit"] for b in bodies] == [False, True, True], bodies
            assert bodies[0]["timings"]["build_s"] > 0 and [b["timings"]["build_s"] for b in bodies[1:]] == [0, 0]
        assert after[0]["timings"]["build_s"] == alone[0]["timings"]["build_s"]


def test_the_cache_records_owners_per_entry_and_forgets_them_with_it():
    cache = AccelCache(max_bytes=150)
    s, built, _ = cache.get_or_build("a", lambda *_: SimpleNamespace(nbytes=100), owner="k1")
    assert built and cache.own("a", "k1") == (False, cache.own("a", "k2")[1])  # the builder had it
    seconds = cache.own("a", "k2")[1]
    assert cache.own("a", "k3") == (True, seconds) and cache.own("a", "k3") == (False, seconds)
    cache.put("b", SimpleNamespace(nbytes=100), 2.5, "k2")  # over budget: "a" goes, and its owners
    assert cache.get("a") is None and cache.own("b", "k2") == (False, 2.5) and cache.own("b", "k1") == (True, 2.5)
    cache.put("a", SimpleNamespace(nbytes=100), 1.0, "k2")  # built again: only its builder has had it
    assert cache.own("a", "k1") == (True, 1.0) and cache.own("a", "k2") == (False, 1.0)


def test_render_public_is_the_one_place_the_facts_are_combined():
    state = {"scene_id": "s", "status": "done", "tiles_total": 1, "width": 8, "height": 8, "tile_size": 8,
             "accel": {}, "created": 0.0, "finished": 1.0,
             "camera": {"eye": [0, 0, 1], "at": [0, 0, 0], "up": [0, 1, 0], "angle": 40, "hither": 0.01,
                        "width": 8, "height": 8}}
    view = lambda **facts: (lambda p: (p.cache_hit, p.timings.build_s))(render_public("r", dict(state, **facts)))  # noqa: E731
    assert view() == (None, 0.0)  # not known yet
    assert view(cache_hit=False, build_s=2.0, owner_new=True, accel_build_s=2.0) == (False, 2.0)
    assert view(cache_hit=True, build_s=0.0) == (True, 0.0)
    assert view(cache_hit=True, build_s=0.0, owner_new=True, accel_build_s=3.5) == (False, 3.5)
