"""Sampling beyond one ray per lattice point: samples per pixel and adaptive
area sampling.  ``core.render.tiles.render_tile`` hands a tile here when its
options ask for ``samples > 1`` or ``sampling="adaptive"``.

Both keep the tiling contract of core.render.tiles: a tile's pixels and ray
counts depend only on (scene, accel, camera, options, tile rectangle),
so images stitched from tiles of any size are bit-identical.

Samples per pixel
-----------------
Pixel (x, y) spans the lattice square from (x - W/2, y - H/2) to one step
further (both lattices of core.render.camera agree on it; only the step
differs).  Its ``n`` samples sit at the same offsets in every pixel
(``sample_offsets``: a centred Hammersley set, stratified in every
elementary interval when ``n`` is a power of 2), so no sample depends on a
tile, a seed or a thread.  One sample is the pixel centre: ``center`` with
``samples=1``.

Adaptive area sampling
----------------------
On the ``corners`` lattice (rays through pixel corners, SPD field of view),
after Whitted's adaptive subdivision as Klimaszewski & Sederberg combined it
with adaptive grids:

1. Squares of ``spacing`` S pixels at absolute multiples of S (clipped at
   the image's right and bottom edges) have their corners traced.
2. A square is interpolated when its four corner colours differ by less
   than ``threshold`` (max abs per channel, linear RGB) *and* its corners
   hit the same source primitive (or all miss); the primitive ids come from
   a separate nearest-hit query (``primary_prims``), made only for corners
   of squares that pass the colour test.  Otherwise it is split at its
   integer midpoints and its children's corners traced, down to 1-pixel
   squares, which are final.  ``threshold=0`` therefore traces every corner:
   the ``corners`` image exactly.
3. Lattice points not traced get bilinear values from the squares that
   cover them, the smallest square last (ties: later in (y, x) order), so a
   point on a shared edge takes the finer square's value whichever tile
   computes it.  A pixel is the mean of its four corners, as with
   ``corners``.

A tile needs the corners of its pixels.  Whether such a point is traced, and
what it is interpolated from, depends only on the squares containing it, so a
tile builds the square tree restricted to squares that touch its corners:
the same leaves and decisions as the whole image, at the cost of a band of
neighbouring squares traced at their corners.  Each point's rays are counted
by one tile only (the owner rule of ``corners``), so ray counts do not depend
on the tiling either.

Statistics report the rays actually traced: ``rays.eye`` counts both the
shaded eye rays and the primitive-id queries (``sampling.id_queries`` says how
many of them were queries).
"""

from __future__ import annotations

import numpy as np

from core.errors import AdagridError
from core.render.camera import camera_frame
from core.render.stats import SAMPLING_COUNTS, stats_dict
from core.render.trace import Tracer, check_tile

#: below this many points a batch runs on one thread.  An adaptive tile traces
#: one small batch per level; numba's OpenMP pool spin-waits, and on a loaded
#: 2-core box a parallel launch measured 8-16 ms against ~30 us of work per
#: Whitted point (on an idle machine it is microseconds).
SERIAL_POINTS = 256


def sample_offsets(n: int):
    """Offsets of ``n`` samples inside a pixel: float64 (n,) ``ox``, ``oy`` in
    (0, 1), right and down from the pixel's top-left corner.

    Centred Hammersley: ``ox = (k + 1/2) / n``, ``oy`` the base-2 radical
    inverse of k plus ``1 / (2n)``.  ``n = 1`` is the pixel centre; for n a
    power of 2 every row and column stratum of width 1/n holds one sample
    (and, for n = 4^m, every cell of the sqrt(n) x sqrt(n) grid)."""
    n = int(n)
    if n < 1:
        raise AdagridError(f"samples={n}: give at least 1 sample per pixel")
    k = np.arange(n)
    ox = (k + 0.5) / n
    inv = np.zeros(n)
    bit = 0.5
    kk = k.copy()
    while np.any(kk):
        inv += bit * (kk & 1)
        kk >>= 1
        bit *= 0.5
    oy = inv + 0.5 / n
    return ox, oy


# --- samples per pixel --------------------------------------------------------


