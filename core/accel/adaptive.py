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
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from core.accel import _adaptive_grids as _ag
from core.accel import _merge
from core.accel._grid_build import (
    EPS_COORD, MAX_CELLS, MAX_REFS_PER_ITEM, fit_refs, grid_resolution, pad_box, pad_epsilon, scene_shapes,
)
from core.accel.layout import KIND_GRID, STACK, Accel, make_accel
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
    cancelled=None,
) -> tuple[Accel, dict]:
    """Build adaptive grids over ``scene``; returns (Accel of KIND_GRID, stats).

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
      core.bench.paper_tables: factors 4 to 30 all give the same structures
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

    stats: build time per stage (``time_*_s``), the counts of each step, and
    ``peak_build_bytes`` (an estimate: the largest sum of the arrays alive at
    once during the build).

    ``cancelled`` (core.accel.structure.BUILD_HOOKS, not a parameter) is asked
    after every step, merge pass and local grid; once it returns true the
    build raises core.errors.Cancelled.
    """
    p = check_params(f=f, m=m, max_objects=max_objects, max_levels=max_levels, orphans=orphans,
                     density=density, max_cells=max_cells, merge_by_density=merge_by_density, big_item=big_item)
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
    tn, tbox, _tpar, tfirst, tnext, tleaf = _merge.goldsmith_salmon(cbox, order, root.copy())
    gparent, owner, gorder = _merge.collapse(tn, tbox, tfirst, tnext, tleaf, ccount, m)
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
    accel, sub_count = _flatten(bounds, scene_shapes(scene), root, prim_grid, parent, n_local,
                                max_objects, max_levels, density, max_cells, p["big_item"], cancelled)
    stats["subvoxel_grids"] = sub_count
    peak.note(sum(a.nbytes for a in accel) * 2)
    stats["peak_build_bytes"] = peak.value
    clock.lap("time_voxelize_s")
    if os.environ.get("ADAGRID_DEBUG"):
        check_structure(accel, scene, max_cells=max_cells)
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
    box = np.ascontiguousarray(box, dtype=np.float64)
    count = np.ascontiguousarray(count, dtype=np.int64)
    root = np.ascontiguousarray(root, dtype=np.float64)
    remap = np.arange(len(box), dtype=np.int64)
    area = _merge.half_areas(box)
    dens = float(f) ** 2 if by_density else 0.0
    passes = 0
    while len(box) > 1:
        stop_if(cancelled, "the adaptive grids' box merging")
        order = np.argsort(_merge.morton_codes(box, root), kind="stable").astype(np.int64)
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
    and their subvoxel grids into one Accel.  shapes: the scene's (tri, sph,
    cone) (_grid_build.scene_shapes).  ``cancelled`` (build's) is asked
    before every local grid."""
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

    # Local grids' rows and voxels first, then every family's subvoxel grids in
    # the order their ids were handed out, so grid_cell0 grows with the grid id.
    loc, sub = [], []
    n_sub = 0
    used = 0
    for g in range(n_local):
        stop_if(cancelled, f"the adaptive grids' voxelization (local grid {g} of {n_local})")
        prims = by_grid[prim_start[g]:prim_start[g + 1]]
        kids = child_order[child_start[g]:child_start[g + 1]]
        ibox = np.ascontiguousarray(np.concatenate([bounds[prims], boxes[kids]]))
        icode = np.concatenate([prims, -(kids + 1)]).astype(np.int64)
        is_prim = np.zeros(len(icode), np.bool_)
        is_prim[: len(prims)] = True
        # Every later local grid needs at least one voxel of the budget.
        left = max(max_cells - used - (n_local - 1 - g), 1)
        res = grid_resolution(boxes[g], len(icode), density, left)
        # Heavily overlapping items: coarsen so the voxel lists stay O(items).
        res = np.array(fit_refs(ibox, boxes[g], *res, pad_epsilon(boxes[g]),
                                MAX_REFS_PER_ITEM * max(len(icode), 1)), np.int64)
        gb, gr, gl, cnt, its = _ag.voxelize_family(
            boxes[g], res, ibox, icode, is_prim, tri, sph, cone, max_objects, max_levels,
            density, left, n_local + n_sub, float(big_item),
        )
        nc0 = int(np.prod(gr[0]))
        ni0 = int(cnt[:nc0].sum())
        loc.append((gb[:1], gr[:1], gl[:1], cnt[:nc0], its[:ni0]))
        sub.append((gb[1:], gr[1:], gl[1:], cnt[nc0:], its[ni0:]))
        used += int(np.prod(gr, axis=1).sum())
        n_sub += len(gb) - 1
    parts = loc + sub
    grid_box = np.concatenate([p[0] for p in parts])
    grid_res = np.concatenate([p[1] for p in parts]).astype(np.int64)
    grid_level = np.concatenate([p[2] for p in parts]).astype(np.int64)
    counts = np.concatenate([p[3] for p in parts]).astype(np.int64)
    items = np.concatenate([p[4] for p in parts]).astype(np.int64)
    ncells = np.prod(grid_res, axis=1)
    grid_cell0 = np.concatenate([[0], np.cumsum(ncells)[:-1]]).astype(np.int64)
    cell_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    accel = make_accel(
        KIND_GRID, grid_box=grid_box, grid_res=grid_res, grid_cell0=grid_cell0,
        grid_level=grid_level, cell_start=cell_start, items=items,
    )
    return accel, n_sub


def _fix_empty(box, root):
    if np.isfinite(box).all():
        return box
    c = 0.5 * (root[:3] + root[3:])
    return np.concatenate([c, c])


# -- invariants -------------------------------------------------------------------

class StructureError(AssertionError):
    """An adaptive-grid structure breaks an invariant of core.accel.layout (a bug, not a user mistake)."""


def _surface_points(scene, p: int, k: int = 8) -> np.ndarray:
    """float64 (m, 3): a lattice of points on primitive ``p`` (global index):
    barycentric steps of 1/k on a triangle, 4 k^2 points spread over a
    sphere, k + 1 rings of 4 k points along a cone."""
    nt, ns = scene.n_triangles, scene.n_spheres
    if p < nt:
        v = scene.tri_vertices[p]
        ij = np.array([(i, j) for i in range(k + 1) for j in range(k + 1 - i)], np.float64) / k
        return v[0] + ij[:, :1] * (v[1] - v[0]) + ij[:, 1:] * (v[2] - v[0])
    if p >= nt + ns:
        cone = scene.cones[p - nt - ns]
        base, apex = cone[:3], cone[4:7]
        w = apex - base
        w = w / np.linalg.norm(w)
        u = np.cross(w, np.eye(3)[int(np.argmin(np.abs(w)))])
        u /= np.linalg.norm(u)
        v = np.cross(w, u)
        s = np.linspace(0.0, 1.0, k + 1)[:, None, None]
        phi = 2.0 * math.pi * np.arange(4 * k) / (4 * k)
        ring = np.cos(phi)[None, :, None] * u + np.sin(phi)[None, :, None] * v
        r = abs(cone[3]) + s * (abs(cone[7]) - abs(cone[3]))
        return (base + s * (apex - base) + r * ring).reshape(-1, 3)
    c, r = scene.spheres[p - nt, :3], abs(scene.spheres[p - nt, 3])
    m = 4 * k * k
    z = 1.0 - (2.0 * np.arange(m) + 1.0) / m
    phi = np.arange(m) * math.pi * (3.0 - math.sqrt(5.0))
    rho = np.sqrt(1.0 - z * z)
    return c + r * np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


def check_structure(accel: Accel, scene, *, max_cells: int | None = None) -> None:
    """Check the grid-hierarchy invariants that exact traversal relies on;
    raise StructureError naming the first one broken.

    - table shapes, voxels per axis >= 1, grid_cell0 the running sum of the
      voxel counts, cell_start monotone from 0 to len(items), total voxels
      within ``max_cells``;
    - items are primitives of the scene or grids 1..G-1; every grid but the
      root is listed by exactly one parent grid, levels go 0 for local grids
      and parent + 1 for subvoxel grids (each listed in one voxel), no cycles,
      depth within the traversal stack;
    - every child box lies inside its parent (a subvoxel grid inside its voxel);
    - a child grid is listed in every voxel of its parent that its box
      overlaps and in no voxel it misses;
    - every primitive belongs to exactly one local grid, which contains its
      box, and each grid lists it (or a subvoxel grid holding it) in every
      voxel holding one of a lattice of points on its surface (primitives are
      listed by their shape, core.accel._grid_build).

    Meant for tests and ``ADAGRID_DEBUG=1`` builds: Python loops, O(references).
    """
    def fail(msg):
        raise StructureError(f"adaptive grid structure: {msg}")

    if int(accel.kind[0]) != KIND_GRID:
        fail(f"kind {int(accel.kind[0])} is not KIND_GRID")
    gbox, gres, cell0, level = accel.grid_box, accel.grid_res, accel.grid_cell0, accel.grid_level
    cs, items = accel.cell_start, accel.items
    G = len(gbox)
    if G < 1 or gbox.shape != (G, 6) or gres.shape != (G, 3) or cell0.shape != (G,) or level.shape != (G,):
        fail("grid table shapes disagree")
    if (gres < 1).any():
        fail("a grid has an axis with no voxel")
    if not (gbox[:, 3:] >= gbox[:, :3]).all():
        fail("a grid box is inverted")
    ncell = np.prod(gres, axis=1)
    if not np.array_equal(cell0, np.concatenate([[0], np.cumsum(ncell)[:-1]])):
        fail("grid_cell0 is not the running sum of the grids' voxel counts")
    total = int(ncell.sum())
    if max_cells is not None and total > max_cells:
        fail(f"{total} voxels exceed max_cells={max_cells}")
    if len(cs) != total + 1 or cs[0] != 0 or cs[-1] != len(items) or (np.diff(cs) < 0).any():
        fail("cell_start is not a monotone offset table over items")
    n = scene.n_prims
    if len(items) and (items.max() >= n or items.min() < -G):
        fail("an item is neither a primitive nor a grid")
    if (items == -1).any():
        fail("the root grid is listed as a child")

    # Which grid (and voxel) lists each child grid.
    cell_grid = np.repeat(np.arange(G), ncell)
    item_cell = np.repeat(np.arange(total), np.diff(cs))
    refs = items < 0
    child = -(items[refs] + 1)
    ref_cell = item_cell[refs]
    ref_grid = cell_grid[ref_cell]
    parent = np.full(G, -1, np.int64)
    for c, p in zip(child.tolist(), ref_grid.tolist()):
        if parent[c] == -1:
            parent[c] = p
        elif parent[c] != p:
            fail(f"grid {c} is listed by grids {parent[c]} and {p}")
        if c == p:
            fail(f"grid {c} lists itself")
    if G > 1 and (parent[1:] < 0).any():
        fail(f"grid {int(np.flatnonzero(parent[1:] < 0)[0]) + 1} is listed by no grid")
    depth = np.zeros(G, np.int64)
    for g in range(1, G):
        a, d = g, 0
        while a != 0:
            a = parent[a]
            d += 1
            if d > G:
                fail(f"grid {g} is in a cycle of parents")
        depth[g] = d
    if depth.max() + 1 > STACK:
        fail(f"hierarchy depth {int(depth.max()) + 1} exceeds the traversal stack ({STACK})")
    if level[0] != 0:
        fail("the root is not a local grid")
    for g in range(1, G):
        p = parent[g]
        if level[g] == 0 and level[p] != 0:
            fail(f"local grid {g} hangs below subvoxel grid {p}")
        if level[g] > 0:
            if level[g] != level[p] + 1:
                fail(f"subvoxel grid {g} has level {level[g]} below a level-{level[p]} grid")
            if np.count_nonzero(child == g) != 1:
                fail(f"subvoxel grid {g} is listed in more than one voxel")

    scale = max(float(np.max(gbox[0, 3:] - gbox[0, :3])), 1e-300)
    # Boxes may stick out by a few pads of the padding rule (_grid_build): its
    # EPS_COORD term grows with the coordinates, not with the scene's size.
    tol = 1e-6 * scale + 8 * EPS_COORD * float(np.max(np.abs(gbox[0])))
    pbox = scene.prim_bounds()

    def voxel_box(g, c):
        r = gres[g]
        local = c - cell0[g]
        idx = np.array([local % r[0], (local // r[0]) % r[1], local // (r[0] * r[1])])
        w = (gbox[g, 3:] - gbox[g, :3]) / r
        lo = gbox[g, :3] + idx * w
        hi = np.where(idx + 1 < r, gbox[g, :3] + (idx + 1) * w, gbox[g, 3:])
        return np.concatenate([lo, hi])

    def inside(inner, outer):
        return bool((inner[:3] >= outer[:3] - tol).all() and (inner[3:] <= outer[3:] + tol).all())

    def must_cells(g, b, expand):
        # Voxels of g that box b overlaps: with expand, every one it may touch;
        # without, those its interior (b shrunk by tol) certainly reaches.
        r = gres[g]
        lo, hi = gbox[g, :3], gbox[g, 3:]
        e = tol if expand else -tol
        b0 = b[:3] - e
        b1 = b[3:] + e
        mid = 0.5 * (b[:3] + b[3:])
        b0 = np.where(b0 > b1, mid, b0)
        b1 = np.where(b0 > b1, mid, b1)
        i0 = np.clip(np.floor((b0 - lo) / (hi - lo) * r).astype(np.int64), 0, r - 1)
        i1 = np.clip(np.floor((b1 - lo) / (hi - lo) * r).astype(np.int64), 0, r - 1)
        zs, ys, xs = np.meshgrid(np.arange(i0[2], i1[2] + 1), np.arange(i0[1], i1[1] + 1),
                                 np.arange(i0[0], i1[0] + 1), indexing="ij")
        return (cell0[g] + (zs * r[1] + ys) * r[0] + xs).ravel()

    def point_cells(g, pts):
        # The voxel of g holding each point (as must_cells for a point box).
        r = gres[g]
        lo, hi = gbox[g, :3], gbox[g, 3:]
        ext = hi - lo
        u = np.divide(pts - lo, ext, out=np.zeros_like(pts), where=ext > 0)
        i = np.clip(np.floor(u * r), 0, r - 1).astype(np.int64)
        return cell0[g] + (i[:, 2] * r[1] + i[:, 1]) * r[0] + i[:, 0]

    # Child grids: inside the parent, listed exactly where they overlap.
    for g in range(1, G):
        p = parent[g]
        cells = ref_cell[child == g]
        if level[g] > 0:
            if not inside(gbox[g], voxel_box(p, int(cells[0]))):
                fail(f"subvoxel grid {g} pokes out of its voxel in grid {p}")
            continue
        if not inside(gbox[g], gbox[p]):
            fail(f"grid {g} pokes out of its parent {p}")
        need = set(must_cells(p, gbox[g], False).tolist())
        may = set(must_cells(p, gbox[g], True).tolist())
        have = set(cells.tolist())
        if not need <= have:
            fail(f"grid {g} is missing from {len(need - have)} voxels of grid {p} that its box overlaps")
        if not have <= may:
            fail(f"grid {g} is listed in voxels of grid {p} that its box misses")

    # Primitives: R[g] = those g holds, directly or through its subvoxel grids.
    voxel_items = [items[cs[c]:cs[c + 1]] for c in range(total)]
    held = [set() for _ in range(G)]
    for g in range(G - 1, -1, -1):
        s = held[g]
        for c in range(cell0[g], cell0[g] + ncell[g]):
            for it in voxel_items[c].tolist():
                if it >= 0:
                    s.add(it)
                elif level[-(it + 1)] > 0:
                    s |= held[-(it + 1)]
    owner = np.full(n, -1, np.int64)
    for g in np.flatnonzero(level == 0).tolist():
        for p in held[g]:
            if owner[p] >= 0:
                fail(f"primitive {p} belongs to local grids {owner[p]} and {g}")
            owner[p] = g
    if n and (owner < 0).any():
        fail(f"primitive {int(np.flatnonzero(owner < 0)[0])} is in no grid")
    for g in range(G):
        for p in held[g]:
            if level[g] == 0 and not inside(pbox[p], gbox[g]):
                fail(f"primitive {p} pokes out of its local grid {g}")
            pts = _surface_points(scene, p)
            pts = pts[np.all((pts >= gbox[g, :3] + tol) & (pts <= gbox[g, 3:] - tol), axis=1)]
            cells = np.unique(point_cells(g, pts)).tolist()
            for c in cells:
                ok = False
                for it in voxel_items[c].tolist():
                    if it == p or (it < 0 and level[-(it + 1)] > 0 and p in held[-(it + 1)]):
                        ok = True
                        break
                if not ok:
                    fail(f"primitive {p} is missing from voxel {c - cell0[g]} of grid {g}, which its surface reaches")
