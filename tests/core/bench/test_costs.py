"""core.bench.costs: the fitted cost model of an eye ray in the adaptive grids."""

from __future__ import annotations

import numpy as np
import pytest

from core.bench import costs
from core.scene import generators


def test_the_fit_recovers_known_costs_from_exact_rows():
    rng = np.random.default_rng(3)
    rows = []
    for scene, base in (("a", 100.0), ("b", 80.0)):
        for _ in range(6):
            t, s, e = rng.uniform(1, 10), rng.uniform(1, 20), rng.uniform(1, 4)
            rows.append({"scene": scene, "params": {}, "ns": base + 7 * t + 8 * s + 60 * e, "tests": t, "steps": s, "entries": e})
    got = costs.fit(rows)
    assert got["test"] == pytest.approx(7) and got["step"] == pytest.approx(8) and got["entry"] == pytest.approx(60)
    assert got["per_scene"] == pytest.approx({"a": 100.0, "b": 80.0}) and got["rms"] < 1e-9


def test_rows_of_a_scene_give_every_config_its_counts_and_the_report_its_fit():
    scene = generators.generate("tetra", 2)
    rows = costs.scene_rows("tetra", scene, 16, 1)
    assert [r["params"] for r in rows] == list(costs.CONFIGS)
    for r in rows:
        assert r["ns"] > 0 and 0 < r["entries"] <= r["steps"] and r["tests"] >= 0  # a ray that enters a grid visits a voxel
    text = costs.report(rows, costs.fit(rows))
    assert text.count("| tetra |") == len(costs.CONFIGS) and "ns a grid entry" in text
