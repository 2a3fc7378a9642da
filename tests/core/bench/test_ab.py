"""core.bench.ab: an old tree against the working tree, each in its own
worker process, on the same rays, answers compared before anything is timed."""

from __future__ import annotations

import math

import pytest

from core.bench import ab
from core.errors import AdagridError


def test_head_against_the_working_tree_gives_equal_answers_and_times(tmp_path):
    rows = ab.compare("HEAD", ["tetra:2"], size=16, rounds=1)
    (row,) = rows
    assert row["scene"] == "tetra:2" and set(row) == {"scene", "eye", "shadow"}
    for m in ("eye", "shadow"):
        r = row[m]
        assert 0 < r["old"] < math.inf and 0 < r["new"] < math.inf
        assert r["speedup"] == pytest.approx(r["old"] / r["new"])
    text = ab.table("HEAD", rows)
    assert "| tetra:2 | eye |" in text and "| tetra:2 | shadow |" in text


def test_build_measure_times_each_tree_s_adaptive_build(tmp_path):
    (row,) = ab.compare("HEAD", ["tetra:2"], size=8, rounds=1, build=True)
    assert set(row) == {"scene", "eye", "shadow", "build"}
    assert 0 < row["build"]["old"] < math.inf and 0 < row["build"]["new"] < math.inf
    assert "| tetra:2 | build |" in ab.table("HEAD", [row]) and " s |" in ab.table("HEAD", [row])


def test_exported_tree_is_the_revision_s_own_core(tmp_path):
    root = ab.export_tree("HEAD", tmp_path / "old")
    assert (root / "core" / "accel" / "_traverse.py").is_file()
    assert not (root / "core" / "__pycache__").exists()  # git's files, not this checkout's


def test_a_bad_revision_or_scene_is_refused_with_the_fix(tmp_path):
    with pytest.raises(AdagridError, match="git log"):
        ab.export_tree("no-such-revision-xyz", tmp_path)
    with pytest.raises(AdagridError, match="generator:size"):
        ab.scene_source("teapot:big")
    with pytest.raises(AdagridError, match="not a file, an SPD name"):
        ab.scene_source("no-such-scene")
    assert ab.main(["no-such-revision-xyz", "--scenes", "tetra:2"]) == 2
