"""BVH kernels: the binned-SAH build and the traversal (nearest hit, or any
hit with its ``shadow`` flag).

The encoding they produce and read is core.accel.layout's (node_box,
node_info, node_prims; depth-first, left child next, node 0 the root).  The
facade is core.accel.bvh; the shared dispatch core.accel._traverse calls
``bvh_traverse`` for accels of kind KIND_BVH.  The box test and the successor
function are core.accel._robust's, as for every accel.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from core._jit import INLINE, JIT
from core.accel._prims import hit_prim_pre, prim_kind, woop_setup
from core.accel._robust import near_planes, next_up, slab_planes
from core.accel.layout import STAT_QUERIES, STAT_STEPS, STAT_TESTS_TRI

#: A node with more primitives than this is split even where the SAH prefers a
#: leaf (pbrt-v3's cap), so heavily overlapping clusters cannot make one leaf of
#: thousands.
MAX_LEAF = 255


# ---------------------------------------------------------------------------
# Build
# ---------------------------------------------------------------------------


@njit(**JIT)
def _ceil_log2(n):
    k = 0
    p = 1
    while p < n:
        p *= 2
        k += 1
    return k


@njit(**JIT)
def _bin_of(c, cmin, scale, bins):
    b = int((c - cmin) * scale)
    if b >= bins:
        b = bins - 1
    return b


@njit(**JIT)
def _area(lo0, lo1, lo2, hi0, hi1, hi2):
    ex = hi0 - lo0
    ey = hi1 - lo1
    ez = hi2 - lo2
    return 2.0 * (ex * ey + ey * ez + ez * ex)


@njit(**JIT)
def build_kernel(bounds, leaf_size, bins, traversal_cost, depth_limit):
    """Binned-SAH BVH over primitive boxes, flattened depth-first.

    bounds float64 (n, 6) (lo xyz, hi xyz per primitive).  Returns node_box
    float64 (N, 6), node_info int64 (N, 3), node_prims int64 (n,) and the
    deepest leaf's depth (root 0).  ``depth_limit`` bounds that depth: a node
    whose subtree could otherwise go deeper is split at the centroid median,
    which halves it.  An empty input gives one empty leaf.
    """
    n = bounds.shape[0]
    cent = np.empty((n, 3))
    for i in range(n):
        for k in range(3):
            cent[i, k] = 0.5 * (bounds[i, k] + bounds[i, k + 3])
    order = np.arange(n)
    max_nodes = max(2 * n - 1, 1)
    node_box = np.zeros((max_nodes, 6))
    node_info = np.zeros((max_nodes, 3), np.int64)

    # Pending right subtrees: (start, end, parent, depth).  At most one per
    # level is pending, so depth_limit + 2 rows suffice.
    work = np.empty((depth_limit + 2, 4), np.int64)
    bin_count = np.empty(bins, np.int64)
    bin_box = np.empty((bins, 6))
    right_area = np.empty(bins)
    right_count = np.empty(bins, np.int64)

    work[0, 0] = 0
    work[0, 1] = n
    work[0, 2] = -1
    work[0, 3] = 0
    top = 1
    n_nodes = 0
    max_depth = 0
    while top > 0:
        top -= 1
        s = work[top, 0]
        e = work[top, 1]
        parent = work[top, 2]
        depth = work[top, 3]
        node = n_nodes
        n_nodes += 1
        if parent >= 0:
            node_info[parent, 1] = node
        if depth > max_depth:
            max_depth = depth
        count = e - s

        # -- Bounds of the node and of its centroids --------------------------
        lo0 = lo1 = lo2 = np.inf
        hi0 = hi1 = hi2 = -np.inf
        c_lo = np.full(3, np.inf)
        c_hi = np.full(3, -np.inf)
        for j in range(s, e):
            p = order[j]
            lo0 = min(lo0, bounds[p, 0])
            lo1 = min(lo1, bounds[p, 1])
            lo2 = min(lo2, bounds[p, 2])
            hi0 = max(hi0, bounds[p, 3])
            hi1 = max(hi1, bounds[p, 4])
            hi2 = max(hi2, bounds[p, 5])
            for k in range(3):
                c_lo[k] = min(c_lo[k], cent[p, k])
                c_hi[k] = max(c_hi[k], cent[p, k])
        if count > 0:
            node_box[node, 0] = lo0
            node_box[node, 1] = lo1
            node_box[node, 2] = lo2
            node_box[node, 3] = hi0
            node_box[node, 4] = hi1
            node_box[node, 5] = hi2

        # -- Leaf, or which axis to split -------------------------------------
        axis = 0
        for k in range(1, 3):
            if c_hi[k] - c_lo[k] > c_hi[axis] - c_lo[axis]:
                axis = k
        extent = c_hi[axis] - c_lo[axis] if count > 0 else 0.0
        # Coincident centroids cannot be separated by any plane: a leaf.
        if count <= leaf_size or not extent > 0.0:
            node_info[node, 0] = s
            node_info[node, 1] = count
            node_info[node, 2] = 0
            continue

        mid = -1
        if depth + _ceil_log2(count) >= depth_limit:
            # -- Median split: keeps the depth inside the traversal stack -----
            keys = np.empty(count)
            for j in range(count):
                keys[j] = cent[order[s + j], axis]
            idx = np.argsort(keys, kind="mergesort")
            seg = order[s:e].copy()
            for j in range(count):
                order[s + j] = seg[idx[j]]
            mid = s + count // 2
        else:
            # -- Bin the centroids along the axis -----------------------------
            cmin = c_lo[axis]
            scale = bins / extent
            for b in range(bins):
                bin_count[b] = 0
                for k in range(3):
                    bin_box[b, k] = np.inf
                    bin_box[b, k + 3] = -np.inf
            for j in range(s, e):
                p = order[j]
                b = _bin_of(cent[p, axis], cmin, scale, bins)
                bin_count[b] += 1
                for k in range(3):
                    bin_box[b, k] = min(bin_box[b, k], bounds[p, k])
                    bin_box[b, k + 3] = max(bin_box[b, k + 3], bounds[p, k + 3])

            # -- Sweep: cost of cutting after bin b, for b in [0, bins - 2] ---
            a0 = a1 = a2 = np.inf
            b0 = b1 = b2 = -np.inf
            cnt = 0
            for b in range(bins - 1, 0, -1):
                cnt += bin_count[b]
                a0 = min(a0, bin_box[b, 0])
                a1 = min(a1, bin_box[b, 1])
                a2 = min(a2, bin_box[b, 2])
                b0 = max(b0, bin_box[b, 3])
                b1 = max(b1, bin_box[b, 4])
                b2 = max(b2, bin_box[b, 5])
                right_count[b - 1] = cnt
                right_area[b - 1] = _area(a0, a1, a2, b0, b1, b2) if cnt > 0 else 0.0
            node_area = _area(lo0, lo1, lo2, hi0, hi1, hi2)
            # A box flat in two axes has no area; cost by counts alone then.
            inv_area = 1.0 / node_area if node_area > 0.0 else 0.0
            a0 = a1 = a2 = np.inf
            b0 = b1 = b2 = -np.inf
            cnt = 0
            best = -1
            best_cost = np.inf
            for b in range(bins - 1):
                cnt += bin_count[b]
                a0 = min(a0, bin_box[b, 0])
                a1 = min(a1, bin_box[b, 1])
                a2 = min(a2, bin_box[b, 2])
                b0 = max(b0, bin_box[b, 3])
                b1 = max(b1, bin_box[b, 4])
                b2 = max(b2, bin_box[b, 5])
                rc = right_count[b]
                if cnt == 0 or rc == 0:
                    continue
                if inv_area > 0.0:
                    cost = traversal_cost + (cnt * _area(a0, a1, a2, b0, b1, b2) + rc * right_area[b]) * inv_area
                else:
                    cost = traversal_cost + count
                if cost < best_cost:
                    best_cost = cost
                    best = b
            # The extremes fall in bins 0 and bins - 1, so some cut has both
            # sides non-empty and best >= 0.
            if best_cost >= count and count <= MAX_LEAF:
                node_info[node, 0] = s
                node_info[node, 1] = count
                node_info[node, 2] = 0
                continue

            # -- Partition order[s:e] by side of the cut ----------------------
            i = s
            j = e - 1
            while i <= j:
                if _bin_of(cent[order[i], axis], cmin, scale, bins) <= best:
                    i += 1
                else:
                    t = order[i]
                    order[i] = order[j]
                    order[j] = t
                    j -= 1
            mid = i

        # -- Inner node: left child is the next node, right child patched -----
        node_info[node, 0] = -1
        node_info[node, 1] = -1
        node_info[node, 2] = axis
        work[top, 0] = mid
        work[top, 1] = e
        work[top, 2] = node
        work[top, 3] = depth + 1
        work[top + 1, 0] = s
        work[top + 1, 1] = mid
        work[top + 1, 2] = -1
        work[top + 1, 3] = depth + 1
        top += 2
    return node_box[:n_nodes].copy(), node_info[:n_nodes].copy(), order, max_depth


# ---------------------------------------------------------------------------
# Traversal
# ---------------------------------------------------------------------------


@njit(**INLINE)
def bvh_traverse(geom, acc, scratch, ox, oy, oz, dx, dy, dz, tmin, tmax, shadow):
    """Nearest hit in (tmin, tmax) through the BVH: (t float64, prim int64),
    (inf, -1) on a miss.  prim is the global primitive index; among hits at the
    same t the smaller index wins, as in brute force.  With ``shadow`` true it
    returns at the first hit found (any hit, for shadow rays).

    The node stack is ``scratch.istack[:, 0]``; the build keeps every leaf at
    depth < STACK, which bounds the pushes.
    """
    counters = scratch.counters
    counters[STAT_QUERIES] += 1
    scratch.ray_id[0] += 1
    node_box = acc.node_box
    node_info = acc.node_info
    node_prims = acc.node_prims
    stack = scratch.istack
    ix = 1.0 / dx
    iy = 1.0 / dy
    iz = 1.0 / dz
    neg_x = ix < 0.0
    neg_y = iy < 0.0
    neg_z = iz < 0.0
    nx, ny, nz = near_planes(ix, iy, iz)
    w = woop_setup(ox, oy, oz, dx, dy, dz)

    best_t = tmax
    best_p = -1
    sp = 0
    node = 0
    while True:
        # -- Check ray against the node's box -------------------------------
        # best_t itself stays inside the interval: a primitive at the same t
        # with a smaller index must still be found.
        ok, _, _ = slab_planes(node_box, node, nx, ny, nz, ox, oy, oz, ix, iy, iz, tmin, best_t)
        if ok:
            counters[STAT_STEPS] += 1
            first = node_info[node, 0]
            if first >= 0:
                # -- Leaf: test its primitives ----------------------------------
                for j in range(first, first + node_info[node, 1]):
                    p = node_prims[j]
                    counters[STAT_TESTS_TRI + prim_kind(geom, p)] += 1
                    # Past best_t (inclusive) so that a tie reaches the index rule.
                    limit = next_up(best_t) if best_p >= 0 else tmax
                    t = hit_prim_pre(geom, p, ox, oy, oz, dx, dy, dz, w, tmin, limit)
                    if t < np.inf and (best_p < 0 or t < best_t or (t == best_t and p < best_p)):
                        best_t = t
                        best_p = p
                        if shadow:
                            return best_t, best_p
            else:
                # -- Inner node: near child now, far child on the stack ---------
                axis = node_info[node, 2]
                neg = neg_x if axis == 0 else (neg_y if axis == 1 else neg_z)
                if neg:
                    stack[sp, 0] = node + 1
                    node = node_info[node, 1]
                else:
                    stack[sp, 0] = node_info[node, 1]
                    node = node + 1
                sp += 1
                continue
        if sp == 0:
            break
        sp -= 1
        node = stack[sp, 0]
    if best_p < 0:
        return np.inf, -1
    return best_t, best_p
