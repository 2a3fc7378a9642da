"""``adagrid build``: summary, JSON statistics, and errors that name the fix."""

from __future__ import annotations

import json

import numpy as np

from core.accel.accel_stats import occupancy_moments, accel_stats
from core.accel.layout import KIND_GRID, make_accel
from core.cli import main
from core.scene.generators import generate
from core.scene.nff import write_nff


def _scene_file(tmp_path):
    path = tmp_path / "flake.nff"
    write_nff(generate("sphereflake", 2), path)
    return path


def test_build_writes_stats_json(tmp_path, capsys):
    path = _scene_file(tmp_path)
    out = tmp_path / "stats.json"
    assert main(["build", str(path), "--accel", "adaptive", "--max-levels", "2", "--stats", str(out)]) == 0
    text = capsys.readouterr().out
    assert "voxels" in text and "nonuniformity" in text
    report = json.loads(out.read_text())
    s = report["accel"]
    assert report["kind"] == "adaptive" and report["params"]["max_levels"] == 2
    assert s["voxels"] >= s["nonempty_voxels"] > 0 and s["prim_references"] >= report["n_prims"]
    assert set(report["stage_s"]) >= {"merge", "hierarchy", "voxelize"}
    assert report["peak_build_bytes"] >= 0 and s["kept_bytes"] > 0


def test_build_regular_and_option_errors(tmp_path, capsys):
    path = _scene_file(tmp_path)
    assert main(["build", str(path), "--accel", "regular"]) == 0
    assert "regular" in capsys.readouterr().out
    assert main(["build", str(path), "--accel", "regular", "--f", "3"]) == 2
    assert "--f" in capsys.readouterr().err
    assert main(["build", str(path), "--m", "7"]) == 2
    assert "0 < m <= 1" in capsys.readouterr().err
    assert main(["build", str(tmp_path / "missing.nff")]) == 2
    assert main(["build", str(path), "--accel", "regular", "--paper-merge"]) == 2
    assert "--paper-merge" in capsys.readouterr().err
    assert main(["build", str(path), "--big-item", "2"]) == 2
    assert "big_item" in capsys.readouterr().err


def test_build_takes_the_paper_rules_as_parameters(tmp_path, capsys):
    """--paper-merge and --big-item 0 are the paper's construction rules; they
    are build parameters, reported with the others."""
    path = _scene_file(tmp_path)
    out = tmp_path / "paper.json"
    assert main(["build", str(path), "--paper-merge", "--big-item", "0", "--stats", str(out)]) == 0
    params = json.loads(out.read_text())["params"]
    assert params["merge_by_density"] is False and params["big_item"] == 0.0


def test_occupancy_moments_match_the_definitions():
    rng = np.random.default_rng(0)
    x = rng.poisson(3.0, 5000) + 1
    m = occupancy_moments(x)
    mu, sd = x.mean(), x.std()
    assert np.isclose(m["mean"], mu) and np.isclose(m["variance"], sd**2)
    assert np.isclose(m["skewness"], np.mean(((x - mu) / sd) ** 3))
    assert np.isclose(m["kurtosis"], np.mean(((x - mu) / sd) ** 4) - 3)
    assert np.isclose(m["nonuniformity"], sd / mu)
    assert occupancy_moments([4, 4, 4])["nonuniformity"] == 0.0


def test_accel_stats_of_a_hand_built_hierarchy():
    # Root 2x1x1 voxels: voxel 0 lists prim 0 and child grid 1; voxel 1 empty.
    # Grid 1 (subvoxel, 1 voxel) lists prims 1, 2.
    acc = make_accel(
        KIND_GRID,
        grid_box=[[0, 0, 0, 2, 1, 1], [0, 0, 0, 1, 1, 1]],
        grid_res=[[2, 1, 1], [1, 1, 1]],
        grid_cell0=[0, 2],
        grid_level=[0, 1],
        cell_start=[0, 2, 2, 4],
        items=[0, -2, 1, 2],
    )
    s = accel_stats(acc, 3)
    assert s["grids"] == 2 and s["local_grids"] == 0 and s["subvoxel_grids"] == {1: 1} and s["depth"] == 2
    assert s["voxels"] == 3 and s["nonempty_voxels"] == 2
    assert s["prim_references"] == 3 and s["grid_references"] == 1
    assert s["occupancy"]["mean"] == 1.5 and s["occupancy"]["max"] == 2
