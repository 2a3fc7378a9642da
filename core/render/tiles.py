"""Rendering by tiles: the unit of work of the CLI, the service and its workers.

A tile's pixels and statistics depend only on (scene, accel, camera,
options, tile rectangle): every eye ray is a function of its global lattice
point, and no state survives from one tile to the next.  So the image stitched
from tiles of any size is bit-identical, and its statistics (summed with
``merge_stats``) are the same.  With ``corners`` sampling neighbouring tiles
share their edge corners; each tile traces them (it needs their colour) but
counts their rays only when it owns them: a corner is owned by the tile on
its right / below, or by the last tile at the image's right / bottom edge.
"""

from __future__ import annotations

import itertools
import time
from contextlib import contextmanager

import numba
import numpy as np

from core.errors import AdagridError
from core.render.camera import camera_frame, framing_camera, lattice
from core.render.error import image_error
from core.render.options import RenderOptions
from core.render.stats import empty_stats, merge_stats, stats_dict
from core.render.trace import Tracer, check_tile
from core.scene.model import Camera

#: Lattice points per parallel call of a whole-image render: render_image
#: traces bands of whole rows of about this many points, each one parallel
#: region (a few per image; each band a progress step).
BAND_POINTS = 1 << 16


def scene_camera(scene, camera: Camera | None = None) -> Camera:
    """``camera``, else the scene's, else one framing the scene (core.render.camera.framing_camera)."""
    if camera is not None:
        return camera
    if scene.camera is not None:
        return scene.camera
    return framing_camera(scene)


def render_tile(scene, accel, camera: Camera | None, x0: int, y0: int, x1: int, y1: int,
                options: RenderOptions | None = None):
    """Render the pixels [x0, x1) x [y0, y1) of ``camera``'s image.

    ``camera`` None takes the scene's (or a camera framing the scene when it
    has none).  Returns ``(rgb, stats)``: float32 (y1 - y0, x1 - x0, 3)
    linear RGB, and the stats dict (core.render.stats) of this tile's rays.
    """
    options = options or RenderOptions()
    camera = scene_camera(scene, camera)
    if options.sampling == "adaptive" or options.samples > 1:
        # Samples per pixel and adaptive area sampling (same tiling contract).
        from core.render.sampling import render_tile_sampled

        return render_tile_sampled(scene, accel, camera, x0, y0, x1, y1, options)
    cf = camera_frame(camera, options.sampling)
    x0, y0, x1, y1 = (int(v) for v in (x0, y0, x1, y1))
    check_tile(cf, x0, y0, x1, y1)
    pix = np.empty((y1 - y0, x1 - x0, 3), np.float32)
    counts = _trace_rect(scene, accel, cf, options, x0, y0, x1, y1, pix)
    return pix, stats_dict(counts)


def _trace_rect(scene, accel, cf, options: RenderOptions, x0: int, y0: int, x1: int, y1: int, out):
    """Trace the pixels [x0, x1) x [y0, y1) of centre or corner sampling in one
    parallel call (core._parallel's schedule) into ``out`` float32 (h, w, 3)
    and return their counts int64 (NCOUNTS,).  The rectangle is a tile, or a
    band of whole rows of ``render_image``: corner points on its right /
    bottom edge are owned by the next rectangle unless it ends the image."""
    li, lj, nx, ny = lattice(cf.width, cf.height, x0, y0, x1, y1, options.sampling)

    owned = np.ones((ny, nx), np.uint8)
    if options.sampling == "corners":
        if x1 < cf.width:
            owned[:, -1] = 0
        if y1 < cf.height:
            owned[-1, :] = 0
    owned = owned.reshape(-1)

    tracer = Tracer(scene, accel, cf, options)
    rgb = tracer.colours(li, lj, owned)
    # Imported here so that stats, tiling and options load without the traversal kernels.
    from core.render._kernels import pixel_means

    pixel_means(rgb, nx, ny, options.sampling == "corners", out)
    return tracer.counts


def tile_rects(width: int, height: int, tile: int):
    """The tiles of a width x height image, row-major: (x0, y0, x1, y1) each."""
    if tile < 1:
        raise AdagridError(f"render: tile size {tile} must be at least 1 pixel")
    return [
        (x, y, min(x + tile, width), min(y + tile, height))
        for y in range(0, height, tile)
        for x in range(0, width, tile)
    ]


def stitch_tiles(width: int, height: int, tiles, out: np.ndarray | None = None) -> np.ndarray:
    """Place ``tiles``, an iterable of ``(rect, rgb)`` -- rect (x0, y0, x1, y1),
    rgb float32 (y1 - y0, x1 - x0, 3), or uint8 (core.render.image.to_8bit) --
    into ``out``, or a new (height, width, 3) image of zeros of the first
    tile's dtype (float32 without tiles), and return it; pixels no tile covers
    keep their value.  The one place tiles become an image: sampled renders
    here, the service's partial images, and the workers' stitch (the embedded
    executor joins its rows of tiles, which span the width, as PNG bands)."""
    tiles = iter(tiles)
    first = next(tiles, None)
    if out is None:
        out = np.zeros((height, width, 3), np.float32 if first is None else first[1].dtype)
    if first is not None:
        for (x0, y0, x1, y1), rgb in itertools.chain((first,), tiles):
            out[y0:y1, x0:x1] = rgb
    return out