def render_tile_samples(scene, accel, camera, x0: int, y0: int, x1: int, y1: int, options):
    """``render_tile`` for ``options.samples`` stratified rays per pixel, on the
    lattice (field of view) of ``options.sampling`` ("center" or "corners").

    Returns ``(rgb float32 (y1 - y0, x1 - x0, 3), stats)``; each pixel is the
    mean of its samples, summed in sample order."""
    cf = camera_frame(camera, options.sampling)
    check_tile(cf, x0, y0, x1, y1)
    n = options.samples
    ox, oy = sample_offsets(n)
    xs = np.arange(x0, x1, dtype=np.float64) - cf.width / 2.0
    ys = np.arange(y0, y1, dtype=np.float64) - cf.height / 2.0
    nx, ny = len(xs), len(ys)
    # Points ordered (row, column, sample).
    li = np.broadcast_to(xs[None, :, None] + ox[None, None, :], (ny, nx, n)).reshape(-1)
    lj = np.broadcast_to(ys[:, None, None] + oy[None, None, :], (ny, nx, n)).reshape(-1)
    tracer = Tracer(scene, accel, cf, options, serial_below=SERIAL_POINTS)
    rgb = tracer.colours(li, lj, np.ones(len(li), np.uint8)).reshape(ny, nx, n, 3)
    acc = rgb[:, :, 0].copy()
    for k in range(1, n):
        acc += rgb[:, :, k]
    pix = acc / n
    stats = stats_dict(tracer.counts)
    stats["sampling"] = {"mode": "samples", "samples": n, "lattice_points": nx * ny * n,
                         "traced_points": nx * ny * n, "id_queries": 0}
    return np.ascontiguousarray(pix, dtype=np.float32), stats


# --- adaptive area sampling ---------------------------------------------------


def _touching(rects, x0, y0, x1, y1):
    """Rows of int64 (m, 4) squares whose closed extent meets [x0, x1] x [y0, y1]."""
    keep = (rects[:, 0] <= x1) & (rects[:, 2] >= x0) & (rects[:, 1] <= y1) & (rects[:, 3] >= y0)
    return rects[keep]


