"""The bench harness (issue 6): ratios and targets from given numbers, the
Embree comparison logic (with a fake tracer, and with embreex when it is
installed), exactness of every accel against brute force, the report's
schema, and the ``adagrid bench`` wiring on a tiny configuration.  No timing
is asserted anywhere."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numba
import numpy as np
import pytest

from core.accel.query import intersect_prims, occluded
from core.accel.factory import build_accel
from core.bench import compare, report, timing
from core.bench.embree import compare_hits, compare_occlusion, embree_row, embree_status, rate
from core.bench.progress import Progress
from core.bench.scaling import fit_exponent, fits
from core.errors import AdagridError
from core.scene.generators import generate


def _rate(x):
    return {"median": x, "min": 0.9 * x, "max": 1.1 * x}


def _table(rates: dict, embree=None, scene="teapot"):
    rows = [{"label": k, "primary_mrays_s": _rate(v)} for k, v in rates.items()]
    t = {"scene": scene, "rows": rows}
    t["embree"] = {"primary_mrays_s": _rate(embree)} if embree else {"skipped": "n/a"}
    return t


# -- ratios and targets ---------------------------------------------------------------


def test_ratios_from_given_numbers():
    t = _table({"regular_cubic": 2.0, "regular_axis_1": 2.5, "regular_axis_8": 4.0,
                "adaptive": 5.0, "adaptive_tuned": 6.0, "bvh": 3.0}, embree=10.0)
    report.add_ratios(t)
    by = {r["label"]: r for r in t["rows"]}
    assert by["adaptive"]["vs_regular"] == pytest.approx(5.0 / 2.0)
    assert by["adaptive"]["vs_best_regular"] == pytest.approx(5.0 / 4.0)
    assert by["bvh"]["vs_embree"] == pytest.approx(0.3)
    assert by["regular_cubic"]["vs_regular"] == pytest.approx(1.0)
    # per thread: 2 threads halve our side of the Embree ratio only
    report.add_ratios(t, threads=2)
    assert by["adaptive_tuned"]["vs_embree"] == pytest.approx(6.0 / 2 / 10.0)
    assert by["adaptive_tuned"]["vs_regular"] == pytest.approx(3.0)


def test_ratios_without_embree_or_baseline_are_none():
    t = _table({"adaptive": 5.0, "bvh": 3.0}, embree=None)
    report.add_ratios(t)
    assert all(r["vs_embree"] is None and r["vs_regular"] is None and r["vs_best_regular"] is None for r in t["rows"])


def test_targets_say_reached_and_not():
    slow = _table({"regular_cubic": 1.0, "regular_axis_8": 4.0, "adaptive": 3.0, "adaptive_tuned": 3.5, "bvh": 3.5},
                  embree=20.0, scene="teapot")
    fast = _table({"regular_cubic": 1.0, "regular_axis_8": 2.0, "adaptive": 3.0, "bvh": 2.5}, embree=None, scene="balls")
    got = {(x["target"].split(" (")[0], x["scene"]): x for x in report.targets([slow, fast])}
    assert got[("adaptive >= bvh", "teapot")]["reached"] and got[("adaptive >= bvh", "teapot")]["value"] == pytest.approx(1.0)
    assert not got[("adaptive > best regular", "teapot")]["reached"]
    assert got[("adaptive > best regular", "teapot")]["value"] == pytest.approx(3.5 / 4.0)
    emb = [x for x in report.targets([slow]) if "Embree" in x["target"]][0]
    assert emb["value"] == pytest.approx(4.0 / 20.0) and not emb["reached"] and "regular_axis_8" in emb["target"]
    assert got[("adaptive > best regular", "balls")]["reached"]
    assert not any("Embree" in x["target"] for x in report.targets([fast]))  # balls: no Embree row, no target


def test_build_target_compares_the_adaptive_build_with_embree_s_on_any_scene():
    def with_builds(scene, ada, emb):
        t = _table({"adaptive": 3.0, "bvh": 2.0}, embree=10.0, scene=scene)
        t["rows"][0]["build_s"] = {"median": ada, "min": ada, "max": ada}
        t["embree"]["build_s"] = {"median": emb, "min": emb, "max": emb}
        return t

    got = {x["scene"]: x for x in report.targets([with_builds("teapot:160", 3.0, 2.0), with_builds("gears", 5.0, 2.0)])
           if x["target"].startswith("adaptive build")}
    assert got["teapot:160"]["value"] == pytest.approx(1.5) and got["teapot:160"]["reached"]
    assert got["gears"]["value"] == pytest.approx(2.5) and not got["gears"]["reached"]
    assert got["gears"]["need"] == "<= 2"
    no_embree = _table({"adaptive": 3.0}, embree=None, scene="teapot:160")
    assert not any(x["target"].startswith("adaptive build") for x in report.targets([no_embree]))


def test_rate_and_timed():
    r = rate(1_000_000, {"median": 0.5, "min": 0.25, "max": 1.0})
    assert (r["median"], r["min"], r["max"]) == (2.0, 1.0, 4.0)
    calls = []
    took, out = timing.timed(lambda: calls.append(1) or len(calls), 4)
    assert out == 4 and len(calls) == 4 and took["min"] <= took["median"] <= took["max"]
    times, out = timing.run_times(lambda: calls.append(1) or len(calls), 0)  # at least one run
    assert len(times) == 1 and out == 5
    median, out = timing.median_time(lambda: time.sleep(0.002) or "x", 3)
    assert out == "x" and median >= 0.002


def test_best_of_alternating_keeps_each_sides_fastest_run():
    order, clock = [], {"a": iter([5.0, 3.0, 4.0, 9.0, 1.0, 2.0]), "b": iter([7.0, 6.0, 8.0, 0.5, 9.0, 9.0])}
    runs = {k: (lambda k=k: order.append(k) or next(clock[k])) for k in "ab"}
    assert timing.best_of_alternating(runs, 2, 3) == [{"a": 3.0, "b": 6.0}, {"a": 1.0, "b": 0.5}]
    assert order == list("ab" * 6)  # the sides take turns


# -- the Embree comparison ---------------------------------------------------------------


def test_compare_hits_counts_each_case():
    ours = np.array([1.0, 2.0, np.inf, 4.0, 5.0, np.inf])
    theirs = np.array([1.0 + 5e-7, 2.0 * (1 + 1e-5), np.inf, np.inf, 5.0 * (1 - 2e-7), 3.0])
    c = compare_hits(ours, theirs)
    # agree: 0 (5e-7 rel), 2 (both miss), 4 (2e-7); loose adds 1 (1e-5)
    assert c["agree"] == 3 and c["fraction"] == pytest.approx(3 / 6)
    assert c["fraction_loose"] == pytest.approx(4 / 6)
    assert c["hit_mismatch"] == 2
    o = compare_occlusion([True, False, True], [True, True, True])
    assert o["agree"] == 2 and o["fraction"] == pytest.approx(2 / 3)


class FakeTracer:
    """Our brute force behind Embree's interface, with every third hit's
    distance off by 1e-3 relative, and one shadow answer flipped."""

    name = "fake"
    threads = 1
    built = 0

    def __init__(self, scene):
        self.scene = scene
        self.brute = build_accel(scene, "brute")
        self.build_s = 0.001
        FakeTracer.built += 1

    def intersect(self, o, d):
        assert o.dtype == np.float32 and d.dtype == np.float32  # Embree's precision
        t, p = intersect_prims(self.scene, self.brute, o.astype(np.float64), d.astype(np.float64))
        t = t.copy()
        t[::3] *= 1.0 + 1e-3
        return t, p

    def occluded(self, o, d, tfar):
        out = occluded(self.scene, self.brute, o.astype(np.float64), d.astype(np.float64), 0.0, tfar.astype(np.float64))
        out[0] = ~out[0]
        return out


def test_embree_row_with_a_fake_tracer():
    scene = generate("tetra", 3)
    rays = compare.scene_rays(scene, compare.scene_camera(scene).with_size(12, 12))
    po, pd = rays["primary"]
    so, sd, stmax = rays["shadow"]
    t, _ = intersect_prims(scene, build_accel(scene, "regular"), po, pd)
    occ = occluded(scene, build_accel(scene, "regular"), so, sd, 0.0, stmax)
    FakeTracer.built = 0
    row = embree_row(scene, rays["primary"], rays["shadow"], {"primary_t": t, "shadow": occ},
                     timing.timed, 2, tracer_factory=FakeTracer)
    assert FakeTracer.built == 2
    hit = np.isfinite(t)
    off = hit & (np.arange(len(t)) % 3 == 0)
    # float32 rays move the other hits by float32 rounding only (well inside 1e-4, mostly inside 1e-6)
    a = row["agreement"]
    assert a["rays"] == len(t) and a["hit_mismatch"] <= 2
    assert a["agree"] <= len(t) - off.sum()
    assert a["fraction_loose"] >= 1 - (off.sum() + 2) / len(t)
    assert row["shadow_agreement"]["agree"] == len(so) - 1
    assert row["primary_mrays_s"]["median"] > 0 and row["threads"] == 1


def test_embree_absent_is_reported_with_the_fix(monkeypatch):
    monkeypatch.setitem(sys.modules, "embreex", None)  # import embreex now raises ImportError
    ok, why = embree_status()
    assert not ok and "pip install 'adagrid[embree]'" in why
    scene = generate("tetra", 2)
    t = compare.compare_scene("tiny", scene, "generated", size=8, render_size=0, repeats=1)
    assert "skipped" in t["embree"] and "adagrid[embree]" in t["embree"]["skipped"]
    assert "embree" in report.scene_markdown(report.add_ratios(t))


def test_embree_when_installed_agrees_with_us():
    ok, why = embree_status()
    scene = generate("tetra", 3)
    t = compare.compare_scene("tiny", scene, "generated", size=24, render_size=0, repeats=1)
    if not ok:
        assert "adagrid[embree]" in t["embree"]["skipped"]
        return
    e = t["embree"]
    assert "skipped" not in e, e
    assert e["agreement"]["rays"] == 24 * 24 and e["agreement"]["hit_mismatch"] <= 2
    assert e["agreement"]["fraction_loose"] >= 0.99
    assert e["shadow_agreement"]["fraction"] >= 0.99
    report.add_ratios(t)
    assert all(r["vs_embree"] == pytest.approx(r["primary_mrays_s"]["median"] / e["primary_mrays_s"]["median"])
               for r in t["rows"])


# -- exactness -------------------------------------------------------------------------


@pytest.mark.parametrize("gen,size", [("tetra", 3), ("sphereflake", 2), ("teapot", 2)])
def test_every_accel_is_exact_against_brute(gen, size):
    scene = generate(gen, size)
    t = compare.compare_scene(gen, scene, "generated", size=20, render_size=0, repeats=1, embree=False)
    labels = [r["label"] for r in t["rows"]]
    assert labels == [c[0] for c in compare.comparators()]
    for r in t["rows"]:
        assert r["exact"]["rays"] > 0 and r["exact"]["mismatches"] == 0, r["label"]
    if gen == "sphereflake":
        t2 = compare.compare_scene(gen, scene, "generated", size=4, render_size=0, repeats=1)
        assert t2["embree"]["skipped"].startswith("n/a")


def test_exact_count_sees_a_wrong_accel():
    # The check itself must be able to fail: a reference that disagrees on one ray counts 1.
    scene = generate("tetra", 2)
    rays = compare.scene_rays(scene, compare.scene_camera(scene).with_size(8, 8))
    ref = compare.brute_reference(scene, rays)
    hit = int(np.flatnonzero(ref["p"] >= 0)[0])
    ref["t"] = ref["t"].copy()
    ref["t"][hit] = np.nextafter(ref["t"][hit], np.inf)
    row = compare.measure_accel(scene, "bvh", "bvh", {}, rays, repeats=1, reference=ref)
    assert row["exact"]["mismatches"] == 1


def test_trace_timings_interleave_the_accels(monkeypatch):
    # Round r traces every accel once: a slow spell of the machine then
    # lands on every row, not on one accel's repeats.
    scene = generate("tetra", 2)
    rays = compare.scene_rays(scene, compare.scene_camera(scene).with_size(8, 8))
    order = []
    real = compare.intersect_prims

    def spy(scene_, accel, *args, **kwargs):
        order.append(accel.kind)
        return real(scene_, accel, *args, **kwargs)

    monkeypatch.setattr(compare, "intersect_prims", spy)
    comps = [("regular", "regular", {}, False), ("bvh", "bvh", {}, False)]
    rows = compare.measure_accels(scene, comps, rays, repeats=3)
    assert order == ["regular", "bvh"] + ["regular", "bvh"] * 3  # one untimed pass each, then 3 rounds
    assert [r["label"] for r in rows] == ["regular", "bvh"]
    for r in rows:
        assert r["primary_mrays_s"]["min"] <= r["primary_mrays_s"]["median"] <= r["primary_mrays_s"]["max"]
        assert r["shadow_mrays_s"]["median"] > 0


def test_shadow_rays_reach_each_light():
    scene = generate("teapot", 2)
    po, pd = compare.primary_rays(compare.scene_camera(scene).with_size(6, 6))
    t, _ = intersect_prims(scene, build_accel(scene, "brute"), po, pd)
    so, sd, tmax = compare.shadow_rays(scene, po, pd, t)
    nl = len(scene.lights)
    assert len(so) == np.isfinite(t).sum() * nl
    ends = so + tmax[:, None] * sd
    lights = np.asarray(scene.lights)[:, :3]
    # Light by light, the points in their order: runs of rays share a light.
    assert np.allclose(ends, np.repeat(lights, len(so) // nl, axis=0))


# -- scaling ----------------------------------------------------------------------------


def test_every_scaling_size_is_one_its_generator_takes():
    """The sizes are checked up front: the ~10M-triangle teapot of --huge once
    lay past the generator's range and failed after the rest of the bench."""
    from core.bench import scaling
    from core.errors import AdagridError
    from core.scene.generators import SIZES

    for quick, huge in ((True, False), (False, False), (False, True)):
        sizes = scaling.scaling_sizes(quick, huge)
        for fam, values in sizes.items():
            lo, hi = SIZES[scaling.FAMILIES[fam][0]][:2]
            assert all(lo <= v <= hi for v in values)
    assert 64 * scaling.HUGE_TEAPOT**2 >= 9_000_000
    old = scaling.HUGE_TEAPOT
    try:
        scaling.HUGE_TEAPOT = SIZES["teapot"][1] + 1
        with pytest.raises(AdagridError, match="out of range"):
            scaling.scaling_sizes(False, True)
    finally:
        scaling.HUGE_TEAPOT = old


