"""Kernel of the adaptive-grid construction, step 4 (second half): the Eq. 3
collapse turns Goldsmith & Salmon's tree (``_insertion``) into the grid
hierarchy, merging a child not sufficiently smaller than its parent, then
every underpopulated grid, into the parent.

Boxes are float64 (k, 6): lo x, y, z, hi x, y, z; areas are ``_merge``'s half
surface areas.  No recursion: a breadth-first queue and a work stack.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from core._jit import JIT
from core.accel._merge import half_area


@njit(**JIT)
def collapse(n, nbox, first, nxt, leaf, ccount, m):
    """Turn the Goldsmith & Salmon tree into the grid hierarchy (Eq. 3):
    walking down from the root, a child whose area exceeds m times its
    parent's (not sufficiently smaller) is merged into the parent: a leaf's
    primitives become the parent's, an inner node's children are examined
    against the parent in its place.  Then, bottom-up, a grid holding at most
    one item (primitive or child grid) is underpopulated and merged into its
    parent.

    ccount int64 (K,): primitives of each leaf box.
    Returns (gparent int64 (n,), -1 for the root, -2 for nodes that are no
    grid; owner int64 (K,): the node whose grid lists each leaf box's
    primitives; order int64 (g,): the grids, breadth-first from the root).
    """
    kk = ccount.shape[0]
    owner = np.full(kk, -1, np.int64)
    gparent = np.full(n, -2, np.int64)
    gparent[0] = -1
    queue = np.empty(n, np.int64)
    queue[0] = 0
    qn = 1
    work = np.empty(n, np.int64)
    qi = 0
    while qi < qn:
        g = queue[qi]
        qi += 1
        if leaf[g] >= 0:
            owner[leaf[g]] = g
        lim = m * half_area(nbox[g])
        wn = 0
        ch = first[g]
        while ch >= 0:
            work[wn] = ch
            wn += 1
            ch = nxt[ch]
        while wn > 0:
            wn -= 1
            c = work[wn]
            if half_area(nbox[c]) > lim:
                if leaf[c] >= 0:
                    owner[leaf[c]] = g
                else:
                    ch = first[c]
                    while ch >= 0:
                        work[wn] = ch
                        wn += 1
                        ch = nxt[ch]
            else:
                gparent[c] = g
                queue[qn] = c
                qn += 1
    # Underpopulated grids, children before parents (reverse breadth-first).
    items = np.zeros(n, np.int64)
    for j in range(kk):
        if owner[j] >= 0:
            items[owner[j]] += ccount[j]
    for i in range(1, qn):
        items[gparent[queue[i]]] += 1
    alias = np.arange(n)
    for i in range(qn - 1, 0, -1):
        g = queue[i]
        if items[g] <= 1:
            p = gparent[g]
            items[p] += items[g] - 1
            alias[g] = p
            gparent[g] = -2
    # Resolve the merged grids to the grid that took their content.
    for i in range(qn):
        g = queue[i]
        a = g
        while alias[a] != a:
            a = alias[a]
        alias[g] = a
    for j in range(kk):
        if owner[j] >= 0:
            owner[j] = alias[owner[j]]
    ng = 0
    for i in range(qn):
        g = queue[i]
        if gparent[g] != -2:
            if gparent[g] >= 0:
                gparent[g] = alias[gparent[g]]
            ng += 1
    out = np.empty(ng, np.int64)
    ng = 0
    for i in range(qn):
        g = queue[i]
        if gparent[g] != -2:
            out[ng] = g
            ng += 1
    return gparent, owner, out
