"""The embedded executor's work units: guided runs of tiles of one tile row."""

from __future__ import annotations

import pytest

from core import tile_rects
from service.executor import GUIDE, work_units


@pytest.mark.parametrize("size,tile,threads", [((512, 512), 64, 1), ((512, 512), 64, 2), ((100, 37), 16, 3),
                                               ((7, 300), 64, 16), ((1000, 10), 8, 2), ((2048, 2048), 64, 16)])
def test_units_cover_every_tile_once_in_order_within_a_row_and_shrink_to_single_tiles(size, tile, threads):
    rects = tile_rects(*size, tile)
    units = work_units(rects, threads)
    assert [i for u in units for i in u] == list(range(len(rects)))
    left = len(rects)
    for u in units:
        assert len({rects[i][1] for i in u}) == 1  # one tile row
        assert all(rects[a][2] == rects[b][0] for a, b in zip(u, u[1:]))  # side by side: one rectangle
        row_rest = sum(1 for r in rects[u[0]:] if r[1] == rects[u[0]][1])
        # a share of what is left, cut short only by the row's end
        assert len(u) == min(row_rest, max(1, -(-left // (GUIDE * threads))))
        left -= len(u)
    # The last units are single tiles, so the threads end within a tile of each other.
    assert all(len(u) == 1 for u in units[-min(threads, len(units)):])