def _split(rects):
    """Children of int64 (m, 4) squares, split at integer midpoints; a side of
    one pixel is not split (its degenerate halves are dropped)."""
    x0, y0, x1, y1 = rects.T
    xm = np.where(x1 - x0 > 1, (x0 + x1) // 2, x1)
    ym = np.where(y1 - y0 > 1, (y0 + y1) // 2, y1)
    kids = np.concatenate([
        np.stack([x0, y0, xm, ym], 1), np.stack([xm, y0, x1, ym], 1),
        np.stack([x0, ym, xm, y1], 1), np.stack([xm, ym, x1, y1], 1),
    ])
    return kids[(kids[:, 2] > kids[:, 0]) & (kids[:, 3] > kids[:, 1])]


def render_tile_adaptive(scene, accel, camera, x0: int, y0: int, x1: int, y1: int, options):
    """``render_tile`` for ``sampling="adaptive"`` (see the module docstring).

    Returns ``(rgb float32 (y1 - y0, x1 - x0, 3), stats)``."""
    from core.render._sampling_kernels import fill_leaves

    cf = camera_frame(camera, "corners")
    check_tile(cf, x0, y0, x1, y1)
    w, h = cf.width, cf.height
    s = options.spacing
    threshold = options.threshold
    tracer = Tracer(scene, accel, cf, options, serial_below=SERIAL_POINTS)

    # -- the coarse squares touching the tile's corners, and their buffer -----
    a_lo, a_hi = max(0, (x0 - 1) // s), min(-(-w // s) - 1, x1 // s)
    b_lo, b_hi = max(0, (y0 - 1) // s), min(-(-h // s) - 1, y1 // s)
    bx0, by0 = a_lo * s, b_lo * s
    bx1, by1 = min((a_hi + 1) * s, w), min((b_hi + 1) * s, h)
    nbx, nby = bx1 - bx0 + 1, by1 - by0 + 1
    col = np.zeros((nby, nbx, 3))
    traced = np.zeros((nby, nbx), np.bool_)
    src = np.full((nby, nbx), -2, np.int64)  # -2: not queried yet
    # Points this tile counts: its own corners, the last row / column only at the image edge.
    own_x1 = x1 if x1 < w else w + 1
    own_y1 = y1 if y1 < h else h + 1
    stat = dict.fromkeys(SAMPLING_COUNTS, 0)
    stat["lattice_points"] = (own_x1 - x0) * (own_y1 - y0)

    def points(lin):
        """Lattice coordinates and owned flags of buffer indices lin."""
        px, py = lin % nbx + bx0, lin // nbx + by0
        owned = ((px >= x0) & (px < own_x1) & (py >= y0) & (py < own_y1)).astype(np.uint8)
        return px - w / 2.0, py - h / 2.0, owned

    def trace(lin):
        lin = np.unique(lin[~traced.reshape(-1)[lin]])
        li, lj, owned = points(lin)
        col.reshape(-1, 3)[lin] = tracer.colours(li, lj, owned)
        traced.reshape(-1)[lin] = True
        stat["traced_points"] += int(owned.sum())

    def query(lin):
        lin = np.unique(lin[src.reshape(-1)[lin] == -2])
        li, lj, owned = points(lin)
        src.reshape(-1)[lin] = tracer.sources(li, lj, owned)
        stat["id_queries"] += int(owned.sum())

    a, b = np.meshgrid(np.arange(a_lo, a_hi + 1), np.arange(b_lo, b_hi + 1))
    rects = np.stack([a * s, b * s, np.minimum((a + 1) * s, w), np.minimum((b + 1) * s, h)], -1).reshape(-1, 4)
    rects = rects.astype(np.int64)
    leaves = []
    while len(rects):
        # -- trace the corners of this level's squares --------------------------
        rects = _touching(rects, x0, y0, x1, y1)
        cx = rects[:, [0, 2, 0, 2]] - bx0
        cy = rects[:, [1, 1, 3, 3]] - by0
        lin = cy * nbx + cx  # (m, 4) buffer indices of the corners
        trace(lin.reshape(-1))
        # 1-pixel squares are final: their corners are traced.
        open_ = (rects[:, 2] - rects[:, 0] > 1) | (rects[:, 3] - rects[:, 1] > 1)
        rects, lin = rects[open_], lin[open_]
        # -- decide: interpolate where colours agree and one primitive is hit ---
        c = col.reshape(-1, 3)[lin]  # (m, 4, 3)
        smooth = (c.max(axis=1) - c.min(axis=1)).max(axis=1) < threshold
        if np.any(smooth):
            query(lin[smooth].reshape(-1))
            ids = src.reshape(-1)[lin]
            smooth &= np.all(ids == ids[:, :1], axis=1)
        leaves.append(rects[smooth])
        rects = _split(rects[~smooth])

    # -- interpolate; the smallest square last, so it wins a shared point --------
    leaves = np.concatenate(leaves) if leaves else np.zeros((0, 4), np.int64)
    area = (leaves[:, 2] - leaves[:, 0]) * (leaves[:, 3] - leaves[:, 1])
    leaves = np.ascontiguousarray(leaves[np.lexsort((leaves[:, 0], leaves[:, 1], -area))])
    fill_leaves(col, traced, leaves, bx0, by0)

    # -- pixels: the mean of four corners, summed as in ``corners`` sampling ------
    pts = col[y0 - by0:y1 - by0 + 1, x0 - bx0:x1 - bx0 + 1]
    pix = ((pts[:-1, :-1] + pts[:-1, 1:]) + (pts[1:, :-1] + pts[1:, 1:])) * 0.25
    stats = stats_dict(tracer.counts)
    stats["sampling"] = {"mode": "adaptive", **stat}
    return np.ascontiguousarray(pix, dtype=np.float32), stats


def render_tile_sampled(scene, accel, camera, x0: int, y0: int, x1: int, y1: int, options):
    """``render_tile`` for the options core.render.tiles hands over: adaptive
    sampling or more than one sample per pixel."""
    x0, y0, x1, y1 = (int(v) for v in (x0, y0, x1, y1))
    if options.sampling == "adaptive":
        return render_tile_adaptive(scene, accel, camera, x0, y0, x1, y1, options)
    return render_tile_samples(scene, accel, camera, x0, y0, x1, y1, options)
