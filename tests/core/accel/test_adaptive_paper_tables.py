"""core.bench.paper_tables: the paper-rules switch, one measured row, and the
Table 3 report computed from given numbers."""

from __future__ import annotations

from core.bench import paper_tables
from core.scene.generators import generate


def test_the_deviations_are_build_parameters_on_by_default_and_in_the_cache_key():
    from core.accel.factory import accel_params
    from service.cache import accel_key

    defaults = accel_params("adaptive")
    assert defaults["merge_by_density"] is True and defaults["big_item"] > 0  # the documented defaults
    paper = {**defaults, **paper_tables.PAPER_RULES}
    assert (paper["merge_by_density"], paper["big_item"]) == (False, 0.0)
    assert accel_key("s", "adaptive", paper) != accel_key("s", "adaptive", defaults)


def test_paper_rules_swallow_the_stadium_teapot_and_ours_do_not():
    # The measured reason for the deviations, on a small stadium: the paper's
    # Eq. 1 alone puts the teapot into a field quad's grid, so traced rays
    # test many more primitives per ray.
    scene = generate("stadium", 3)
    ours = paper_tables.row(scene, "adaptive", {}, 24, 1)
    paper = paper_tables.row(scene, "adaptive", paper_tables.PAPER_RULES, 24, 1)
    for r in (ours, paper):
        assert r["prims"] == scene.n_prims and r["rays"] > 24 * 24 and r["pre_s"] > 0 and r["rt_s"] > 0 and r["eye_s"] > 0
    assert ours["N_IT"] < 0.2 * paper["N_IT"]


def test_table3_report_shows_the_gains_of_the_given_numbers():
    def run(pre, rt, nit):
        return {"pre_s": pre, "rt_s": rt, "nonuniformity": 1.0, "N_IT": nit}

    reg, ada, deep, paper = run(1.0, 30.0, 500.0), run(2.0, 3.0, 5.0), run(2.0, 2.0, 5.0), run(2.0, 6.0, 50.0)
    results = {"table3": [{
        "scene": "S", "prims": 10, "regular": reg, "adaptive": ada, "adaptive_l2": deep, "adaptive_paper": paper,
        "rt_gain": 10.0, "total_gain": 31.0 / 5.0, "rt_gain_l2": 15.0, "rt_gain_paper": 5.0,
        "eye_gain": 12.5, "eye_gain_paper": 7.3,
    }]}
    line = paper_tables.report(results, 64).splitlines()[-1]
    for text in ("10.0x", "6.2x", "15.0x", "5.0x", "12.5x", "7.3x", "500.0", "5.00", "50.00"):
        assert text in line


def test_generated_table_covers_every_generator_and_reports_its_gains(monkeypatch):
    import core.scene.generators as gens

    # A one-generator registry at a small size, run through the function itself.
    monkeypatch.setattr(gens, "GENERATORS", {"patch": lambda size=None: gens.patch(4)})
    rows = paper_tables.generated(16, 1)
    assert [r["scene"] for r in rows] == ["patch"]
    r = rows[0]
    assert r["rt_gain"] == r["regular"]["rt_s"] / r["adaptive"]["rt_s"] > 0
    assert r["eye_gain_axis"] == r["regular_axis"]["eye_s"] / r["adaptive"]["eye_s"] > 0
    text = paper_tables.report({"generated": rows}, 16)
    assert "patch" in text and f"{r['rt_gain']:.1f}x" in text and f"{r['rt_gain_axis']:.1f}x" in text