@contextmanager
def num_threads(threads: int | None):
    """Run the body with numba's thread count set to ``threads`` (None: unchanged)."""
    if threads is None:
        yield
        return
    if int(threads) < 1 or int(threads) > numba.config.NUMBA_NUM_THREADS:
        raise AdagridError(f"threads={threads}: give 1 to {numba.config.NUMBA_NUM_THREADS} (the CPUs numba was started with)")
    before = numba.get_num_threads()
    numba.set_num_threads(int(threads))
    try:
        yield
    finally:
        numba.set_num_threads(before)


def render_image(scene, accel, camera: Camera | None = None, options: RenderOptions | None = None,
                 *, tile: int = 64, threads: int | None = None, progress: bool = False, reference=None):
    """Render the whole image of ``camera`` (default: the scene's).

    Returns ``(rgb, stats)``: float32 (H, W, 3) linear RGB, and the stats
    dict, both equal to those stitched and merged from ``render_tile`` of any
    tiling.  Centre and corner sampling trace bands of whole rows
    (BAND_POINTS lattice points each), every band one parallel region over
    all of numba's threads with small chunks dealt round-robin
    (core._parallel), so no slow part of the image holds the other threads;
    sampled renders (samples > 1, adaptive) go tile by tile (``tile``
    pixels), whole tiles on parallel Python threads, one numba thread each
    (``_sampled_tiles``).  ``threads``: numba threads
    (default: numba's current count).  ``progress`` shows a tqdm bar on
    stderr.  ``reference``: an optional (H, W, 3) linear RGB image of the same
    view; the stats then hold its ``error`` block (core.render.error.image_error:
    rmse, max_abs, psnr_db, frac_over_1_255).  Sampled renders add a
    ``sampling`` block.
    """
    options = options or RenderOptions()
    camera = scene_camera(scene, camera)
    cf = camera_frame(camera)
    sampled = options.sampling == "adaptive" or options.samples > 1
    if sampled:
        rects = tile_rects(cf.width, cf.height, int(tile))
    else:
        rows = max(1, BAND_POINTS // (cf.width + 1))
        rects = [(0, y, cf.width, min(y + rows, cf.height)) for y in range(0, cf.height, rows)]
        lattice_frame = camera_frame(camera, options.sampling)
    image = np.empty((cf.height, cf.width, 3), np.float32)  # every pixel is written below
    stats = empty_stats()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cf.height, unit="row", desc="render", leave=False)
    try:
        with num_threads(threads):
            if sampled:
                results = _sampled_tiles(scene, accel, camera, options, rects)
            else:  # bands of whole rows: contiguous slices of the image
                results = ((rect, None, stats_dict(_trace_rect(scene, accel, lattice_frame, options, *rect,
                                                               image[rect[1]:rect[3]])))
                           for rect in rects)
            for (x0, y0, x1, y1), rgb, s in results:
                if rgb is not None:
                    stitch_tiles(cf.width, cf.height, [((x0, y0, x1, y1), rgb)], out=image)
                stats = merge_stats(stats, s)
                if bar is not None and x1 == cf.width:
                    bar.update(y1 - y0)
    finally:
        if bar is not None:
            bar.close()
    if reference is not None:
        stats["error"] = image_error(image, reference)
    return image, stats


def _sampled_tiles(scene, accel, camera, options, rects):
    """(rect, rgb, stats) of each tile of a sampled render, in ``rects``'
    order: on numba's current thread count of Python threads, each tile on
    one numba thread (a sampled tile traces several small batches, and one
    parallel region per batch spent its time waking threads: adaptive
    sampling scaled 1.38x on 2 cores that way), so a slow tile never holds
    the others.  No result depends on the threads."""
    workers = min(numba.get_num_threads(), len(rects))
    if workers <= 1:
        for rect in rects:
            yield (rect, *render_tile(scene, accel, camera, *rect, options))
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(workers, initializer=numba.set_num_threads, initargs=(1,)) as pool:
        futures = [pool.submit(render_tile, scene, accel, camera, *rect, options) for rect in rects]
        for rect, f in zip(rects, futures):
            yield (rect, *f.result())


def warm_up(kind: str = "brute") -> float:
    """Compile (or load from numba's cache) the render kernel and ``kind``'s
    builder on a tiny scene with every primitive kind, a reflector, a
    transmitter and a light; returns the seconds it took.  Call before timing
    a render so that trace time excludes compilation."""
    from core.accel.factory import build_accel
    from core.scene.model import Scene

    t0 = time.perf_counter()
    scene = Scene.from_arrays(
        tri_vertices=[[[-2, -2, -1], [2, -2, -1], [0, 2, -1]]],
        spheres=[[0, 0, 0, 0.5]],
        cones=[[1, 0, -1, 0.3, 1, 0, 0, 0.1]],
        prim_material=[0, 1, 2],
        materials=[[1, 1, 1, 0.8, 0.0, 1, 0, 1], [1, 1, 1, 0.5, 0.5, 20, 0, 1], [1, 1, 1, 0.2, 0.2, 20, 0.7, 1.5]],
        lights=[[3, 3, 3, 1, 1, 1]],
    )
    cam = Camera(eye=(0, -4, 1), at=(0, 0, 0), up=(0, 0, 1), angle=40, hither=0.01, width=4, height=4)
    render_tile(scene, build_accel(scene, kind), cam, 0, 0, 4, 4, RenderOptions(sampling="corners"))
    return time.perf_counter() - t0