def test_fit_exponent_recovers_a_power_law():
    n = np.array([1e3, 1e4, 1e5, 1e6])
    assert fit_exponent(n, 3.0 * n**1.5) == pytest.approx(1.5)
    assert fit_exponent(n, 7.0 * np.ones(4)) == pytest.approx(0.0, abs=1e-12)
    assert fit_exponent([10], [1.0]) is None and fit_exponent([1, 2], [1.0, 0.0]) is None
    pts = [{"family": "f", "label": "x", "n_prims": int(k), "build_s": {"median": 2e-6 * k}, "us_per_ray": 0.5 * math.log(k)}
           for k in n]
    (f,) = fits(pts)
    assert f["build_exponent"] == pytest.approx(1.0) and f["points"] == 4 and 0 < f["ray_exponent"] < 0.5


# -- progress and the command ----------------------------------------------------------------


def test_progress_prints_plain_lines_when_not_a_tty(capsys):
    p = Progress(2, "x")
    p.step("one")
    p.note("a note")
    p.step("two")
    p.close()
    err = capsys.readouterr().err.splitlines()
    assert err == ["[x 1/2] one", "a note", "[x 2/2] two"]


def _args(tmp_path, **kw):
    from core.cli import build_parser

    argv = ["bench", "--quick", "--out", str(tmp_path / "out"), "--scenes", "tetra", "sphereflake",
            "--size", "10", "--render-size", "6", "--repeats", "1"]
    args = build_parser().parse_args(argv + kw.pop("extra", []))
    return args


