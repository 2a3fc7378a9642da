"""Kernels (numba) of adaptive area sampling (core.render.sampling).

Kept apart from sampling.py so that editing the Python driver does not
invalidate numba's caches (core._jit drops them when a kernel module changes).

- ``_prims_points``: the primitive hit first by the eye ray of each lattice
  point: the same ray, computed by the same arithmetic, as the eye ray of
  core.render._kernels.render_points, so the id belongs to the colour traced
  there.
- ``fill_leaves``: bilinear interpolation over the squares that were not
  subdivided.
- ``adaptive_tile``: a whole tile of adaptive area sampling (the square tree
  of core.render.sampling, its traces and queries, the interpolation and
  the pixels) in one serial call that holds no interpreter lock, so tiles
  on Python threads trace side by side.
"""

from __future__ import annotations


import numpy as np
from numba import njit

from core._jit import JIT, KERNEL
from core.accel._traverse import closest_hit
from core.accel.layout import NSTATS
from core.render._kernels import _trace_points, eye_ray, tree_memory
from core.render.camera import F_EYE
from core.render.stats import NRAYS, R_EYE, R_EYE_HITS

#: Slots of ``adaptive_tile``'s ``stat`` (core.render.stats.SAMPLING_COUNTS).
LATTICE_POINTS, TRACED_POINTS, ID_QUERIES = 0, 1, 2


@njit(**KERNEL)
def _prims_points(geom, acc, scratch, snap, frame, li, lj, owned, k0, k1, prim_out, counts_row):
    """Nearest primitive (global index, -1 on a miss) into prim_out[k] of the
    eye ray of each lattice point k in [k0, k1), counted (slots R_EYE,
    R_EYE_HITS) where owned; compiled without reference counting so the
    traversal inlines into it (as core.render._kernels._trace_points)."""
    ex = frame[F_EYE]
    ey = frame[F_EYE + 1]
    ez = frame[F_EYE + 2]
    for k in range(k0, k1):
        # The same ray as render_points' eye ray (one shared function).
        dx, dy, dz, tmin = eye_ray(frame, li[k], lj[k])
        for s in range(NSTATS):
            snap[s] = scratch.counters[s]
        t, p = closest_hit(geom, acc, scratch, ex, ey, ez, dx, dy, dz, tmin, np.inf)
        prim_out[k] = p
        if owned[k]:
            counts_row[R_EYE] += 1
            if p >= 0:
                counts_row[R_EYE_HITS] += 1
        else:
            # Another tile counts this point's work.
            for s in range(NSTATS):
                scratch.counters[s] = snap[s]


@njit(**JIT)
def fill_leaves(col, traced, leaves, bx0, by0):
    """Bilinear interpolation over interpolated squares, in the given order.

    col float64 (ny, nx, 3): colours of lattice points (x, y) at
    [y - by0, x - bx0]; traced bool (ny, nx): traced points keep their colour;
    leaves int64 (m, 4): x0, y0, x1, y1 (absolute lattice coordinates, closed
    squares whose four corners are traced).  A point shared by several
    squares takes the value of the last one that covers it.  The lerp form
    ``a + f (b - a)`` reproduces equal corners exactly.
    """
    for r in range(leaves.shape[0]):
        x0 = leaves[r, 0]
        y0 = leaves[r, 1]
        x1 = leaves[r, 2]
        y1 = leaves[r, 3]
        i0 = x0 - bx0
        i1 = x1 - bx0
        j0 = y0 - by0
        j1 = y1 - by0
        for y in range(y0, y1 + 1):
            fy = (y - y0) / (y1 - y0)
            j = y - by0
            for x in range(x0, x1 + 1):
                i = x - bx0
                if traced[j, i]:
                    continue
                fx = (x - x0) / (x1 - x0)
                for ch in range(3):
                    top = col[j0, i0, ch] + fx * (col[j0, i1, ch] - col[j0, i0, ch])
                    bot = col[j1, i0, ch] + fx * (col[j1, i1, ch] - col[j1, i0, ch])
                    col[j, i, ch] = top + fy * (bot - top)


