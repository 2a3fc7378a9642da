"""``python -m service.bench`` runs two real ``adagrid serve`` processes (1
thread and 2) and reports a speedup row per scene and sampling."""

from __future__ import annotations

import re

import pytest

from service import bench
from tests.service.conftest import SCENE


def test_the_service_bench_renders_on_two_real_services_and_reports_each_row(tmp_path, capsys):
    (tmp_path / "tiny.nff").write_bytes(SCENE)
    assert bench.main(["--dir", str(tmp_path), "--scenes", "tiny", "--threads", "2", "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    for sampling in ("center", "corners"):
        row = re.search(rf"\| embedded service tiny {sampling}, 64px tiles \| 2 \| ([0-9.]+)x \|", out)
        assert row and float(row.group(1)) > 0, out


def test_the_simulated_schedule_reports_each_sampling_within_the_thread_count(tmp_path, capsys):
    (tmp_path / "tiny.nff").write_bytes(SCENE)
    assert bench.main(["--simulate", "--dir", str(tmp_path), "--scenes", "tiny", "--threads", "3", "--tile", "8"]) == 0
    out = capsys.readouterr().out
    for sampling in ("center", "corners"):
        row = re.search(rf"\| tiny {sampling}, 8px tiles \| [0-9]+ \| ([0-9]+) / ([0-9]+) \| 3 \| ([0-9.]+)x \|", out)
        assert row, out
        # 40 x 30 in 8-pixel tiles: 20 tiles, so 1 to 20 units; 3 threads are at most 3x faster
        assert 1 <= int(row.group(1)) <= 20 and 1 <= int(row.group(2)) <= 20
        assert 0 < float(row.group(3)) <= 3.0


def test_finish_time_hands_units_in_order_to_the_first_free_thread():
    tile_s = [3.0, 1.0, 1.0, 1.0]
    # thread A takes tile 0 (3 s); B takes 1, 2, 3 one after another: both end at 3 s (+ unit costs)
    assert bench._finish_time([[0], [1], [2], [3]], tile_s, 2) == pytest.approx(3.0 + 3 * bench.UNIT_S)
    assert bench._finish_time([[0, 1, 2, 3]], tile_s, 2) == pytest.approx(6.0 + bench.UNIT_S)