def test_quick_bench_wiring_writes_schema_tables_and_plots(tmp_path, monkeypatch, capsys):
    from core.bench import cli

    from core.bench import accuracy

    monkeypatch.setattr(compare, "SWEEP", compare.SWEEP[:2])
    monkeypatch.setattr(accuracy, "QUICK", {"size": 12, "samples": (1, 2), "thresholds": (0.05,), "spacings": (2,),
                                            "reference_samples": 4, "repeats": 1, "exact_size": 8})
    import core.bench.primary as primary

    monkeypatch.setattr(primary, "load_bench_scene",
                        lambda name, quick=False: (generate(name, 2 if name == "sphereflake" else 3), f"generated {name}"))
    args = _args(tmp_path)
    assert cli.settings(args)["sweep_size"] == cli.QUICK["sweep_size"]
    rc = cli.run_bench_all(args, tracer_factory=FakeTracer, scaling_sizes={"teapot": (1, 2), "sphereflake": (1, 2)})
    assert rc == 0
    out = capsys.readouterr()
    assert "[bench 1/" in out.err and "tetra" in out.out
    doc = json.loads((tmp_path / "out" / "bench.json").read_text())
    assert doc["schema"] == report.SCHEMA_VERSION
    assert set(doc) >= {"machine", "config", "compile_s", "tuned", "scenes", "scaling", "targets", "plots"}
    assert doc["tuned"]["params"] in [s for s in compare.SWEEP] and len(doc["tuned"]["sweep"]) == 2
    assert [t["scene"] for t in doc["scenes"]] == ["tetra", "sphereflake"]
    for t in doc["scenes"]:
        assert {"n_prims", "primary_rays", "shadow_rays", "rows", "embree"} <= set(t)
        for r in t["rows"]:
            # Packet rows trace the same rays as packets; the renderer traces ray by ray, so they have no render.
            rendered = () if r["packets"] else ("render_s", "render_N_IT", "render_N_TS")
            for key in ("build_s",) + rendered[:1]:
                assert r[key]["min"] <= r[key]["median"] <= r[key]["max"]
            assert {"memory_bytes", "primary_mrays_s", "tests_per_ray", "steps_per_ray", *rendered,
                    "exact", "vs_regular", "vs_best_regular", "vs_embree"} <= set(r)
            assert r["exact"]["mismatches"] == 0
    assert "agreement" in doc["scenes"][0]["embree"] and doc["scenes"][1]["embree"]["skipped"].startswith("n/a")
    assert {p["family"] for p in doc["scaling"]["points"]} == {"teapot", "sphereflake"}
    assert len(doc["scaling"]["fits"]) == 6
    md = (tmp_path / "out" / "bench.md").read_text()
    for label, *_ in compare.comparators():
        assert f"| {label} |" in md
    assert "## Targets" in md and "## Scaling" in md and "Fitted growth exponents" in md
    # parallel efficiency: one row per scene, 1 thread against all of numba's
    par = doc["parallel"]
    if numba.config.NUMBA_NUM_THREADS > 1:
        size = doc["config"]["render_size"]
        assert [r["what"] for r in par["rows"]] == [f"render {n} {size}x{size} corners" for n in ("tetra", "sphereflake")]
        for r in par["rows"]:
            assert len(r["pairs"]) == doc["config"]["repeats"] and r["speedup"] > 0
            assert r["efficiency"] == r["speedup"] / r["threads"] and r["best"] > 0
        assert "## Parallel efficiency" in md and f"| render tetra {size}x{size} corners |" in md
    else:
        assert "skipped" in par
    ec = doc["error_curves"]
    assert set(ec["scenes"]) == {"tetra", "sphereflake"} and "## Error against run time" in md
    for name, sec in ec["scenes"].items():
        assert [p["method"] for p in sec["curve"]["points"]] == ["samples", "samples", "adaptive"]
        for row in sec["exactness"]["rows"]:  # the exact accels' renders equal brute force's
            assert row["identical"] and row["max_abs_vs_brute"] == 0.0 and row["same_rays"], (name, row)
        lines = ec["curves"][name]
        assert set(lines) == {"samples per pixel", "adaptive, spacing 2"}
        assert [q["rmse"] for q in lines["samples per pixel"]] == [p["error"]["spp"]["rmse"] for p in sec["curve"]["points"][:2]]
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        assert doc["plots"] == []
    else:
        assert set(doc["plots"]) == {"throughput.png", "gains.png", "scaling.png", "error_tetra.png", "error_sphereflake.png"}
        for p in doc["plots"]:
            assert (tmp_path / "out" / p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_settings_name_the_fix(tmp_path, capsys):
    from core.cli import main

    assert main(["bench", "--quick", "--size", "0", "--out", str(tmp_path)]) == 2
    assert "--size >= 1" in capsys.readouterr().err


def test_stress_flag_prints_run_stress_rows(monkeypatch, capsys):
    from core.bench import cli, stress

    seen = {}

    def fake(cases=None, accels=None, *, rays=256, seed=0, repeat=1):
        seen["rays"] = rays
        return [stress.Row("case_a", "bvh", 10, 0, 0.001), stress.Row("case_b", "adaptive", 12, 2, 0.002)]

    monkeypatch.setattr(stress, "run_stress", fake)
    args = argparse.Namespace(stress=True, stress_rays=32)
    assert cli.run(args) == 1  # a mismatch fails the command
    out = capsys.readouterr().out
    assert seen["rays"] == 32 and "case_a" in out and "case_b" in out and "2 mismatches" in out


def test_markdown_shows_ours_per_thread_and_embree_as_is():
    t = _table({"regular_cubic": 2.0, "adaptive": 6.0}, embree=10.0)
    for r in t["rows"]:
        r.update(build_s={"median": 0.01, "min": 0.01, "max": 0.02}, memory_bytes=2_000_000, tests_per_ray=3.0,
                 steps_per_ray=4.0, exact={"rays": 10, "mismatches": 0})
    t.update(n_prims=5, primary_rays=100, shadow_rays=0, image=[10, 10], source="given")
    t["embree"].update(build_s={"median": 0.1, "min": 0.1, "max": 0.1}, shadow_mrays_s=None,
                       agreement={"fraction": 0.5, "fraction_loose": 1.0, "rays": 100, "hit_mismatch": 0},
                       shadow_agreement={"fraction": 1.0, "rays": 0})
    md = report.scene_markdown(report.add_ratios(t, threads=2), threads=2)
    adaptive = next(line for line in md.splitlines() if line.startswith("| adaptive |"))
    assert "| 3.000 (2.700-3.300) |" in adaptive and "| 0/10 |" in adaptive and adaptive.endswith("| 3.00 | 3.00 | 0.30 |")
    assert "| 10.000 (9.000-11.000) |" in next(line for line in md.splitlines() if line.startswith("| embree |"))
    assert "50.0000% of 100 rays" in md


def test_bench_scenes_by_file_spd_name_generator_and_size(tmp_path, monkeypatch):
    import core.bench.primary as primary
    from core.scene.nff import write_nff

    monkeypatch.setattr(primary, "spd_dir", lambda: tmp_path / "no-spd")
    small, src = primary.load_bench_scene("teapot:4")
    assert src == "generated teapot size 4" and small.n_prims == generate("teapot", 4).n_prims
    default, src = primary.load_bench_scene("teapot")  # no SPD file: the generator's default size
    assert src == "generated teapot" and default.n_prims == generate("teapot").n_prims > small.n_prims
    path = tmp_path / "t.nff"
    write_nff(small, path)
    loaded, src = primary.load_bench_scene(str(path))
    assert src == str(path) and loaded.n_prims == small.n_prims
    with pytest.raises(AdagridError, match="whole size, e.g. teapot:160"):
        primary.load_bench_scene("teapot:big")


def test_fastest_alternating_times_each_piece_of_work_in_turn():
    order = []
    work = {"fast": lambda: order.append("fast"), "slow": lambda: order.append("slow") or time.sleep(0.003)}
    best = timing.fastest_alternating(work, 3)
    assert order == ["fast", "slow"] * 3 and set(best) == {"fast", "slow"}
    assert best["slow"] >= 0.003 and 0.0 <= best["fast"] < best["slow"]
