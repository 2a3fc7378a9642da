"""The grid hierarchy's own order of the triangles: the slots its items name.

A query reads a triangle's vertices by the index its voxel lists, so rays that
cross one region read neighbouring rows of memory only when neighbouring
triangles have neighbouring indices.  A mesh whose file lists its triangles in
no spatial order ran 1.1-1.7x slower on the same rays (``python -m
core.bench.order``).  So a grid accel does not list scene indices: it lists
*slots*, positions in an order of its own (layout.py, ``slot_prim``), and with
``order="morton"`` it carries a copy of the triangles in that order
(``slot_tri``), sorted by the Morton code of their boxes' centres.  With
``order="auto"`` (the default) it does so only where that order is worth the
copy: where its voxel lists touch at least MORTON_GAIN fewer cache lines of
triangle rows than the scene's order does (``touched_lines``).  The traversal
maps the winning slot back to its scene index once per query, and decides a tie
at an exactly equal t by the scene indices, so every answer is the one the
scene's own order gives.

Only triangles move: spheres and cones keep their indices as slots (they are
few, and their tests read their own arrays).  The voxel lists keep their order,
each entry renamed, so a ray tests the same primitives in the same order and
every counter is unchanged.
"""

from __future__ import annotations

import numpy as np

from numba import njit

from core._jit import JIT
from core.accel._merge import box_union_by_label, morton_codes
from core.accel.layout import inverse
from core.accel.params import Choice

#: The ``order`` build parameter's choices: Morton order where it touches
#: MORTON_GAIN fewer cache lines, Morton order of the triangles' boxes'
#: centres (a copy of them, 72 bytes a triangle), or the scene's own (no copy).
ORDERS = ("auto", "morton", "scene")
#: The ``order`` parameter of every grid builder (core.accel.params).
ORDER_PARAM = Choice("the triangles' order in memory: 'morton', a copy in Morton order of their centres (72 bytes a "
                     "triangle); 'scene', the scene's own; 'auto', Morton order where its voxel lists touch a tenth "
                     "fewer cache lines", ORDERS)
#: ``order="auto"`` takes Morton order when its voxel lists touch at most
#: (1 - MORTON_GAIN) of the cache lines the scene's order touches.  The SPD
#: files' and the generators' own orders come within 1.3 % of Morton order's
#: lines, and a shuffled mesh touches 21-30 % more; below a tenth the copy's
#: memory buys nothing measurable (benchmarks/PAPER_TABLES.md).
MORTON_GAIN = 0.1
TRI_BYTES = 72  #: one triangle's row of vertices (3 x 3 float64)
LINE_BYTES = 64  #: a cache line


def morton_order(scene) -> np.ndarray:
    """int64 permutation of the scene's triangles by the Morton code
    (core.accel._merge.morton_codes, 21 bits an axis) of their bounding boxes'
    centres over the triangles' own box (so a far sphere does not crowd them
    into a few codes); equal codes keep their order."""
    nt = scene.n_triangles
    if nt == 0:
        return np.zeros(0, np.int64)
    box = scene.prim_bounds()[:nt]
    root = box_union_by_label(np.zeros(nt, np.int64), box, 1)[0]
    return np.argsort(morton_codes(box, root), kind="stable").astype(np.int64)


@njit(**JIT)
def _renamed(items, prim_slot):
    """int32 copy of ``items`` with each primitive (>= 0) renamed to its slot."""
    out = np.empty(items.shape[0], np.int32)
    for i in range(items.shape[0]):
        it = items[i]
        out[i] = prim_slot[it] if it >= 0 else it
    return out


@njit(**JIT)
def touched_lines(items, cell_start, prim_slot, nt):
    """(scene, slotted): the cache lines (LINE_BYTES) of triangle rows
    (TRI_BYTES each, the triangle in slot s at byte TRI_BYTES s) that the
    voxel lists touch, each voxel's counted once, with every triangle in the
    slot of its scene index and in slot ``prim_slot[it]``: the memory a ray
    crossing every voxel would read for its triangles under either order.

    One pass over the lists, without a branch per item: a row spans one or
    two lines, its first and last, and an entry that is not a triangle (a
    child grid, a sphere, a cone) is counted against a spare line and not
    added."""
    spare = (TRI_BYTES * nt) // LINE_BYTES + 1
    seen_scene = np.full(spare + 1, -1, np.int32)  # voxel ids fit 32 bits (layout: cell_start)
    seen_slot = np.full(spare + 1, -1, np.int32)
    scene = 0
    slot = 0
    for c in range(cell_start.shape[0] - 1):
        for k in range(cell_start[c], cell_start[c + 1]):
            it = items[k]
            tri = (it >= 0) & (it < nt)
            p = it if tri else 0
            s = prim_slot[p]
            a0 = (TRI_BYTES * p) // LINE_BYTES if tri else spare
            a1 = (TRI_BYTES * p + TRI_BYTES - 1) // LINE_BYTES if tri else spare
            b0 = (TRI_BYTES * s) // LINE_BYTES if tri else spare
            b1 = (TRI_BYTES * s + TRI_BYTES - 1) // LINE_BYTES if tri else spare
            scene += tri & (seen_scene[a0] != c)
            seen_scene[a0] = c
            scene += tri & (seen_scene[a1] != c)
            seen_scene[a1] = c
            slot += tri & (seen_slot[b0] != c)
            seen_slot[b0] = c
            slot += tri & (seen_slot[b1] != c)
            seen_slot[b1] = c
    return scene, slot


