"""core.bench.warmth: warm and cold batches of one scene's hitting eye rays."""

from __future__ import annotations

from core.bench import warmth
from core.scene import generators


def test_the_four_batches_and_their_counts():
    scene = generators.generate("teapot", 3)
    rows = warmth.scene_rows("teapot", scene, size=48, rays=512, repeats=1)
    batches = [r["batch"] for r in rows]
    assert batches == ["warm 64", "warm 1024", "image order", "random order"]
    image, shuffled = rows[2], rows[3]
    # The same rays in another order: the same work.
    assert image["rays"] == shuffled["rays"] == image["distinct"] > 1024
    for key in ("tests", "steps", "entries"):
        assert image[key] == shuffled[key] > 0
    assert rows[0]["rays"] == 512 and rows[1]["rays"] == 1024  # a batch holds at least its distinct rays
    assert all(r["ns"] > 0 for r in rows)
    text = warmth.report(rows)
    assert text.count("| teapot |") == 4 and "random order" in text