@njit(**JIT)
def _batch(lin, m, pick, done, mark, nbx, bx0, by0, x0, y0, own_x1, own_y1, w, h, li, lj, owned, idx):
    """The distinct buffer indices among the rows r < m of lin (m, 4) with
    pick[r], not ``done``, as
    lattice offsets li, lj and owned flags (the buffer's points (x, y) at
    [(y - by0) * nbx + x - bx0]); their indices into idx.  Returns their count."""
    n = 0
    for r in range(m):
        if not pick[r]:
            continue
        for c in range(4):
            k = lin[r, c]
            if done[k] or mark[k]:
                continue
            mark[k] = True
            px = k % nbx + bx0
            py = k // nbx + by0
            li[n] = px - w / 2.0
            lj[n] = py - h / 2.0
            owned[n] = 1 if (px >= x0 and px < own_x1 and py >= y0 and py < own_y1) else 0
            idx[n] = k
            n += 1
    for q in range(n):
        mark[idx[q]] = False
    return n


@njit(**JIT)
def adaptive_tile(geom, acc, mats, prim_mat, lights, bg, frame, prim_source, max_depth, ambient,
                  x0, y0, x1, y1, w, h, s, threshold, pix, counts, stat):
    """Adaptive area sampling of the tile [x0, x1) x [y0, y1) of a w x h
    image on the corner lattice (core.render.sampling, "Adaptive area
    sampling": squares of s pixels at absolute multiples of s, split where
    their corners' colours differ by ``threshold`` or more or their eye rays
    hit different source primitives (prim_source int64 (n,)), the rest
    interpolated, the smallest square last).

    pix float32 (y1 - y0, x1 - x0, 3) out; counts int64 (NCOUNTS,) and stat
    int64 (3,) (LATTICE_POINTS, TRACED_POINTS, ID_QUERIES) are added to.
    Other arguments as core.render._kernels.render_points."""
    a_lo = max(0, (x0 - 1) // s)
    a_hi = min(-(-w // s) - 1, x1 // s)
    b_lo = max(0, (y0 - 1) // s)
    b_hi = min(-(-h // s) - 1, y1 // s)
    bx0 = a_lo * s
    by0 = b_lo * s
    nbx = min((a_hi + 1) * s, w) - bx0 + 1
    nby = min((b_hi + 1) * s, h) - by0 + 1
    npts = nbx * nby
    col = np.zeros((nby, nbx, 3))
    flat = col.reshape(npts, 3)
    traced = np.zeros((nby, nbx), np.bool_)
    tflat = traced.reshape(npts)
    src = np.full(npts, -2, np.int64)  # -2: not queried yet
    queried = np.zeros(npts, np.bool_)
    mark = np.zeros(npts, np.bool_)
    # Points this tile counts: its own corners, the last row / column only at the image edge.
    own_x1 = x1 if x1 < w else w + 1
    own_y1 = y1 if y1 < h else h + 1
    stat[LATTICE_POINTS] += (own_x1 - x0) * (own_y1 - y0)

    # One traversal scratch and ray-tree stack for every batch of the tile.
    scratch, stack, tree, snap, out = tree_memory(geom, acc, max_depth)

    # The coarse squares touching the tile's corners, rows of b, then a.
    na = a_hi - a_lo + 1
    nb = b_hi - b_lo + 1
    rects = np.empty((max(na * nb, 1), 4), np.int64)
    m = 0
    for b in range(b_lo, b_hi + 1):
        for a in range(a_lo, a_hi + 1):
            rects[m, 0] = a * s
            rects[m, 1] = b * s
            rects[m, 2] = min((a + 1) * s, w)
            rects[m, 3] = min((b + 1) * s, h)
            m += 1
    leaves = np.empty((16, 4), np.int64)
    nl = 0
    while m > 0:
        # -- the squares touching the tile's corners, and their corners' indices --
        keep = 0
        for r in range(m):
            if rects[r, 0] <= x1 and rects[r, 2] >= x0 and rects[r, 1] <= y1 and rects[r, 3] >= y0:
                rects[keep] = rects[r]
                keep += 1
        m = keep
        lin = np.empty((max(m, 1), 4), np.int64)
        # A level's batches: at most its squares' corners, and no more than the buffer's points.
        nmax = max(min(4 * m, npts), 1)
        li = np.empty(nmax)
        lj = np.empty(nmax)
        owned = np.empty(nmax, np.uint8)
        idx = np.empty(nmax, np.int64)
        rgb = np.empty((nmax, 3))
        prim = np.empty(nmax, np.int64)
        for r in range(m):
            lin[r, 0] = (rects[r, 1] - by0) * nbx + rects[r, 0] - bx0
            lin[r, 1] = (rects[r, 1] - by0) * nbx + rects[r, 2] - bx0
            lin[r, 2] = (rects[r, 3] - by0) * nbx + rects[r, 0] - bx0
            lin[r, 3] = (rects[r, 3] - by0) * nbx + rects[r, 2] - bx0
        # -- trace the corners not traced yet -------------------------------------
        n = _batch(lin, m, np.ones(max(m, 1), np.bool_), tflat, mark, nbx, bx0, by0, x0, y0, own_x1, own_y1, w, h, li, lj, owned, idx)
        _trace_points(geom, acc, scratch, stack, tree, snap, out, mats, prim_mat, lights, bg, frame, li, lj,
                      owned, max_depth, ambient, 0, n, rgb, counts)
        for q in range(n):
            flat[idx[q], 0] = rgb[q, 0]
            flat[idx[q], 1] = rgb[q, 1]
            flat[idx[q], 2] = rgb[q, 2]
            tflat[idx[q]] = True
            stat[TRACED_POINTS] += owned[q]
        # -- 1-pixel squares are final; the others interpolate where colours agree --
        smooth = np.zeros(max(m, 1), np.bool_)
        keep = 0
        for r in range(m):
            if rects[r, 2] - rects[r, 0] > 1 or rects[r, 3] - rects[r, 1] > 1:
                rects[keep] = rects[r]
                lin[keep] = lin[r]
                spread = 0.0
                for ch in range(3):
                    lo = flat[lin[keep, 0], ch]
                    hi = lo
                    for c in range(1, 4):
                        v = flat[lin[keep, c], ch]
                        lo = min(lo, v)
                        hi = max(hi, v)
                    spread = max(spread, hi - lo)
                smooth[keep] = spread < threshold
                keep += 1
        m = keep
        # -- the source primitives of smooth squares' corners -------------------------
        n = _batch(lin, m, smooth, queried, mark, nbx, bx0, by0, x0, y0, own_x1, own_y1, w, h, li, lj, owned, idx)
        _prims_points(geom, acc, scratch, snap, frame, li, lj, owned, 0, n, prim, counts)
        for q in range(n):
            p = prim[q]
            src[idx[q]] = prim_source[p] if p >= 0 else -1
            queried[idx[q]] = True
            stat[ID_QUERIES] += owned[q]
        # -- smooth squares with one source are leaves; split the others ----------
        kids = np.empty((max(4 * m, 1), 4), np.int64)
        nk = 0
        for r in range(m):
            ok = smooth[r]
            if ok:
                for c in range(1, 4):
                    ok = ok and src[lin[r, c]] == src[lin[r, 0]]
            if ok:
                if nl == leaves.shape[0]:
                    grown = np.empty((2 * nl, 4), np.int64)
                    grown[:nl] = leaves
                    leaves = grown
                leaves[nl] = rects[r]
                nl += 1
                continue
            rx0, ry0, rx1, ry1 = rects[r, 0], rects[r, 1], rects[r, 2], rects[r, 3]
            xm = (rx0 + rx1) // 2 if rx1 - rx0 > 1 else rx1
            ym = (ry0 + ry1) // 2 if ry1 - ry0 > 1 else ry1
            for kx0, ky0, kx1, ky1 in ((rx0, ry0, xm, ym), (xm, ry0, rx1, ym), (rx0, ym, xm, ry1), (xm, ym, rx1, ry1)):
                if kx1 > kx0 and ky1 > ky0:
                    kids[nk, 0] = kx0
                    kids[nk, 1] = ky0
                    kids[nk, 2] = kx1
                    kids[nk, 3] = ky1
                    nk += 1
        rects = kids
        m = nk
    for q in range(NSTATS):
        counts[NRAYS + q] += scratch.counters[q]

    # -- interpolate; the smallest square last, so it wins a shared point --------
    # (-area, y0, x0) order by three stable sorts, the last key first.
    leaves = leaves[:nl]
    order = np.argsort(leaves[:, 0], kind="mergesort")
    leaves = leaves[order]
    order = np.argsort(leaves[:, 1], kind="mergesort")
    leaves = leaves[order]
    area = (leaves[:, 2] - leaves[:, 0]) * (leaves[:, 3] - leaves[:, 1])
    order = np.argsort(-area, kind="mergesort")
    leaves = np.ascontiguousarray(leaves[order])
    fill_leaves(col, traced, leaves, bx0, by0)

    # -- pixels: the mean of four corners, summed as in ``corners`` sampling ------
    for y in range(y1 - y0):
        j = y + y0 - by0
        for x in range(x1 - x0):
            i = x + x0 - bx0
            for ch in range(3):
                pix[y, x, ch] = ((col[j, i, ch] + col[j, i + 1, ch]) + (col[j + 1, i, ch] + col[j + 1, i + 1, ch])) * 0.25
