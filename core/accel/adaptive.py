"""Adaptive grids (Klimaszewski & Sederberg, "Faster Ray Tracing Using
Adaptive Grids", IEEE CG&A 17(1), 1997): a hierarchy of heterogeneous local
grids over the regions where primitives cluster, with subvoxel grids in
crowded voxels, flattened into the grid-hierarchy arrays of core.accel.layout
so the regular grid's traversal runs it unchanged.

Construction (view independent), in the paper's order:

1. start boxes: the modeler hierarchy's groups (``scene.prim_node``), else one
   box per primitive;
2. box merging by Eq. 1 and 2, candidates found by spatial locality (Morton
   order of the box centres, a window of neighbours, iterated until a pass
   merges nothing), so the build is O(n log n), not quadratic;
3. boxes left with one primitive are orphans, gathered in one orphanage box
   that then merges like the others;
4. Goldsmith & Salmon's insertion connects the boxes into a tree, collapsed by
   Eq. 3 and by removing underpopulated grids;
5. every grid is voxelized heterogeneously by Eq. 5;
6. child grids are items of their parent's voxels, their primitives listed in
   the child only;
7. voxels with more than ``max_objects`` primitives get subvoxel grids, down
   to ``max_levels`` levels.

All areas are half surface areas x1*x2 + (x1 + x2)*x3 of axis-aligned boxes.

This module runs the steps; their kernels are named after them: steps 2-3 in
core.accel._merge, step 4 in core.accel._insertion (Goldsmith & Salmon) and
core.accel._collapse (Eq. 3), steps 5-7 in core.accel._adaptive_grids.  The
invariant checker of the result is core.accel.adaptive_invariants.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numba
import numpy as np

from core.accel import _adaptive_grids as _ag
from core.accel import _collapse, _insertion, _merge
from core.accel._grid_build import (
    MAX_CELLS, MAX_REFS_PER_ITEM, fit_refs, grid_resolution, pad_box, pad_epsilon, scene_shapes,
)
from core.accel.adaptive_invariants import check_accel
from core.accel._order import ORDER_PARAM, slotted
from core.accel.layout import KIND_GRID, STACK, AccelArrays, make_accel
from core.accel.params import Flag, Number, Whole, checked
from core.errors import stop_if

#: Default cap on the voxels of all grids together (the regular grid's cap on its one grid).
DEFAULT_MAX_CELLS = MAX_CELLS



def build(
    scene,
    *,
    f: float = 2.0,
    m: float = 0.1,
    max_objects: int = 12,
    max_levels: int = 1,
    orphans: bool = True,
    density: float = 1.0,
    max_cells: int = DEFAULT_MAX_CELLS,
    merge_by_density: bool = True,
    big_item: float = 0.25,
    order: str = "auto",
    cancelled=None,
) -> tuple[AccelArrays, dict]:
    """Build adaptive grids over ``scene``; returns (AccelArrays of KIND_GRID, stats).

    Parameters (the paper's defaults):

    - ``f``: merge factor of Eq. 1.  Boxes of areas A1, A2 whose union has
      area A merge when A / (A1 + A2) < f: 2 merges boxes up to about three
      of their sizes apart.
    - ``m``: size bound of Eq. 2 and Eq. 3.  A merged box stays below m times
      the root's area (Eq. 2), and a child grid must be no larger than m times
      its parent's area (Eq. 3), else it is merged into the parent.
    - ``max_objects``: a voxel listing more primitives than this gets a
      subvoxel grid (step 7).
    - ``max_levels``: subvoxel grids nest at most this deep (0: none).
    - ``orphans``: True gathers the primitives of one-primitive boxes into an
      orphanage box that takes part in merging and in the hierarchy (the
      paper's method); False lists them directly in the root grid.
    - ``density``: lambda of Eq. 5, voxels per item: N_i = ceil(x_i *
      cbrt(lambda * n / (x1 x2 x3))) for a grid of n items over a box of edges x.
    - ``max_cells``: cap on the voxels of all grids together; subvoxel grids
      that would pass it are not made, local grids are coarsened to fit.

    Two deviations from the paper, on by default (False / 0 give the paper's
    rules alone):

    - ``merge_by_density`` (step 2): two boxes merge only if, besides Eq. 1
      and 2, the union keeps the denser box's primitive density within a
      factor f * f: max(c1 / A1, c2 / A2) * A < f^2 (c1 + c2)
      (``_merge.may_merge``).  Eq. 1 already lets a union of two equally
      dense boxes dilute their density by up to f; the extra f is the density
      contrast allowed between the two boxes.  It keeps a dense cluster (a
      teapot) out of a big sparse box that contains it (a field quad of a
      stadium), which Eq. 1 alone merges (ratio ~1 < f) into one grid
      voxelized for the sparse box.  Measured on every scene of
      core.bench.paper_tables: factors 4 to 30 all give the same accels
      on the SPD scenes and space, and the stadium's N_IT drops from 680 to
      ~11; a factor f (2) is too strict where primitive sizes vary (a
      sphereflake's child sphere never joins its parent: N_IT 8.6 -> 12.7).
    - ``big_item`` (step 7): in a crowded voxel, primitives whose box clipped
      to the voxel has more than ``big_item`` times the voxel's half area (big
      triangles crossing it) stay listed in the voxel, and the subvoxel grid
      covers the remaining small, crowded primitives only, when more than
      max_objects of those remain; otherwise one big primitive would stretch
      the subvoxel box over the whole voxel.  0: the paper's rule, every
      primitive of the voxel goes into its subvoxel grid.

    ``order`` (not the paper's): the triangles' order in memory that the
    voxel lists index (core.accel._order).  "morton" keeps a copy of the
    triangles sorted by the Morton code of their centres, 72 bytes a
    triangle, so rays that cross one region read nearby memory whatever order
    the file gave; "scene" reads the scene's own triangles; "auto" (default)
    takes Morton order where its voxel lists touch a tenth fewer cache lines
    (stats ``order``, ``order_lines_*``).  Answers and counters are the same
    under all three.

    stats: build time per stage (``time_*_s``), the counts of each step, and
    ``peak_build_bytes`` (an estimate: the largest sum of the arrays alive at
    once during the build).

    ``cancelled`` (core.accel.factory.BUILD_HOOKS, not a parameter) is asked
    after every step, merge pass and local grid; once it returns true the
    build raises core.errors.Cancelled.
    """
    p = check_params(f=f, m=m, max_objects=max_objects, max_levels=max_levels, orphans=orphans,
                     density=density, max_cells=max_cells, merge_by_density=merge_by_density, big_item=big_item,
                     order=order)
    f, m, max_objects, max_levels, density, max_cells = (p[k] for k in (
        "f", "m", "max_objects", "max_levels", "density", "max_cells"))
    stats: dict = {}
    clock = _Clock(stats)
    bounds = np.ascontiguousarray(scene.prim_bounds(), dtype=np.float64)
    n = len(bounds)
    if n == 0:
        box = np.zeros((1, 6))
        accel = make_accel(
            KIND_GRID, grid_box=box, grid_res=np.ones((1, 3), np.int64),
            grid_cell0=np.zeros(1, np.int64), grid_level=np.zeros(1, np.int64),
            cell_start=np.zeros(2, np.int64), items=np.zeros(0, np.int64),
        )
        stats.update(orphans=0, merge_passes=0, start_boxes=0, merged_boxes=0, local_grids=1)
        return accel, stats
    root = np.concatenate([bounds[:, :3].min(axis=0), bounds[:, 3:].max(axis=0)])
    amax = m * _merge.half_area(root)
    peak = _Peak(bounds.nbytes)

    # 1. Start boxes.
    start_of = _start_boxes(scene, bounds, amax)
    n_start = int(start_of.max()) + 1
    sbox = _merge.box_union_by_label(start_of, bounds, n_start)
    scount = np.bincount(start_of, minlength=n_start).astype(np.int64)
    stats["start_boxes"] = n_start
    peak.note(start_of.nbytes + sbox.nbytes * 4)
    clock.lap("time_start_boxes_s")

    # 2. Merging (Eq. 1, 2).
    stop_if(cancelled, "the adaptive grids' start boxes")
    cbox, ccount, remap, passes = merge_boxes(sbox, scount, root, f, amax, by_density=p["merge_by_density"],
                                              cancelled=cancelled)
    cluster = remap[start_of]
    stats["merge_passes"] = passes
    stats["merged_boxes"] = len(cbox)
    clock.lap("time_merge_s")

    # 3. Orphans: primitives left alone in their box.
    lonely = ccount[cluster] == 1
    n_orphans = int(lonely.sum())
    stats["orphans"] = n_orphans
    keep = np.flatnonzero(ccount > 1)
    relabel = np.full(len(cbox), -1, np.int64)
    relabel[keep] = np.arange(len(keep))
    cluster = relabel[cluster]  # -1: orphan
    cbox, ccount = cbox[keep], ccount[keep]
    root_prims = np.zeros(0, np.int64)
    if n_orphans > 1 and p["orphans"]:
        orphan_box = _merge.box_union_by_label(np.zeros(n_orphans, np.int64), bounds[lonely], 1)
        cbox = np.concatenate([cbox, orphan_box])
        ccount = np.concatenate([ccount, [n_orphans]]).astype(np.int64)
        cluster[lonely] = len(cbox) - 1
        cbox, ccount, remap, more = merge_boxes(cbox, ccount, root, f, amax, by_density=p["merge_by_density"],
                                                cancelled=cancelled)
        cluster = remap[cluster]
        stats["merge_passes"] += more
    else:
        root_prims = np.flatnonzero(lonely)
    stats["orphanage"] = bool(n_orphans > 1 and p["orphans"])
    clock.lap("time_orphans_s")

    # 4. Hierarchy: Goldsmith & Salmon, collapsed by Eq. 3.
    stop_if(cancelled, "the adaptive grids' orphans")
    k = len(cbox)
    area = _merge.half_areas(cbox)
    order = np.lexsort((np.arange(k), -area)).astype(np.int64)
    tn, tbox, _tpar, tfirst, tnext, tleaf = _insertion.goldsmith_salmon(cbox, order, root.copy())
    gparent, owner, gorder = _collapse.collapse(tn, tbox, tfirst, tnext, tleaf, ccount, m)
    peak.note(tbox.nbytes * 2 + cluster.nbytes * 3)
    # Grids numbered breadth-first from the root (0).
    gid = np.full(tn, -1, np.int64)
    gid[gorder] = np.arange(len(gorder))
    n_local = len(gorder)
    parent = np.where(gparent[gorder] >= 0, gid[np.maximum(gparent[gorder], 0)], -1)
    prim_grid = np.zeros(n, np.int64)  # orphans outside the orphanage stay in the root
    clustered = cluster >= 0
    prim_grid[clustered] = gid[owner[cluster[clustered]]]
    prim_grid[root_prims] = 0
    stats["local_grids"] = n_local
    stats["hierarchy_nodes"] = int(tn)
    clock.lap("time_hierarchy_s")

    # 5-7. Voxelize every grid, grow subvoxel grids, flatten.
    stop_if(cancelled, "the adaptive grids' hierarchy")
    fields, sub_count, again = _flatten(bounds, scene_shapes(scene), root, prim_grid, parent, n_local,
                                        max_objects, max_levels, density, max_cells, p["big_item"], cancelled)
    stats["subvoxel_grids"] = sub_count
    stats["voxelized_again"] = again
    clock.lap("time_voxelize_s")

    # 8. The triangles' order in memory (core.accel._order).
    stop_if(cancelled, "the adaptive grids' voxels")
    slots, order_stats = slotted(scene, fields.pop("items"), fields["cell_start"], p["order"])
    stats.update(order_stats)
    accel = make_accel(KIND_GRID, **fields, **slots)
    peak.note(sum(a.nbytes for a in accel) * 2)
    stats["peak_build_bytes"] = peak.value
    clock.lap("time_order_s")
    if os.environ.get("ADAGRID_DEBUG"):
        check_accel(accel, scene, max_cells=max_cells)
    return accel, stats


# -- parameters -----------------------------------------------------------------

#: What each parameter of ``build`` accepts (core.accel.params); its defaults are build's.
PARAMS = {
    "f": Number("a merge factor", gt=0, note="Eq. 1; the paper uses 2"),
    "m": Number("a size bound", gt=0, le=1, note="Eq. 2, 3; the paper uses 0.1"),
    "max_objects": Whole("a whole number of primitives (the paper uses 12)", 0, 1 << 20),
    "max_levels": Whole("a whole number of subvoxel levels (the paper uses 1)", 0, STACK // 4),
    "orphans": Flag("gather one-primitive boxes into an orphanage box (the paper's method; false: list them in the root grid)"),
    "density": Number("a voxel density", gt=0, le=1000, note="lambda of Eq. 5"),
    "max_cells": Whole("a whole number of voxels", 1, 1 << 31),
    "merge_by_density": Flag("merge by primitive density too (Eq. 1 with f^2; false: the paper's rule)"),
    "big_item": Number("a fraction of a voxel's half area", ge=0, le=1, note="0: the paper's rule"),
    "order": ORDER_PARAM,
}


def check_params(**params) -> dict:
    """Every parameter of ``build``, checked and normalised by PARAMS."""
    return checked("adaptive grids", PARAMS, params)


class _Clock:
    def __init__(self, stats):
        self.stats = stats
        self.t = time.perf_counter()

    def lap(self, name):
        now = time.perf_counter()
        self.stats[name] = now - self.t
        self.t = now


class _Peak:
    """Largest bytes of build arrays alive together, as noted at each stage."""

    def __init__(self, base):
        self.base = base
        self.value = base

    def note(self, nbytes):
        self.value = max(self.value, self.base + int(nbytes))


# -- step 1 ----------------------------------------------------------------------

def _start_boxes(scene, bounds, amax) -> np.ndarray:
    """int64 (n,): the start box of every primitive.  A modeler group starts as
    one box unless its box already breaks Eq. 2 (then its primitives start
    alone, so a group spanning the scene cannot turn it into one grid)."""
    n = len(bounds)
    own = np.arange(n, dtype=np.int64)
    node = scene.prim_node
    if node is None or len(scene.node_names) == 0:
        return own
    node = np.asarray(node, dtype=np.int64)
    grouped = node >= 0
    if not grouped.any():
        return own
    nn = int(node.max()) + 1
    gbox = _merge.box_union_by_label(np.where(grouped, node, 0)[grouped], bounds[grouped], nn)
    empty = ~np.isfinite(gbox[:, 0])
    gbox[empty] = 0.0
    small = _merge.half_areas(gbox) < amax
    use = grouped & small[np.maximum(node, 0)]
    # Label: a group's first primitive stands for the whole group.
    first = np.full(nn, n, np.int64)
    np.minimum.at(first, node[use], own[use])
    label = own.copy()
    label[use] = first[node[use]]
    _, dense = np.unique(label, return_inverse=True)
    return dense.astype(np.int64)


# -- step 2 ----------------------------------------------------------------------

def merge_boxes(box, count, root, f, amax, radius=_merge.MERGE_RADIUS, by_density=True, cancelled=None):
    """Merge boxes by Eq. 1 (A / (A1 + A2) < f) and Eq. 2 (A < amax) until a
    pass over every box's ``radius`` Morton-order neighbours merges nothing.
    ``by_density`` (build's ``merge_by_density``) adds Eq. 1 on primitive
    densities with the factor f^2 (``_merge.may_merge``).  ``cancelled``
    (build's) is asked before every pass.

    box float64 (k, 6), count int64 (k,): boxes and their primitive counts.
    Returns (box (k', 6), count (k',), remap int64 (k,) old -> new, passes).
    """
    box = np.array(box, dtype=np.float64, order="C")  # merge_pass works on its own copies in place
    count = np.array(count, dtype=np.int64, order="C")
    root = np.ascontiguousarray(root, dtype=np.float64)
    remap = np.arange(len(box), dtype=np.int64)
    area = _merge.half_areas(box)
    dens = float(f) ** 2 if by_density else 0.0
    passes = 0
    while len(box) > 1:
        stop_if(cancelled, "the adaptive grids' box merging")
        order = np.argsort(_merge.morton_codes(box, root), kind="stable").astype(np.int64, copy=False)
        best, ratio = _merge.best_neighbours(order, box, area, count, radius, float(f), float(amax), dens)
        merges, step, box, area, count = _merge.merge_pass(best, ratio, box, area, count, float(f), float(amax), dens)
        passes += 1
        if merges == 0:
            break
        remap = step[remap]
    return box, count, remap, passes


# -- steps 5-7 -------------------------------------------------------------------

def _flatten(bounds, shapes, root, prim_grid, parent, n_local, max_objects, max_levels, density, max_cells,
             big_item, cancelled=None):
    """Voxelize local grids 0..n_local-1 (breadth-first, root 0; parent[g] its
    parent) over the primitives prim_grid assigns them, and concatenate them
    and their subvoxel grids into one hierarchy; returns (make_accel's
    fields of it, with items as scene indices; subvoxel grids; families
    voxelized again).  shapes: the scene's (tri, sph, cone)
    (_grid_build.scene_shapes).  ``cancelled`` (build's) is asked before
    every local grid.

    Local grid g may use the cells the grids before it left in max_cells,
    less one for each grid after it.  With more than one numba thread the
    families are voxelized side by side on Python threads (the kernel holds
    no interpreter lock), each under the budget it would get if the grids
    before it took nothing; then, in order, a family whose real budget is
    smaller by more than its margin (``_ag.voxelize_family``: the budget
    decided nothing within it) is voxelized again under that budget.  So the
    accel is the one-thread build's, bit for bit, whatever the threads."""
    tri, sph, cone = shapes
    # Tight boxes bottom-up, each padded (the shared rule of _grid_build), so a
    # parent holds its padded children.
    boxes = _merge.box_union_by_label(prim_grid, bounds, n_local)
    for g in range(n_local - 1, 0, -1):
        boxes[g] = pad_box(_fix_empty(boxes[g], root))
        p = parent[g]
        boxes[p, :3] = np.minimum(boxes[p, :3], boxes[g, :3])
        boxes[p, 3:] = np.maximum(boxes[p, 3:], boxes[g, 3:])
    boxes[0] = pad_box(np.concatenate([np.minimum(boxes[0, :3], root[:3]), np.maximum(boxes[0, 3:], root[3:])]))

    by_grid = np.argsort(prim_grid, kind="stable")
    prim_start = np.searchsorted(prim_grid[by_grid], np.arange(n_local + 1))
    child_order = np.argsort(parent[1:], kind="stable") + 1
    child_start = np.searchsorted(parent[child_order], np.arange(n_local + 1))

    def budget(g: int, used: int) -> int:
        """Cells local grid g may use after the grids before it used ``used``."""
        return max(max_cells - used - (n_local - 1 - g), 1)

    def family(g: int, left: int) -> _Family:
        prims = by_grid[prim_start[g]:prim_start[g + 1]]
        kids = child_order[child_start[g]:child_start[g + 1]]
        ibox = np.concatenate([bounds[prims], boxes[kids]])
        icode = np.concatenate([prims, -(kids + 1)]).astype(np.int64, copy=False)
        is_prim = np.zeros(len(icode), np.bool_)
        is_prim[: len(prims)] = True
        full = grid_resolution(boxes[g], len(icode), density, _ag.UNCAPPED)
        slack = left - int(np.prod(full))
        res = full if slack >= 0 else grid_resolution(boxes[g], len(icode), density, left)
        # Heavily overlapping items: coarsen so the voxel lists stay O(items).
        res = np.array(fit_refs(ibox, boxes[g], *res, pad_epsilon(boxes[g]),
                                MAX_REFS_PER_ITEM * max(len(icode), 1))[:3], np.int64)
        # Subvoxel grids numbered from n_local here, renumbered when the families are joined.
        gb, gr, gl, cnt, its, margin = _ag.voxelize_family(
            boxes[g], res, ibox, icode, is_prim, tri, sph, cone, max_objects, max_levels,
            density, left, n_local, float(big_item),
        )
        return _Family(gb, gr, gl, cnt, its, int(np.prod(gr, axis=1).sum()), left, min(slack, int(margin)))

    futures = {}
    workers = min(numba.get_num_threads(), n_local)
    pool = ThreadPoolExecutor(workers) if workers > 1 else None
    try:
        if pool is not None:  # the biggest families first, so none is left for the end
            for g in sorted(range(n_local), key=lambda g: prim_start[g] - prim_start[g + 1]):
                futures[g] = pool.submit(family, g, budget(g, 0))
        # Local grids' rows and voxels first, then every family's subvoxel grids in
        # the order their ids were handed out, so grid_cell0 grows with the grid id.
        loc, sub = [], []
        n_sub = 0
        used = 0
        again = 0  # families voxelized side by side whose budget then shrank too far
        for g in range(n_local):
            # Asked here, on the build's thread, in order: a cancel stops the families not yet begun.
            stop_if(cancelled, f"the adaptive grids' voxelization (local grid {g} of {n_local})")
            left = budget(g, used)
            fam = futures.pop(g).result() if g in futures else None
            if fam is not None and fam.left - left > max(fam.margin, 0):  # the same budget gives the same family
                fam, again = None, again + 1
            if fam is None:
                fam = family(g, left)
            its = fam.items  # the family's own array: renumbered in place
            if n_sub:
                its[its <= -(n_local + 1)] -= n_sub
            nc0 = int(np.prod(fam.res[0]))
            ni0 = int(fam.counts[:nc0].sum())
            loc.append((fam.box[:1], fam.res[:1], fam.level[:1], fam.counts[:nc0], its[:ni0]))
            sub.append((fam.box[1:], fam.res[1:], fam.level[1:], fam.counts[nc0:], its[ni0:]))
            used += fam.cells
            n_sub += len(fam.box) - 1
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    # Joined without a copy more than each array needs (fresh memory is the
    # costliest part of this step).
    parts = loc + sub
    grid_box, grid_res, grid_level, items = (np.concatenate([p[f] for p in parts]) for f in (0, 1, 2, 4))
    grid_cell0 = _offsets([np.prod(p[1], axis=1) for p in parts])[:-1]
    cell_start = _offsets([p[3] for p in parts])
    fields = dict(grid_box=grid_box, grid_res=grid_res, grid_cell0=grid_cell0, grid_level=grid_level,
                  cell_start=cell_start, items=items)
    return fields, n_sub, again


def _offsets(chunks) -> np.ndarray:
    """int64 (n + 1,): 0 then the running sum of the chunks' counts, the chunks
    taken in order as one array of n, which is never made."""
    out = np.empty(sum(len(c) for c in chunks) + 1, np.int64)
    out[0] = 0
    at = 1
    for c in chunks:
        np.cumsum(c, out=out[at:at + len(c)])
        out[at:at + len(c)] += out[at - 1]
        at += len(c)
    return out


class _Family(NamedTuple):
    """One local grid and its subvoxel grids (``_ag.voxelize_family``), the
    cells they use, the budget they were made under and its margin."""

    box: np.ndarray
    res: np.ndarray
    level: np.ndarray
    counts: np.ndarray
    items: np.ndarray
    cells: int
    left: int
    margin: int


def _fix_empty(box, root):
    if np.isfinite(box).all():
        return box
    c = 0.5 * (root[:3] + root[3:])
    return np.concatenate([c, c])
