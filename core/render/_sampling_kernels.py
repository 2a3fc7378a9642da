"""Kernels (numba) of adaptive area sampling (core.render.sampling).

Kept apart from sampling.py so that editing the Python driver does not
invalidate numba's caches (core._jit drops them when a kernel module changes).

- ``primary_prims``: the primitive hit first by the eye ray of each lattice
  point: the same ray, computed by the same arithmetic, as the eye ray of
  core.render._kernels.render_points, so the id belongs to the colour traced
  there.
- ``fill_leaves``: bilinear interpolation over the squares that were not
  subdivided.
"""

from __future__ import annotations


import numpy as np
from numba import njit, prange

from core._jit import JIT, KERNEL, PJIT
from core.accel._traverse import closest_hit, new_scratch
from core.accel.layout import NSTATS
from core.render._kernels import eye_ray
from core.render.camera import F_EYE
from core.render.stats import NRAYS, R_EYE, R_EYE_HITS


@njit(**KERNEL)
def _prims_points(geom, acc, scratch, snap, frame, li, lj, owned, k0, k1, prim_out, counts_row):
    """The per-point loop of ``_prims_chunk``, without reference counting so
    the traversal inlines into it (as core.render._kernels._trace_points)."""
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
def _prims_worker(geom, acc, frame, li, lj, owned, chunk, w, workers, prim_out, counts_row):
    """Worker w's chunks (core._parallel): one Scratch for all of them."""
    n = li.shape[0]
    n_prims = geom.tri.shape[0] + geom.sph.shape[0] + geom.cone.shape[0]
    scratch = new_scratch(n_prims, acc.grid_box.shape[0])
    snap = np.empty(NSTATS, np.int64)
    for c in range(w, (n + chunk - 1) // chunk, workers):
        _prims_points(geom, acc, scratch, snap, frame, li, lj, owned, c * chunk, min(n, (c + 1) * chunk),
                      prim_out, counts_row)
    for s in range(NSTATS):
        counts_row[NRAYS + s] += scratch.counters[s]


@njit(**PJIT)
def primary_prims(geom, acc, frame, li, lj, owned, chunk, prim_out, counts):
    """Nearest primitive hit by the eye ray of each lattice point.

    geom, acc: Geometry and AccelArrays tuples; frame float64 (16,) (CameraFrame);
    li, lj float64 (n,) lattice offsets; owned uint8 (n,): count this point.
    prim_out int64 (n,) out: global primitive index, -1 on a miss.  counts
    int64 (workers, NCOUNTS) out, zeroed by the caller: the queries are
    counted as eye rays (slots R_EYE, R_EYE_HITS) plus STAT_* counters, per
    worker of the core._parallel schedule with chunks of ``chunk`` points.
    """
    workers = counts.shape[0]
    for w in prange(workers):
        _prims_worker(geom, acc, frame, li, lj, owned, chunk, w, workers, prim_out, counts[w])


def prims_points(geom, acc, frame, li, lj, owned, chunk, prim_out, counts):
    """``primary_prims``, or its serial worker alone for one worker (as
    core.render._kernels.trace_points)."""
    if counts.shape[0] == 1:
        _prims_worker(geom, acc, frame, li, lj, owned, chunk, 0, 1, prim_out, counts[0])
    else:
        primary_prims(geom, acc, frame, li, lj, owned, chunk, prim_out, counts)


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
