"""The boxes of a built accel, for drawing it: every grid of a grid
hierarchy, or the BVH's nodes down to a depth.  Pure numpy over the accel's
arrays (core.accel.layout), shallowest boxes first.

``Boxes`` fields, one row per box, n <= max_boxes:

- ``box``     float64 (n, 6): lo xyz, hi xyz
- ``index``   int64 (n,): the grid (``grid_box`` row) or BVH node (``node_box`` row)
- ``depth``   int64 (n,): nesting from the root (0): the parent grids above a
  grid (a grid's parent is the grid whose voxels list it, ``items`` < 0), or
  a BVH node's depth in the tree
- ``level``   int64 (n,): ``grid_level`` (0 local grid, k >= 1 subvoxel grid
  k levels below its local grid); a BVH node's depth again
- ``res``     int64 (n, 3): ``grid_res``; zeros for BVH nodes
- ``total``   boxes the accel has (every grid; the BVH's nodes down to ``bvh_depth``)
- ``truncated`` True when rows past ``max_boxes`` were left out (the deepest ones)
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from core.accel.layout import KIND_BVH, KIND_GRID, STACK, AccelArrays

MAX_BOXES = 20_000  #: default bound on the boxes returned: about 1.5 MB of JSON
BVH_DEPTH = 10  #: default depth of the BVH nodes returned (2**11 - 1 nodes at most)
MAX_BVH_DEPTH = STACK  #: no BVH node is deeper (the build keeps every leaf above the traversal stack)


class Boxes(NamedTuple):
    box: np.ndarray
    index: np.ndarray
    depth: np.ndarray
    level: np.ndarray
    res: np.ndarray
    total: int
    truncated: bool


def grid_parents(accel: AccelArrays) -> np.ndarray:
    """int64 (G,): the grid whose voxels list grid g (-1 for the root, grid 0)."""
    G = len(accel.grid_res)
    nvox = np.prod(accel.grid_res, axis=1)
    cell_grid = np.repeat(np.arange(G), nvox)  # voxel -> its grid
    counts = np.diff(accel.cell_start)
    item_cell = np.repeat(np.arange(len(counts)), counts)  # item slot -> its voxel
    child = accel.items < 0
    parent = np.full(G, -1, np.int64)
    parent[-(accel.items[child] + 1)] = cell_grid[item_cell[child]]
    return parent


def _depths(parent: np.ndarray) -> np.ndarray:
    """int64 (G,): steps from each grid up to the root, one numpy pass per level."""
    depth = np.zeros(len(parent), np.int64)
    up = parent.copy()
    while (alive := up >= 0).any():
        depth[alive] += 1
        up[alive] = parent[up[alive]]
    return depth


def accel_boxes(accel: AccelArrays, max_boxes: int = MAX_BOXES, bvh_depth: int = BVH_DEPTH) -> Boxes:
    """The boxes of ``accel``, shallowest first (see the module doc); empty for
    an accel without boxes (brute force)."""
    if max_boxes < 0 or bvh_depth < 0:
        raise ValueError("accel_boxes: max_boxes and bvh_depth must be >= 0")
    kind = int(accel.kind[0])
    if kind == KIND_GRID:
        G = len(accel.grid_res)
        depth = _depths(grid_parents(accel))
        order = np.argsort(depth, kind="stable")[:max_boxes]
        return Boxes(accel.grid_box[order], order.astype(np.int64), depth[order], accel.grid_level[order],
                     accel.grid_res[order], G, G > max_boxes)
    if kind == KIND_BVH:
        info = accel.node_info
        nodes, depths = [], []
        frontier = np.zeros(1 if len(info) else 0, np.int64)
        for d in range(bvh_depth + 1):  # level by level: the flattened tree's children of the frontier
            if not len(frontier):
                break
            nodes.append(frontier)
            depths.append(np.full(len(frontier), d, np.int64))
            inner = frontier[info[frontier, 0] == -1]
            frontier = np.sort(np.concatenate([inner + 1, info[inner, 1]]))
        index = np.concatenate(nodes) if nodes else np.zeros(0, np.int64)
        depth = np.concatenate(depths) if depths else np.zeros(0, np.int64)
        total = len(index)
        index, depth = index[:max_boxes], depth[:max_boxes]
        return Boxes(accel.node_box[index], index, depth, depth.copy(), np.zeros((len(index), 3), np.int64),
                     total, total > max_boxes)
    return Boxes(np.zeros((0, 6)), *(np.zeros(0, np.int64),) * 3, np.zeros((0, 3), np.int64), 0, False)
