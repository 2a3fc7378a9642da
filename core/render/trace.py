"""Tracing lattice points for a tile: what ``core.render.tiles`` and
``core.render.sampling`` share, so that neither imports the other's helpers.

- ``render_arrays(scene)``: the contiguous material and light arrays of the
  render kernel (cached on the scene).
- ``check_tile(cf, x0, y0, x1, y1)``: a tile rectangle must be non-empty and
  inside the image.
- ``Tracer``: one tile's kernel arguments (the accel checked against the
  scene by core.accel.query.arrays_of) and running ray counts; it traces
  batches of lattice points for colours, each batch one kernel call on
  core._parallel's schedule.
"""

from __future__ import annotations

import numpy as np

from core._parallel import schedule
from core.accel.layout import geometry_of
from core.errors import AdagridError
from core.render.stats import NCOUNTS


def render_arrays(scene):
    """Contiguous material and light arrays for the kernel (cached on the scene):
    ``(materials float64 (nm, 8), prim_material int64 (n,), lights float64
    (nl, 6), background float64 (3,))``."""
    arrays = scene._cache.get("render_arrays")
    if arrays is None:
        arrays = (
            np.ascontiguousarray(scene.materials, dtype=np.float64),
            np.ascontiguousarray(scene.prim_material, dtype=np.int64),
            np.ascontiguousarray(scene.lights, dtype=np.float64).reshape(-1, 6),
            np.ascontiguousarray(scene.background, dtype=np.float64).reshape(3),
        )
        scene._cache["render_arrays"] = arrays
    return arrays


def check_tile(cf, x0: int, y0: int, x1: int, y1: int) -> None:
    """Raise unless the tile [x0, x1) x [y0, y1) is non-empty and inside the
    image of camera frame ``cf`` (core.render.camera.camera_frame)."""
    if not (0 <= x0 < x1 <= cf.width and 0 <= y0 < y1 <= cf.height):
        raise AdagridError(
            f"render: tile [{x0}, {x1}) x [{y0}, {y1}) is empty or outside the "
            f"{cf.width}x{cf.height} image; give 0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height"
        )


class Tracer:
    """The kernel arguments of one tile, and its running ray counts
    (``counts`` int64 (NCOUNTS,)).  ``serial_below``: a batch of fewer points
    runs on one thread (core._parallel.schedule); no result depends on it."""

    def __init__(self, scene, accel, cf, options, *, serial_below: int = 0):
        # Imported here, as the kernels are, so that tiling loads without the traversal kernels.
        from core.accel.query import arrays_of

        self.acc = arrays_of(scene, accel, "render")
        self.geom = geometry_of(scene)
        self.arrays = render_arrays(scene)
        self.prim_source = np.ascontiguousarray(scene.prim_source, dtype=np.int64)
        self.cf = cf
        self.options = options
        self.serial_below = serial_below
        self.counts = np.zeros(NCOUNTS, np.int64)

    def colours(self, li, lj, owned):
        """float64 (n, 3) linear RGB of lattice points (li, lj); owned uint8 (n,)."""
        from core.render._kernels import trace_points

        n = len(li)
        rgb = np.zeros((n, 3))
        if n == 0:
            return rgb
        mats, prim_mat, lights, bg = self.arrays
        chunk, counts = schedule(n, NCOUNTS, serial_below=self.serial_below)
        trace_points(self.geom, self.acc, mats, prim_mat, lights, bg, self.cf.frame,
                     np.ascontiguousarray(li), np.ascontiguousarray(lj), np.ascontiguousarray(owned),
                     self.options.max_depth, self.options.ambient, chunk, rgb, counts)
        self.counts += counts[0] if len(counts) == 1 else counts.sum(axis=0)
        return rgb
