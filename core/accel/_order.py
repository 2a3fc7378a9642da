"""The grid hierarchy's own order of the triangles: the slots its items name.

A query reads a triangle's vertices by the index its voxel lists, so rays that
cross one region read neighbouring rows of memory only when neighbouring
triangles have neighbouring indices.  A mesh whose file lists its triangles in
no spatial order ran 1.1-1.7x slower on the same rays (``python -m
core.bench.order``).  So a grid accel does not list scene indices: it lists
*slots*, positions in an order of its own (layout.py, ``slot_prim``), and with
``order="morton"`` it carries a copy of the triangles in that order
(``slot_tri``), sorted by the Morton code of their centroids.  The traversal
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

from core.accel.layout import inverse
from core.accel.params import Choice

#: The ``order`` build parameter's choices: Morton order of the triangles'
#: centroids (a copy of them, 72 bytes a triangle), or the scene's own (no copy).
ORDERS = ("morton", "scene")
#: The ``order`` parameter of every grid builder (core.accel.params).
ORDER_PARAM = Choice("the triangles' order in memory: Morton order of their centroids (a copy, 72 bytes a triangle) "
                     "or the scene's own", ORDERS)
MORTON_BITS = 21  #: bits an axis of a Morton code (63 in all)


def _spread(q: np.ndarray) -> np.ndarray:
    """uint64 ``q`` (< 2^21) with two zero bits after each of its bits."""
    q = q & np.uint64(0x1FFFFF)
    q = (q | q << np.uint64(32)) & np.uint64(0x1F00000000FFFF)
    q = (q | q << np.uint64(16)) & np.uint64(0x1F0000FF0000FF)
    q = (q | q << np.uint64(8)) & np.uint64(0x100F00F00F00F00F)
    q = (q | q << np.uint64(4)) & np.uint64(0x10C30C30C30C30C3)
    q = (q | q << np.uint64(2)) & np.uint64(0x1249249249249249)
    return q


def morton_codes(points: np.ndarray, lo: np.ndarray, hi: np.ndarray, bits: int = MORTON_BITS) -> np.ndarray:
    """uint64 Morton codes (Z-order) of ``points`` (n, 3), each axis quantised
    to ``bits`` bits (at most MORTON_BITS) over the box [lo, hi]: bit b of
    axis a is bit 3 b + a of the code (x lowest)."""
    if not 1 <= bits <= MORTON_BITS:
        raise ValueError(f"morton_codes: bits={bits} must be 1..{MORTON_BITS}")
    lo = np.asarray(lo, np.float64)
    hi = np.asarray(hi, np.float64)
    span = np.where(hi > lo, hi - lo, 1.0)
    top = float((1 << bits) - 1)
    q = np.nan_to_num(np.clip((np.asarray(points, np.float64) - lo) / span * top, 0.0, top)).astype(np.uint64)
    return _spread(q[:, 0]) | _spread(q[:, 1]) << np.uint64(1) | _spread(q[:, 2]) << np.uint64(2)


def morton_order(tri_vertices: np.ndarray) -> np.ndarray:
    """int64 permutation of the triangles (nt, 3, 3) by the Morton code of
    their centroids over the centroids' own box (so one far primitive does
    not crowd the rest into a few codes); equal codes keep their order."""
    if len(tri_vertices) == 0:
        return np.zeros(0, np.int64)
    c = tri_vertices.mean(axis=1)
    return np.argsort(morton_codes(c, c.min(axis=0), c.max(axis=0)), kind="stable").astype(np.int64)


def slotted(scene, items: np.ndarray, order: str) -> dict:
    """The slot fields of a grid accel over ``scene`` (make_accel's keywords):
    ``items`` with each primitive renamed to its slot (children unchanged, the
    lists' order kept), ``slot_prim`` (slot -> scene index) and ``slot_tri``
    (the triangles in slot order).  Both are empty for ``order="scene"`` and
    for a scene without triangles: every slot is then its scene index."""
    if order not in ORDERS:
        raise ValueError(f"slotted: order {order!r} is not one of {ORDERS}")
    n, nt = scene.n_prims, scene.n_triangles
    if order == "scene" or nt == 0:
        return {"items": items, "slot_prim": np.zeros(0, np.int64), "slot_tri": np.zeros((0, 3, 3))}
    perm = morton_order(scene.tri_vertices)
    slot_prim = np.concatenate([perm, np.arange(nt, n, dtype=np.int64)])
    prim_slot = inverse(slot_prim)
    items = np.array(items, dtype=np.int64)
    prims = items >= 0
    items[prims] = prim_slot[items[prims]]
    return {"items": items, "slot_prim": slot_prim,
            "slot_tri": np.ascontiguousarray(scene.tri_vertices[perm], dtype=np.float64)}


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
