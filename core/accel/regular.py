"""The regular grid: one grid over the (padded) scene box, the paper's baseline.

``resolution="cubic"``: N = ceil(n^(1/3)) voxels on every axis (the baseline of
Klimaszewski & Sederberg's Table 3); ``"axis"``: per-axis counts proportional
to the box's edges, ``grid_resolution`` (paper Eq. 5, Woo's heuristic) at
``density`` voxels per primitive.  A regular grid is a grid hierarchy of one
grid, traversed by the same kernel as adaptive grids.  Triangles and spheres
are listed in the voxels their surface reaches (core.accel._grid_build,
"Shapes").  Where primitives overlap so heavily that the voxel lists would pass
MAX_REFS_PER_ITEM references per primitive (``_grid_build.fit_refs``), the grid
is coarsened.
"""

from __future__ import annotations

import numpy as np

from core.accel._grid_build import (
    MAX_CELLS,
    MAX_REFS_PER_ITEM,
    cubic_resolution,
    fill_cells,
    fit_refs,
    grid_resolution,
    pad_box,
    pad_epsilon,
    scene_shapes,
)
from core.accel._order import ORDER_PARAM, slotted
from core.accel.layout import KIND_GRID, make_accel
from core.accel.params import Choice, Number, Whole, checked
from core.errors import stop_if

RESOLUTIONS = ("cubic", "axis")


#: What each parameter of ``build`` accepts (core.accel.params); its defaults are build's.
PARAMS = {
    "resolution": Choice("voxel counts: N per axis ('cubic') or per-axis by Eq. 5 ('axis')", RESOLUTIONS),
    "density": Number("a voxel density", gt=0, le=1000, note="voxels per primitive, Eq. 5"),
    "max_cells": Whole("a whole number of voxels", 1, 1 << 31),
    "order": ORDER_PARAM,
}


def check_params(**params) -> dict:
    """Every parameter of ``build``, checked and normalised by PARAMS."""
    return checked("regular grid", PARAMS, params)


def build(scene, *, resolution: str = "cubic", density: float = 1.0, max_cells: int = MAX_CELLS,
          order: str = "auto", cancelled=None) -> tuple:
    """(AccelArrays of kind KIND_GRID with one grid, stats dict).  ``cancelled``
    (core.accel.factory.BUILD_HOOKS) is asked before the binning.  ``order``:
    the triangles' order in memory, as for adaptive grids (core.accel._order).

    stats: ``resolution`` [rx, ry, rz], ``voxels``, ``nonempty_voxels``,
    ``references`` (item list length), ``memory_bytes``, and the order's
    (``order``, the one taken; ``order_lines_*``, core.accel._order.slotted)."""
    p = check_params(resolution=resolution, density=density, max_cells=max_cells, order=order)
    resolution, density, max_cells = p["resolution"], p["density"], p["max_cells"]
    n = scene.n_prims
    box = pad_box(scene.bounds())
    if resolution == "cubic":
        res = cubic_resolution(n, max_cells)
    else:
        res = grid_resolution(box, n, density, max_cells)
    # Heavily overlapping primitives: coarsen so the item lists stay O(n).
    res = fit_refs(scene.prim_bounds(), box, *res, pad_epsilon(box), MAX_REFS_PER_ITEM * max(n, 1))[:3]
    stop_if(cancelled, "the regular grid's binning")
    shapes = (np.arange(n, dtype=np.int64), *scene_shapes(scene))
    cell_start, items = fill_cells(scene.prim_bounds(), box, res, shapes=shapes)
    slots, order_stats = slotted(scene, items, cell_start, p["order"])
    accel = make_accel(
        KIND_GRID,
        grid_box=box[None, :],
        grid_res=np.array([res], np.int64),
        grid_cell0=np.zeros(1, np.int64),
        grid_level=np.zeros(1, np.int64),
        cell_start=cell_start,
        **slots,
    )
    counts = np.diff(cell_start)
    stats = {
        "resolution": [int(r) for r in res],
        "voxels": int(len(counts)),
        "nonempty_voxels": int(np.count_nonzero(counts)),
        "references": int(len(items)),
        "memory_bytes": int(sum(a.nbytes for a in accel)),
        **order_stats,
    }
    return accel, stats
