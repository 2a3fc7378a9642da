"""GET /metrics on the embedded executor: Prometheus text that
prometheus_client's parser reads, every name documented, and counters that
move by exactly what a render did (tiles, rays, builds, cache hits, terminal
statuses), scraped before and after.  tests/worker/test_metrics_redis.py
checks the same names in Redis mode."""

from __future__ import annotations

import threading

import pytest
from prometheus_client.parser import text_string_to_metric_families

from core.errors import AdagridError
from service.metrics import BUILD_BUCKETS, TILE_BUCKETS
from tests.service.conftest import OTHER_SCENE, SCENE, make_client, render
from tests.worker.conftest import wait_for

#: Every family GET /metrics must serve, by its name in the text format.
NAMES = {"adagrid_renders", "adagrid_tiles_traced", "adagrid_tile_seconds", "adagrid_rays_traced",
         "adagrid_rays_per_second", "adagrid_accel_builds", "adagrid_build_seconds", "adagrid_accel_cache",
         "adagrid_queue_depth", "adagrid_workers_live"}
BODY = {"accel": {"kind": "regular"}, "tile_size": 8}


def scrape(client) -> dict:
    """(sample name, ((label, value), ...)) -> value of one scrape; checks the
    media type, that every family is there, and that each has its HELP text."""
    resp = client.get("/metrics")
    assert resp.status_code == 200, resp.text
    assert resp.headers["content-type"].startswith("text/plain")
    out, families = {}, {}
    for family in text_string_to_metric_families(resp.text):
        families[family.name] = family
        for s in family.samples:
            out[(s.name, tuple(sorted(s.labels.items())))] = s.value
    assert NAMES <= set(families), sorted(NAMES - set(families))
    for name in NAMES:
        assert families[name].documentation.strip(), name
    return out


def value(m: dict, name: str, **labels) -> float:
    return m[(name, tuple(sorted(labels.items())))]


def delta(after: dict, before: dict) -> dict:
    """The counters (and histogram samples) that moved, by how much."""
    return {k: v - before.get(k, 0) for k, v in after.items()
            if v != before.get(k, 0) and not k[0].startswith(("adagrid_queue_depth", "adagrid_rays_per_second"))}


def expected(renders: dict, tiles: int = 0, rays: int = 0, builds: int = 0, cache: dict | None = None) -> dict:
    """The deltas of a scrape when ``renders`` ({status: n}), ``tiles`` tiles of
    ``rays`` rays in all, ``builds`` builds and ``cache`` ({result: n}) happened.
    The histograms' buckets and sums are checked apart (their seconds vary)."""
    out = {("adagrid_renders_total", (("status", s),)): n for s, n in renders.items()}
    if tiles:
        out[("adagrid_tiles_traced_total", ())] = tiles
        out[("adagrid_tile_seconds_count", ())] = tiles
        out[("adagrid_tile_seconds_bucket", (("le", "+Inf"),))] = tiles
    if rays:
        out[("adagrid_rays_traced_total", ())] = rays
    if builds:
        out[("adagrid_accel_builds_total", ())] = builds
        out[("adagrid_build_seconds_count", ())] = builds
        out[("adagrid_build_seconds_bucket", (("le", "+Inf"),))] = builds
    for result, n in (cache or {}).items():
        out[("adagrid_accel_cache_total", (("result", result),))] = n
    return out


def without_seconds(d: dict) -> dict:
    """``d`` less the finite buckets and sums of the histograms."""
    return {k: v for k, v in d.items() if not (k[0].endswith("_sum") or (k[0].endswith("_bucket") and
                                                                        k[1] != (("le", "+Inf"),)))}


def check_histogram(m: dict, name: str, bounds) -> None:
    """Buckets cumulative and ending in the count, one per bound; a sum when counted."""
    counts = [value(m, f"{name}_bucket", le=repr(float(b))) for b in bounds] + [value(m, f"{name}_bucket", le="+Inf")]
    assert counts == sorted(counts) and counts[-1] == value(m, f"{name}_count")
    assert (value(m, f"{name}_sum") > 0) == (counts[-1] > 0)




@pytest.fixture
def client():
    with make_client(threads=2) as c:
        yield c


