"""Kernel of the adaptive-grid construction, step 4 (first half): Goldsmith &
Salmon's insertion connects the merged boxes into a tree, each box inserted
where the tree's cost grows least.  ``_collapse`` then turns the tree into
the grid hierarchy (Eq. 3).

Boxes are float64 (k, 6): lo x, y, z, hi x, y, z; areas are ``_merge``'s half
surface areas.  No recursion: a box walks down from the root in a loop.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from core._jit import JIT
from core.accel._merge import half_area, union_half_area


@njit(**JIT)
def goldsmith_salmon(cbox, order, root_box):
    """Insert the boxes cbox (K, 6) in ``order`` (decreasing area) into a tree
    under a root of box root_box, each where Goldsmith & Salmon's cost (area of
    a node times its children, summed) grows least:

    - as a new child of node N: + A(N);
    - paired with a leaf child C under a new inner node: + 2 A(C u O);
    - inside an inner child C: + (A(C u O) - A(C)) * children(C) + A(C u O),
      the enlargement charged to C's children plus the least it costs there.

    Returns (n, box (2K+1, 6), parent, first_child, next_sibling, leaf) with
    node 0 the root; leaf[v] is the cbox row of a leaf node, -1 for inner nodes.
    """
    kk = order.shape[0]
    cap = 2 * kk + 1
    nbox = np.empty((cap, 6))
    parent = np.full(cap, -1, np.int64)
    first = np.full(cap, -1, np.int64)
    nxt = np.full(cap, -1, np.int64)
    nch = np.zeros(cap, np.int64)
    leaf = np.full(cap, -1, np.int64)
    nbox[0] = root_box
    n = 1
    for idx in order:
        b = cbox[idx]
        node = 0
        while True:
            for c in range(3):
                nbox[node, c] = min(nbox[node, c], b[c])
                nbox[node, 3 + c] = max(nbox[node, 3 + c], b[3 + c])
            best_cost = half_area(nbox[node])
            best_child = -1
            best_prev = -1
            prev = -1
            ch = first[node]
            while ch >= 0:
                au = union_half_area(nbox[ch], b)
                if leaf[ch] >= 0:
                    cost = 2.0 * au
                else:
                    cost = (au - half_area(nbox[ch])) * nch[ch] + au
                if cost < best_cost:
                    best_cost = cost
                    best_child = ch
                    best_prev = prev
                prev = ch
                ch = nxt[ch]
            if best_child < 0:
                # Add as a new child of node.
                v = n
                n += 1
                nbox[v] = b
                leaf[v] = idx
                parent[v] = node
                nxt[v] = first[node]
                first[node] = v
                nch[node] += 1
                break
            if leaf[best_child] >= 0:
                # Pair with the leaf under a new inner node in its place.
                p = n
                v = n + 1
                n += 2
                for c in range(3):
                    nbox[p, c] = min(nbox[best_child, c], b[c])
                    nbox[p, 3 + c] = max(nbox[best_child, 3 + c], b[3 + c])
                parent[p] = node
                nxt[p] = nxt[best_child]
                if best_prev < 0:
                    first[node] = p
                else:
                    nxt[best_prev] = p
                nbox[v] = b
                leaf[v] = idx
                parent[v] = p
                parent[best_child] = p
                first[p] = v
                nxt[v] = best_child
                nxt[best_child] = -1
                nch[p] = 2
                break
            node = best_child
    return n, nbox, parent, first, nxt, leaf
