"""Triangulation of planar simple polygons, convex or not.

A polygon with k vertices becomes exactly k - 2 triangles, given as index
triples into its vertex loop, each in the loop's orientation.  Ear clipping
runs in the polygon's best-fit plane: Newell's normal picks the dominant axis,
which is dropped to project to 2-D.  Collinear vertices are never clipped as
ears while a proper ear exists, so they end up as corners of non-degenerate
triangles; only a polygon with no area left (all points collinear, zero-width
spikes) yields zero-area triangles, which the readers drop and count.

For k > 3 the result does not depend on where the loop starts: clipping
begins at the lexicographically smallest vertex.  A triangle comes back as
itself, (0, 1, 2).  ``write_nff`` relies on that to write a
triangulated polygon back as its outline and read the same triangles again.

O(k^2) per polygon, fine for the few-hundred-vertex outlines of the SPD gears.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from core._jit import JIT

#: A triangle is degenerate when twice its area is at most this fraction of its
#: longest edge squared (its height is ~0 relative to its size).  Shared by the
#: ear test and the readers' zero-area check so that both agree.
DEGENERATE_EPS = 1e-12


def triangulate(vertices) -> np.ndarray:
    """Triangulate one planar polygon.

    ``vertices``: float (k, 3), k >= 3, the outline in order (either
    orientation).  Returns int64 (k - 2, 3): indices into ``vertices``; every
    triangle keeps the loop's orientation.  Zero-area triangles can appear only
    where the polygon has no area there (see the module docstring).
    """
    v = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64))
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 3:
        raise ValueError(f"a polygon needs (k >= 3, 3) vertices, got shape {v.shape}")
    offsets = np.array([0, len(v)], dtype=np.int64)
    out = np.empty((len(v) - 2, 3), dtype=np.int64)
    _triangulate_polygons(v, offsets, out)
    return out


def triangulate_many(vertices, offsets) -> np.ndarray:
    """Triangulate a batch of polygons stored back to back.

    ``vertices``: float64 (N, 3); polygon p is ``vertices[offsets[p]:offsets[p+1]]``
    with ``offsets`` int64 (P + 1,), every polygon at least 3 vertices.
    Returns int64 (sum(k_p - 2), 3): *global* row indices into ``vertices``,
    the polygons' triangles in polygon order.
    """
    v = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64).reshape(-1, 3))
    off = np.ascontiguousarray(np.asarray(offsets, dtype=np.int64))
    k = np.diff(off)
    if len(off) < 1 or off[0] != 0 or off[-1] != len(v) or (len(k) and k.min() < 3):
        raise ValueError("offsets must run from 0 to len(vertices) with every polygon >= 3 vertices")
    out = np.empty((int((k - 2).sum()), 3), dtype=np.int64)
    _triangulate_polygons(v, off, out)
    return out


#: Triangles checked at once by triangle_is_degenerate: its temporaries are
#: ~7 (n, 3) float64 arrays, 1.2x the triangles themselves when taken whole.
_DEGENERATE_BLOCK = 1 << 16


def triangle_is_degenerate(tri) -> np.ndarray:
    """bool (n,): which of the triangles float (n, 3, 3) have zero area (see DEGENERATE_EPS)."""
    t = np.asarray(tri, dtype=np.float64).reshape(-1, 3, 3)
    out = np.empty(len(t), dtype=bool)
    for start in range(0, len(t), _DEGENERATE_BLOCK):
        b = t[start:start + _DEGENERATE_BLOCK]
        e0, e1, e2 = b[:, 1] - b[:, 0], b[:, 2] - b[:, 1], b[:, 0] - b[:, 2]
        area2 = np.linalg.norm(np.cross(e0, -e2), axis=1)
        longest2 = np.maximum(np.maximum((e0 * e0).sum(1), (e1 * e1).sum(1)), (e2 * e2).sum(1))
        out[start:start + len(b)] = ~(area2 > DEGENERATE_EPS * longest2)
    return out


# --------------------------------------------------------------------------- kernels


@njit(**JIT)
def _cross_along(v, a, b, c, nx, ny, nz):
    """Twice the signed area of (a, b, c) measured along the normal n."""
    ux, uy, uz = v[b, 0] - v[a, 0], v[b, 1] - v[a, 1], v[b, 2] - v[a, 2]
    wx, wy, wz = v[c, 0] - v[b, 0], v[c, 1] - v[b, 1], v[c, 2] - v[b, 2]
    return (uy * wz - uz * wy) * nx + (uz * wx - ux * wz) * ny + (ux * wy - uy * wx) * nz


@njit(**JIT)
def _d2(v, a, b):
    dx, dy, dz = v[b, 0] - v[a, 0], v[b, 1] - v[a, 1], v[b, 2] - v[a, 2]
    return dx * dx + dy * dy + dz * dz


@njit(**JIT)
def _same_point(v, a, b):
    return v[a, 0] == v[b, 0] and v[a, 1] == v[b, 1] and v[a, 2] == v[b, 2]


@njit(**JIT)
def _is_ear(v, prv, nxt, i, u_ax, v_ax, sgn, nx, ny, nz):
    """Whether the corner at i is strictly convex and no other remaining vertex
    lies inside or on the triangle (prev, i, next)."""
    p, n = prv[i], nxt[i]
    longest = max(_d2(v, p, i), max(_d2(v, i, n), _d2(v, n, p)))
    if not (_cross_along(v, p, i, n, nx, ny, nz) > DEGENERATE_EPS * longest):
        return False
    ax, ay = v[p, u_ax], v[p, v_ax]
    bx, by = v[i, u_ax], v[i, v_ax]
    cx, cy = v[n, u_ax], v[n, v_ax]
    j = nxt[n]
    while j != p:
        # Duplicates of the corners (a polygon touching itself there) do not block.
        if not (_same_point(v, j, p) or _same_point(v, j, i) or _same_point(v, j, n)):
            px, py = v[j, u_ax], v[j, v_ax]
            d0 = sgn * ((bx - ax) * (py - ay) - (by - ay) * (px - ax))
            d1 = sgn * ((cx - bx) * (py - by) - (cy - by) * (px - bx))
            d2 = sgn * ((ax - cx) * (py - cy) - (ay - cy) * (px - cx))
            if d0 >= 0.0 and d1 >= 0.0 and d2 >= 0.0:
                return False
        j = nxt[j]
    return True


@njit(**JIT)
def _triangulate_polygons(v, offsets, out):
    """Ear-clip polygons v[offsets[p]:offsets[p+1]] into out (sum(k-2), 3) of
    global vertex indices.  Scratch is sized by the largest polygon, once."""
    kmax = 3
    for p in range(len(offsets) - 1):
        kmax = max(kmax, offsets[p + 1] - offsets[p])
    prv = np.empty(kmax, dtype=np.int64)
    nxt = np.empty(kmax, dtype=np.int64)
    t = 0
    for p in range(len(offsets) - 1):
        o = offsets[p]
        k = offsets[p + 1] - o
        if k == 3:
            # a triangle is its own triangulation, vertex order kept
            out[t, 0] = o
            out[t, 1] = o + 1
            out[t, 2] = o + 2
            t += 1
            continue
        w = v[o:o + k]

        # Start at the lexicographically smallest vertex: independent of rotation.
        s = 0
        for a in range(1, k):
            if (w[a, 0] < w[s, 0] or (w[a, 0] == w[s, 0] and (w[a, 1] < w[s, 1]
                    or (w[a, 1] == w[s, 1] and w[a, 2] < w[s, 2])))):
                s = a

        # Newell's normal gives the plane and the axis to drop when projecting;
        # summed from s so that it too is independent of the loop's rotation.
        nx = ny = nz = 0.0
        for r in range(k):
            a = (s + r) % k
            b = (a + 1) % k
            nx += (w[a, 1] - w[b, 1]) * (w[a, 2] + w[b, 2])
            ny += (w[a, 2] - w[b, 2]) * (w[a, 0] + w[b, 0])
            nz += (w[a, 0] - w[b, 0]) * (w[a, 1] + w[b, 1])
        norm = np.sqrt(nx * nx + ny * ny + nz * nz)
        if norm > 0.0:
            nx, ny, nz = nx / norm, ny / norm, nz / norm
        if abs(nx) >= abs(ny) and abs(nx) >= abs(nz):
            u_ax, v_ax, sgn = 1, 2, 1.0 if nx >= 0.0 else -1.0
        elif abs(ny) >= abs(nz):
            u_ax, v_ax, sgn = 2, 0, 1.0 if ny >= 0.0 else -1.0
        else:
            u_ax, v_ax, sgn = 0, 1, 1.0 if nz >= 0.0 else -1.0

        for a in range(k):
            prv[a] = (a - 1) % k
            nxt[a] = (a + 1) % k

        # Clip ears; after a clip, re-examine the previous corner, whose angle changed.
        cur = s
        left = k
        misses = 0
        while left > 3:
            if _is_ear(w, prv, nxt, cur, u_ax, v_ax, sgn, nx, ny, nz) or misses >= left:
                if misses >= left:
                    # No proper ear (no area left, or not simple): clip the most
                    # convex corner so the count stays k - 2; zero-area results
                    # are dropped by the readers.
                    best = cur
                    bestc = -np.inf
                    j = cur
                    for _ in range(left):
                        c = _cross_along(w, prv[j], j, nxt[j], nx, ny, nz)
                        if c > bestc:
                            bestc = c
                            best = j
                        j = nxt[j]
                    cur = best
                a, b = prv[cur], nxt[cur]
                out[t, 0] = o + a
                out[t, 1] = o + cur
                out[t, 2] = o + b
                t += 1
                nxt[a] = b
                prv[b] = a
                left -= 1
                misses = 0
                cur = a
            else:
                misses += 1
                cur = nxt[cur]
        a, b = prv[cur], nxt[cur]
        out[t, 0] = o + a
        out[t, 1] = o + cur
        out[t, 2] = o + b
        t += 1
