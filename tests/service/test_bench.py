"""``python -m service.bench`` runs two real ``adagrid serve`` processes (1
thread and 2) and reports a speedup row per scene and sampling."""

from __future__ import annotations

import re

from service import bench
from tests.service.conftest import SCENE


def test_the_service_bench_renders_on_two_real_services_and_reports_each_row(tmp_path, capsys):
    (tmp_path / "tiny.nff").write_bytes(SCENE)
    assert bench.main(["--dir", str(tmp_path), "--scenes", "tiny", "--threads", "2", "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    for sampling in ("center", "corners"):
        row = re.search(rf"\| embedded service tiny {sampling}, 64px tiles \| 2 \| ([0-9.]+)x \|", out)
        assert row and float(row.group(1)) > 0, out
