"""core.accel.boxes against the AccelArrays' arrays, each through a naive walk."""

from __future__ import annotations

import numpy as np
import pytest

from core.accel.boxes import grid_parents, accel_boxes
from core.accel.factory import build_accel
from core.scene.generators import stadium, tetra


@pytest.fixture(scope="module")
def grids():
    return build_accel(stadium(1), "adaptive").arrays


@pytest.fixture(scope="module")
def bvh():
    return build_accel(tetra(3), "bvh").arrays


def naive_parents(a) -> dict[int, int]:
    out = {}
    for g in range(len(a.grid_res)):
        for c in range(a.grid_cell0[g], a.grid_cell0[g] + int(np.prod(a.grid_res[g]))):
            for it in a.items[a.cell_start[c]:a.cell_start[c + 1]]:
                if it < 0:
                    assert out.setdefault(-(it + 1), g) == g  # one parent per grid
    return out


def naive_bvh_depths(a) -> dict[int, int]:
    depth, stack = {}, [(0, 0)]
    while stack:
        n, d = stack.pop()
        depth[n] = d
        if a.node_info[n, 0] == -1:
            stack += [(n + 1, d + 1), (int(a.node_info[n, 1]), d + 1)]
    return depth


def test_every_grid_with_its_parent_depth_level_and_resolution(grids):
    parents = naive_parents(grids)
    assert grid_parents(grids).tolist() == [parents.get(g, -1) for g in range(len(grids.grid_res))]
    b = accel_boxes(grids)
    G = len(grids.grid_res)
    assert b.total == G == len(b.box) and not b.truncated and sorted(b.index.tolist()) == list(range(G))
    assert np.array_equal(b.box, grids.grid_box[b.index]) and np.array_equal(b.res, grids.grid_res[b.index])
    assert np.array_equal(b.level, grids.grid_level[b.index])
    for g, d in zip(b.index.tolist(), b.depth.tolist()):
        n, p = 0, g
        while p != 0:
            p, n = parents[p], n + 1
        assert d == n, g
    assert b.depth.max() >= 2 and (b.level > 0).any()  # local grids nest, subvoxel grids below them
    assert np.all(np.diff(b.depth) >= 0)  # shallowest first


def test_grid_boxes_truncated_keep_the_shallowest(grids):
    full = accel_boxes(grids)
    b = accel_boxes(grids, max_boxes=5)
    assert b.truncated and b.total == len(grids.grid_res) and len(b.box) == 5
    assert b.index.tolist() == full.index[:5].tolist() and b.index[0] == 0


def test_bvh_nodes_to_a_depth(bvh):
    depth = naive_bvh_depths(bvh)
    for limit in (0, 3, 40):
        b = accel_boxes(bvh, bvh_depth=limit)
        want = sorted(n for n, d in depth.items() if d <= limit)
        assert sorted(b.index.tolist()) == want and b.total == len(want) and not b.truncated
        assert [depth[n] for n in b.index.tolist()] == b.depth.tolist() == b.level.tolist()
        assert np.array_equal(b.box, bvh.node_box[b.index]) and not b.res.any()
    assert len(accel_boxes(bvh, bvh_depth=40).index) == len(bvh.node_box)
    b = accel_boxes(bvh, max_boxes=7, bvh_depth=40)
    assert b.truncated and len(b.index) == 7 and b.total == len(bvh.node_box) and b.depth.tolist() == [0, 1, 1, 2, 2, 2, 2]


def test_brute_force_has_no_boxes():
    b = accel_boxes(build_accel(tetra(1), "brute").arrays)
    assert len(b.box) == 0 and b.total == 0 and not b.truncated
