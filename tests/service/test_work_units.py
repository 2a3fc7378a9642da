"""The embedded executor's work units: runs of tiles of one tile row."""

from __future__ import annotations

import pytest

from core import tile_rects
from service.executor import UNITS_PER_THREAD, work_units


@pytest.mark.parametrize("size,tile,threads", [((512, 512), 64, 1), ((512, 512), 64, 2), ((100, 37), 16, 3),
                                               ((7, 300), 64, 16), ((1000, 10), 8, 2)])
def test_units_cover_every_tile_once_in_order_within_a_row(size, tile, threads):
    rects = tile_rects(*size, tile)
    units = work_units(rects, threads)
    assert [i for u in units for i in u] == list(range(len(rects)))
    per = -(-len(rects) // (threads * UNITS_PER_THREAD))
    for u in units:
        assert 1 <= len(u) <= per
        assert len({rects[i][1] for i in u}) == 1  # one tile row
        assert all(rects[a][2] == rects[b][0] for a, b in zip(u, u[1:]))  # side by side: one rectangle
    # Enough units that a slow one never holds the others.
    rows = len({r[1] for r in rects})
    assert len(units) >= min(len(rects), threads * UNITS_PER_THREAD // 2, rows * 1)
