"""Kernels of the adaptive-grid construction, steps 2-3: box merging by
spatial locality (Eq. 1, 2), for the start boxes and again with the
orphanage box; and the box measure every step uses.

Boxes are float64 (k, 6) arrays: lo x, y, z, hi x, y, z.  Every area of the
construction is the half surface area x1*x2 + (x1 + x2)*x3 of this module
(``half_area``), so the ratios of Eq. 1-3 are those of the paper.  Step 4's
hierarchy is in ``_insertion`` (Goldsmith & Salmon) and ``_collapse``
(Eq. 3).  Nothing in this module recurses or allocates per box pair.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from core._jit import JIT

#: Sorted-order neighbours each box compares itself with (both sides), as in
#: parallel locally-ordered clustering (PLOC).  Wider finds more pairs per pass
#: but costs linearly more.
MERGE_RADIUS = 16


@njit(**JIT)
def half_area(b):
    """Half surface area of one box b (6,)."""
    x = b[3] - b[0]
    y = b[4] - b[1]
    z = b[5] - b[2]
    return x * y + (x + y) * z


@njit(**JIT)
def union_half_area(a, b):
    """Half surface area of the union of boxes a, b (6,)."""
    x = max(a[3], b[3]) - min(a[0], b[0])
    y = max(a[4], b[4]) - min(a[1], b[1])
    z = max(a[5], b[5]) - min(a[2], b[2])
    return x * y + (x + y) * z


@njit(**JIT)
def half_areas(box):
    """float64 (k,): half surface areas of box (k, 6)."""
    out = np.empty(box.shape[0])
    for i in range(box.shape[0]):
        out[i] = half_area(box[i])
    return out


@njit(**JIT)
def _spread_bits(v):
    # 21 bits -> every third bit of 63, the classic magic-number expansion.
    v = v & np.uint64(0x1FFFFF)
    v = (v | (v << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
    v = (v | (v << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
    v = (v | (v << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
    v = (v | (v << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
    v = (v | (v << np.uint64(2))) & np.uint64(0x1249249249249249)
    return v


@njit(**JIT)
def morton_codes(box, root):
    """uint64 (k,): 63-bit Morton codes of the centres of box (k, 6) within root (6,)."""
    k = box.shape[0]
    codes = np.empty(k, np.uint64)
    scale = np.empty(3)
    for a in range(3):
        ext = root[3 + a] - root[a]
        scale[a] = 2097151.0 / ext if ext > 0.0 else 0.0
    for i in range(k):
        code = np.uint64(0)
        for a in range(3):
            c = 0.5 * (box[i, a] + box[i, 3 + a])
            q = (c - root[a]) * scale[a]
            q = min(max(q, 0.0), 2097151.0)
            code |= _spread_bits(np.uint64(q)) << np.uint64(a)
        codes[i] = code
    return codes


@njit(**JIT)
def may_merge(a, a1, a2, c1, c2, f, amax, by_density):
    """Whether two boxes of half areas a1, a2 holding c1, c2 primitives, whose
    union has half area a, merge: Eq. 2 (a < amax) and Eq. 1 (a < f (a1 + a2)),
    and, where by_density > 0, a density form of Eq. 1: the union keeps more
    than 1/by_density of the denser box's primitives per area,
    max(c1 / a1, c2 / a2) * a < by_density (c1 + c2) (core.accel.adaptive
    passes f^2).  It stops a dense cluster from being swallowed by a big
    sparse box that contains it (Eq. 1 alone passes any small box inside a
    large one, ratio < 1), since a grid over the union would size its voxels
    for the sparse box.  Zero-area boxes merge only by Eq. 1."""
    if not (a < amax and a < f * (a1 + a2)):
        return False
    if by_density > 0.0:
        c = by_density * (c1 + c2)
        # A box of zero area (a point, an axis-parallel segment) has no density to keep.
        return (a1 <= 0.0 or c1 * a < c * a1) and (a2 <= 0.0 or c2 * a < c * a2)
    return True


@njit(**JIT)
def best_neighbours(order, box, area, count, radius, f, amax, by_density):
    """For every box, the partner within ``radius`` places of it in ``order``
    that it may merge with (``may_merge``: Eq. 1 and 2, with ``by_density``
    Eq. 1 on primitive densities too; count int64 (k,) the boxes' primitives)
    at the least ratio A / (A1 + A2); ties go to the lower index.

    Returns (best int64 (k,), -1 where none; ratio float64 (k,), inf where none).
    """
    k = order.shape[0]
    best = np.full(k, -1, np.int64)
    ratio = np.full(k, np.inf)
    for p in range(k):
        i = order[p]
        for q in range(p + 1, min(k, p + radius + 1)):
            j = order[q]
            a = union_half_area(box[i], box[j])
            s = area[i] + area[j]
            if may_merge(a, area[i], area[j], count[i], count[j], f, amax, by_density):
                d = a / s
                if d < ratio[i] or (d == ratio[i] and j < best[i]):
                    ratio[i] = d
                    best[i] = j
                if d < ratio[j] or (d == ratio[j] and i < best[j]):
                    ratio[j] = d
                    best[j] = i
    return best, ratio


@njit(**JIT)
def _find(root, i):
    r = i
    while root[r] != r:
        r = root[r]
    while root[i] != r:  # path compression keeps later finds O(1)
        nxt = root[i]
        root[i] = r
        i = nxt
    return r


@njit(**JIT)
def merge_pass(best, ratio, box, area, count, f, amax, by_density):
    """Merge along the candidate edges (i, best[i]) in increasing ratio,
    re-checking ``may_merge`` on the boxes as they grow, so a box may absorb
    several neighbours in one pass and every accepted merge obeys the rule.

    Returns (merges, remap int64 (k,) old box -> new box, new box (k', 6),
    new area (k',), new count (k',)).  Surviving boxes keep their relative order.
    box, area and count are worked on in place (their rows of merged-away
    boxes are left stale): pass arrays the caller owns.
    """
    k = best.shape[0]
    root = np.arange(k)
    edges = ratio_order(ratio)
    merges = 0
    for e in edges:
        if best[e] < 0:
            break
        a = _find(root, e)
        b = _find(root, best[e])
        if a == b:
            continue
        u = union_half_area(box[a], box[b])
        if may_merge(u, area[a], area[b], count[a], count[b], f, amax, by_density):
            if b < a:
                a, b = b, a
            root[b] = a
            for c in range(3):
                box[a, c] = min(box[a, c], box[b, c])
                box[a, 3 + c] = max(box[a, 3 + c], box[b, 3 + c])
            area[a] = u
            count[a] += count[b]
            merges += 1
    newid = np.full(k, -1, np.int64)
    n = 0
    for i in range(k):
        if _find(root, i) == i:
            newid[i] = n
            n += 1
    remap = np.empty(k, np.int64)
    nbox = np.empty((n, 6))
    narea = np.empty(n)
    ncount = np.empty(n, np.int64)
    for i in range(k):
        r = newid[_find(root, i)]
        remap[i] = r
        if newid[i] >= 0:
            nbox[r] = box[i]
            narea[r] = area[i]
            ncount[r] = count[i]
    return merges, remap, nbox, narea, ncount


@njit(**JIT)
def ratio_order(ratio):
    """int64 (k,): the stable argsort of ``best_neighbours``' ratios, which
    are >= 0 or inf (never NaN: it divides only where Eq. 1 holds, so A1 + A2
    > 0).  Such floats order as their bit patterns do (+ 0.0 turns a -0.0
    into 0.0), so the radix sort of those is their sort."""
    return radix_argsort((ratio + 0.0).view(np.uint64))


@njit(**JIT)
def radix_argsort(keys):
    """int64 (k,): the stable argsort of uint64 ``keys`` (k,), the order
    ``np.argsort(keys, kind="stable")`` gives: an LSD radix sort, a byte a
    pass, the keys moving with their indices; a byte every key shares is
    skipped.  On the 1.6M-triangle teapot's first merge pass it sorts the
    1,637,408 edges in 0.07 s, where numba's mergesort took 0.16 s."""
    n = keys.shape[0]
    idx = np.arange(n)
    if n == 0:
        return idx
    counts = np.zeros((8, 256), np.int64)
    byte = np.uint64(255)
    for i in range(n):
        key = keys[i]
        for b in range(8):
            counts[b, (key >> np.uint64(8 * b)) & byte] += 1
    key_now = keys.copy()
    idx_next = np.empty(n, np.int64)
    key_next = np.empty(n, np.uint64)
    for b in range(8):
        shift = np.uint64(8 * b)
        c = counts[b]
        if c[(key_now[0] >> shift) & byte] == n:
            continue
        start = 0
        for d in range(256):
            start, c[d] = start + c[d], start
        for i in range(n):
            key = key_now[i]
            d = (key >> shift) & byte
            p = c[d]
            key_next[p] = key
            idx_next[p] = idx[i]
            c[d] = p + 1
        key_now, key_next = key_next, key_now
        idx, idx_next = idx_next, idx
    return idx


@njit(**JIT)
def box_union_by_label(label, prim_box, k):
    """float64 (k, 6): bounding box of the prim_box rows carrying each label in [0, k)."""
    out = np.empty((k, 6))
    for j in range(k):
        for a in range(3):
            out[j, a] = np.inf
            out[j, 3 + a] = -np.inf
    for i in range(label.shape[0]):
        j = label[i]
        for a in range(3):
            out[j, a] = min(out[j, a], prim_box[i, a])
            out[j, 3 + a] = max(out[j, 3 + a], prim_box[i, 3 + a])
    return out
