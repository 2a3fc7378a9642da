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
   a separate nearest-hit query (``_sampling_kernels._prims_points``), made
   only for corners of squares that pass the colour test.  Otherwise it is
   split at its integer midpoints and its children's corners traced, down
   to 1-pixel squares, which are final.  ``threshold=0`` therefore traces every corner:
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

#: below this many points a batch of samples runs on one thread: numba's
#: OpenMP pool spin-waits, and on a loaded 2-core box a parallel launch
#: measured 8-16 ms against ~30 us of work per Whitted point (on an idle
#: machine it is microseconds).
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


def render_tile_adaptive(scene, accel, camera, x0: int, y0: int, x1: int, y1: int, options):
    """``render_tile`` for ``sampling="adaptive"`` (see the module docstring),
    one call of core.render._sampling_kernels.adaptive_tile.

    Returns ``(rgb float32 (y1 - y0, x1 - x0, 3), stats)``."""
    from core.render._sampling_kernels import adaptive_tile

    cf = camera_frame(camera, "corners")
    check_tile(cf, x0, y0, x1, y1)
    tracer = Tracer(scene, accel, cf, options)
    mats, prim_mat, lights, bg = tracer.arrays
    pix = np.empty((y1 - y0, x1 - x0, 3), np.float32)
    stat = np.zeros(len(SAMPLING_COUNTS), np.int64)
    adaptive_tile(tracer.geom, tracer.acc, mats, prim_mat, lights, bg, cf.frame, tracer.prim_source,
                  options.max_depth, options.ambient, x0, y0, x1, y1, cf.width, cf.height,
                  options.spacing, float(options.threshold), pix, tracer.counts, stat)
    stats = stats_dict(tracer.counts)
    stats["sampling"] = {"mode": "adaptive", **dict(zip(SAMPLING_COUNTS, (int(v) for v in stat)))}
    return pix, stats


def render_tile_sampled(scene, accel, camera, x0: int, y0: int, x1: int, y1: int, options):
    """``render_tile`` for the options core.render.tiles hands over: adaptive
    sampling or more than one sample per pixel."""
    x0, y0, x1, y1 = (int(v) for v in (x0, y0, x1, y1))
    if options.sampling == "adaptive":
        return render_tile_adaptive(scene, accel, camera, x0, y0, x1, y1, options)
    return render_tile_samples(scene, accel, camera, x0, y0, x1, y1, options)
