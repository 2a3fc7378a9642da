"""core.bench.packets: the same coherent rays as packets and one by one."""

from __future__ import annotations

import pytest

from core.bench import packets
from core.scene import generators


def test_eye_and_shadow_rows_with_their_counts():
    scene = generators.generate("teapot", 3)
    rows = packets.scene_rows("teapot", scene, size=64, repeats=1)
    assert [r["rays"] for r in rows] == ["eye", "shadow"]
    eye, shadow = rows
    assert eye["n"] == 64 * 64 and shadow["n"] > 0
    for r in rows:
        assert r["ray_ns"] > 0 and r["packet_ns"] > 0 and r["speedup"] == pytest.approx(r["ray_ns"] / r["packet_ns"])
        assert r["packet_tests"] > 0 and r["ray_tests"] > 0
    # A nearest-hit lane tests a superset of what the single ray tests
    # (core.accel._packet); an any-hit lane may stop at another first hit.
    assert eye["packet_tests"] >= eye["ray_tests"]
    text = packets.report(rows)
    assert text.count("| teapot |") == 2 and "packets' speed-up" in text


def test_a_wide_view_leaves_the_packets_no_voxels_of_their_own():
    """At 16 x 16 eye rays an 8 x 8 packet spans half the view: every grid is
    too fine for it, so its lanes walk alone and it visits no voxel itself;
    at 256 x 256 the packets walk voxels as packets."""
    scene = generators.generate("teapot", 3)
    wide = packets.scene_rows("teapot", scene, size=16, repeats=1)[0]
    narrow = packets.scene_rows("teapot", scene, size=256, repeats=1)[0]
    assert wide["packet_voxels"] == 0 and narrow["packet_voxels"] > 0
