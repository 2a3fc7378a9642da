"""Binned-SAH bounding volume hierarchy: the comparator for the grids.

Built as pbrt's BVHAggregate is (binned SAH over centroids on the axis of
largest centroid extent, then flattened depth-first into linear nodes), but
in one iterative numba kernel that writes the flat arrays directly.  Traversal
uses the same primitive tests, box test and statistics as every other
accel (core.accel._bvh_kernels.bvh_traverse via core.accel._traverse).

Encoding (core.accel.layout): ``node_box`` float64 (N, 6); ``node_info`` int64
(N, 3), an inner node is (-1, right child, split axis) with its left child the
next node, a leaf is (first, count, 0) over ``node_prims[first:first+count]``
(global primitive indices); node 0 is the root.  An empty scene is one leaf of
no primitives.
"""

from __future__ import annotations

import numpy as np

from core.accel._bvh_kernels import MAX_LEAF, build_kernel
from core.accel._robust import pad_of
from core.accel.layout import KIND_BVH, STACK, AccelArrays, make_accel
from core.accel.params import Number, Whole, checked

def build(scene, *, leaf_size: int = 4, bins: int = 16, traversal_cost: float = 0.5, cancelled=None):
    """Build a binned-SAH BVH over ``scene``; returns (AccelArrays, stats dict).
    The tree is one kernel call, so ``cancelled`` (core.accel.factory.BUILD_HOOKS)
    goes unused here: build_accel asks it before and after.

    - ``leaf_size``: a node of at most this many primitives becomes a leaf.
    - ``bins``: SAH buckets along the split axis (pbrt uses 12; 16 here).
    - ``traversal_cost``: cost of visiting a node relative to one primitive
      test, pbrt's 1/2.  A larger node becomes a leaf when no split beats
      ``count`` (and it holds at most MAX_LEAF primitives): the SAH
      cost of a split is ``traversal_cost + (N_L A_L + N_R A_R) / A``.

    stats: nodes, leaves, max_depth, max_leaf, mean_leaf, sah_cost (the tree's
    expected cost per ray under the SAH's own model), memory_bytes.
    """
    p = check_params(leaf_size=leaf_size, bins=bins, traversal_cost=traversal_cost)
    leaf_size, bins, traversal_cost = p["leaf_size"], p["bins"], p["traversal_cost"]
    bounds = np.ascontiguousarray(scene.prim_bounds(), dtype=np.float64)
    node_box, node_info, node_prims, max_depth = build_kernel(
        bounds, leaf_size, bins, float(traversal_cost), STACK - 1
    )
    if len(bounds):
        # Every node box grows by the padding rule of core.accel._robust, so a
        # box test never loses a hit the primitive test would report; no voxel
        # arithmetic here, so only the coordinate term (extent 0).
        pad = pad_of(0.0, float(np.abs(bounds).max()))
        node_box[:, :3] -= pad
        node_box[:, 3:] += pad
    accel = make_accel(KIND_BVH, node_box=node_box, node_info=node_info, node_prims=node_prims)
    stats = bvh_stats(accel, traversal_cost=float(traversal_cost), max_depth=int(max_depth))
    stats["memory_bytes"] = int(sum(a.nbytes for a in accel))
    return accel, stats


def bvh_stats(accel: AccelArrays, *, traversal_cost: float = 0.5, max_depth: int | None = None) -> dict:
    """Shape of a built BVH: node and leaf counts, depth, leaf sizes, SAH cost."""
    info = accel.node_info
    box = accel.node_box
    leaf = info[:, 0] >= 0
    counts = info[leaf, 1]
    ext = box[:, 3:] - box[:, :3]
    area = 2.0 * (ext[:, 0] * ext[:, 1] + ext[:, 1] * ext[:, 2] + ext[:, 2] * ext[:, 0])
    root = area[0] if len(area) and area[0] > 0 else 1.0
    sah = float((traversal_cost * area[~leaf].sum() + (area[leaf] * counts).sum()) / root)
    if max_depth is None:
        max_depth = int(node_depths(accel).max()) if len(info) else 0
    return {
        "nodes": int(len(info)),
        "leaves": int(leaf.sum()),
        "max_depth": int(max_depth),
        "max_leaf": int(counts.max()) if len(counts) else 0,
        "mean_leaf": float(counts.mean()) if len(counts) else 0.0,
        "sah_cost": sah,
    }


def node_depths(accel: AccelArrays) -> np.ndarray:
    """int64 (N,): depth of every node (root 0), from the flat encoding."""
    info = accel.node_info
    depth = np.zeros(len(info), np.int64)
    for i in range(len(info)):
        if info[i, 0] < 0:
            depth[i + 1] = depth[i] + 1
            depth[info[i, 1]] = depth[i] + 1
    return depth


def check_bvh(accel: AccelArrays, prim_bounds: np.ndarray) -> None:
    """Check the encoding's invariants against the primitive boxes (n, 6);
    raise AssertionError naming the first broken one.

    Every primitive in exactly one leaf, leaves tile ``node_prims`` without
    gaps, children follow their parent (depth-first), every child box inside
    its parent's, every primitive box inside its leaf's, depth < STACK.
    """
    info, box, prims = accel.node_info, accel.node_box, accel.node_prims
    n = len(prim_bounds)
    assert int(accel.kind[0]) == KIND_BVH, "kind is not KIND_BVH"
    assert len(info) >= 1 and len(box) == len(info), "node arrays must hold the root"
    assert np.array_equal(np.sort(prims), np.arange(n)), "node_prims is not a permutation of the primitives"
    seen = np.zeros(len(info), np.int64)
    seen[0] = 1
    covered = 0
    for i in range(len(info)):
        first, second, axis = (int(v) for v in info[i])
        if first < 0:
            assert i + 1 < len(info) and i + 1 < second < len(info), f"node {i}: children out of order"
            assert 0 <= axis < 3, f"node {i}: split axis {axis}"
            for c in (i + 1, second):
                seen[c] += 1
                assert np.all(box[c, :3] >= box[i, :3]) and np.all(box[c, 3:] <= box[i, 3:]), (
                    f"node {c} sticks out of its parent {i}"
                )
        else:
            assert first == covered, f"leaf {i} starts at {first}, expected {covered} (depth-first order)"
            covered += second
            b = prim_bounds[prims[first:first + second]]
            assert np.all(b[:, :3] >= box[i, :3]) and np.all(b[:, 3:] <= box[i, 3:]), (
                f"a primitive of leaf {i} sticks out of its box"
            )
    assert covered == n, f"leaves cover {covered} of {n} primitives"
    assert np.all(seen == 1), "some node is not reached exactly once from the root"
    assert node_depths(accel).max() < STACK, "deeper than the traversal stack"


#: Most SAH buckets: past a few dozen the split found no longer improves, and
#: the binning pass costs bins x nodes (2e6 took a minute).
MAX_BINS = 1024


#: What each parameter of ``build`` accepts (core.accel.params); its defaults are build's.
PARAMS = {
    "leaf_size": Whole("primitives per leaf", 1, MAX_LEAF),
    "bins": Whole("SAH buckets", 2, MAX_BINS),
    "traversal_cost": Number("a node visit's cost", ge=0, le=1e6, note="in primitive tests"),
}


def check_params(**params) -> dict:
    """Every parameter of ``build``, checked and normalised by PARAMS."""
    return checked("bvh", PARAMS, params)