def check_first_render(m0: dict, m1: dict, first: dict) -> None:
    """The scrapes before (m0) and after (m1) the first render of a new scene,
    ``first`` its status body: every counter moved by exactly that render (one
    build, one cache miss, its tiles and rays) and the histograms agree."""
    moved = delta(m1, m0)
    assert without_seconds(moved) == expected({"submitted": 1, "done": 1}, tiles=first["tiles_total"],
                                              rays=first["stats"]["rays"]["total"], builds=1, cache={"miss": 1})
    assert moved[("adagrid_build_seconds_sum", ())] == pytest.approx(first["timings"]["build_s"])
    assert moved[("adagrid_tile_seconds_sum", ())] == pytest.approx(first["timings"]["trace_s"])
    check_histogram(m1, "adagrid_tile_seconds", TILE_BUCKETS)
    check_histogram(m1, "adagrid_build_seconds", BUILD_BUCKETS)
    assert value(m1, "adagrid_rays_per_second") == pytest.approx(
        value(m1, "adagrid_rays_traced_total") / value(m1, "adagrid_tile_seconds_sum"))

def test_a_render_then_a_second_view_move_the_counters_by_exact_amounts(client):
    sid = client.post("/v1/scenes?filename=s.nff", content=SCENE).json()["scene_id"]
    m0 = scrape(client)
    assert value(m0, "adagrid_workers_live") == 2 and value(m0, "adagrid_queue_depth") == 0
    assert value(m0, "adagrid_rays_per_second") == 0  # nothing traced yet: 0, not NaN

    first = render(client, sid, BODY, done=False)
    assert first["status"] == "done" and first["cache_hit"] is False
    m1 = scrape(client)
    check_first_render(m0, m1, first)

    # Another view of the same accel: no build, a cache hit.
    second = render(client, sid, dict(BODY, camera={"width": 24, "height": 16}), done=False)
    assert second["status"] == "done" and second["cache_hit"] is True
    moved = delta(scrape(client), m1)
    assert without_seconds(moved) == expected({"submitted": 1, "done": 1}, tiles=second["tiles_total"],
                                              rays=second["stats"]["rays"]["total"], cache={"hit": 1})
    assert value(scrape(client), "adagrid_queue_depth") == 0


def test_a_cancelled_render_counts_once_and_its_tiles_leave_the_queue_depth(client, monkeypatch):
    executor = client.app.state.executor
    gate, over, build = threading.Event(), threading.Event(), executor.cache.get_or_build

    def held(*args, **kwargs):  # the build waits for the test: the cancel always finds the render live
        gate.wait(60)
        try:
            return build(*args, **kwargs)
        finally:
            over.set()

    monkeypatch.setattr(executor.cache, "get_or_build", held)
    sid = client.post("/v1/scenes?filename=s.nff", content=SCENE).json()["scene_id"]
    m0 = scrape(client)
    resp = client.post(f"/v1/scenes/{sid}/renders", json=BODY)
    rid, tiles = resp.json()["render_id"], resp.json()["tiles_total"]
    assert wait_for(lambda: client.get(f"/v1/renders/{rid}").json()["status"] == "building", 60.0)
    assert value(scrape(client), "adagrid_queue_depth") == tiles  # none started
    assert client.delete(f"/v1/renders/{rid}").status_code == 200
    assert client.delete(f"/v1/renders/{rid}").status_code == 409  # a second cancel counts nothing
    gate.set()
    assert over.wait(60)  # the build gave up (nobody wants it): the render thread is done with it
    m1 = scrape(client)
    assert without_seconds(delta(m1, m0)) == expected({"submitted": 1, "cancelled": 1})
    assert value(m1, "adagrid_queue_depth") == 0


def test_a_failed_render_counts_once(client, monkeypatch):
    executor = client.app.state.executor

    def refuse(*args, **kwargs):
        raise AdagridError("this accel cannot be built (the test says so)")

    monkeypatch.setattr(executor.cache, "get_or_build", refuse)
    sid = client.post("/v1/scenes?filename=s.nff", content=SCENE).json()["scene_id"]
    m0 = scrape(client)
    assert render(client, sid, BODY, done=False)["status"] == "failed"
    assert without_seconds(delta(scrape(client), m0)) == expected({"submitted": 1, "failed": 1})


def test_each_app_counts_its_own(client):
    with make_client(threads=1) as other:
        before = scrape(other)
        sid = client.post("/v1/scenes?filename=o.nff", content=OTHER_SCENE).json()["scene_id"]
        assert render(client, sid, BODY, done=False)["status"] == "done"
        after = scrape(other)
        assert delta(after, before) == {} and value(after, "adagrid_workers_live") == 1