def slotted(scene, items: np.ndarray, cell_start: np.ndarray, order: str) -> tuple[dict, dict]:
    """The slot fields of a grid accel over ``scene`` whose voxel c lists
    ``items[cell_start[c]:cell_start[c + 1]]``: (make_accel's keywords,
    stats).  The keywords are ``items`` with each primitive renamed to its
    slot (children unchanged, the lists' order kept), ``slot_prim`` (slot ->
    scene index) and ``slot_tri`` (the triangles in slot order); both are
    empty where the scene's order is kept (``order="scene"``, "auto" where
    Morton order is not MORTON_GAIN better, a scene without triangles): every
    slot is then its scene index.  stats: ``order``, the one taken, and for
    "auto" ``order_lines_scene`` / ``order_lines_morton`` (touched_lines).
    ``order`` is one of ORDERS (the builders' params check it)."""
    n, nt = scene.n_prims, scene.n_triangles
    keep = {"items": items, "slot_prim": np.zeros(0, np.int64), "slot_tri": np.zeros((0, 3, 3))}
    if order == "scene" or nt == 0:
        return keep, {"order": "scene"}
    items = np.ascontiguousarray(items)
    perm = morton_order(scene)
    slot_prim = np.concatenate([perm, np.arange(nt, n, dtype=np.int64)])
    prim_slot = inverse(slot_prim)
    stats = {"order": "morton"}
    if order == "auto":
        starts = np.ascontiguousarray(cell_start, dtype=np.int64)
        stats["order_lines_scene"], stats["order_lines_morton"] = touched_lines(items, starts, prim_slot, nt)
        if stats["order_lines_morton"] > (1.0 - MORTON_GAIN) * stats["order_lines_scene"]:
            return keep, {**stats, "order": "scene"}
    return {"items": _renamed(items, prim_slot), "slot_prim": slot_prim,
            "slot_tri": np.ascontiguousarray(scene.tri_vertices[perm], dtype=np.float64)}, stats


def check_slot_maps(accel, n_prims: int) -> None:
    """The slot maps (layout.py): empty together, or slot_prim a permutation
    of the primitives that moves only the first len(slot_tri) (the
    triangles), with prim_slot its inverse."""
    sp, ps, nt = accel.slot_prim, accel.prim_slot, accel.slot_tri.shape[0]
    if accel.slot_tri.ndim != 3 or accel.slot_tri.shape[1:] != (3, 3):
        raise ValueError("invalid grid accel: slot_tri must be (triangles, 3, 3) vertices")
    if len(sp) == 0:
        if len(ps) or nt:
            raise ValueError("invalid grid accel: slot_prim is empty, so prim_slot and slot_tri must be too")
        return
    index = np.arange(n_prims)
    if sp.shape != (n_prims,) or ps.shape != (n_prims,) or nt > n_prims or nt == 0:
        raise ValueError(f"invalid grid accel: slot_prim and prim_slot must have one entry per primitive ({n_prims}) "
                         "and slot_tri one row per triangle")
    if sp.min() < 0 or sp.max() >= n_prims or not np.array_equal(ps[sp], index):
        raise ValueError("invalid grid accel: slot_prim must be a permutation of the primitives, prim_slot its inverse")
    if not np.array_equal(sp[nt:], index[nt:]) or not bool(np.all(np.isfinite(accel.slot_tri))):
        raise ValueError("invalid grid accel: only the triangles (the first len(slot_tri)) take slots other than "
                         "their index, and their vertices must be finite")


def check_slots(accel, scene) -> None:
    """ValueError unless the slot fields of grid ``accel`` fit ``scene``:
    slot_prim a permutation of its primitives that moves only triangles, with
    prim_slot its inverse, and slot_tri their vertices in slot order (or all
    three empty)."""
    check_slot_maps(accel, scene.n_prims)
    nt = len(accel.slot_tri)
    if nt and (nt != scene.n_triangles or not np.array_equal(accel.slot_tri, scene.tri_vertices[accel.slot_prim[:nt]])):
        raise ValueError("slot_tri is not the scene's triangles in slot order")
