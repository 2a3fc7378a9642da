"""The traversal kernels every accel shares: nearest hit and any hit.

``closest_hit`` / ``any_hit`` dispatch on ``acc.kind[0]``: KIND_GRID runs the
grid-hierarchy traversal below (a regular grid is a hierarchy of one grid,
adaptive grids are the full hierarchy); KIND_BVH runs core.accel._bvh_kernels;
KIND_BRUTE loops over every primitive.  Each traversal is one kernel with a
``shadow`` flag for both queries.  The box test, the successor ``next_up`` and
every rounding margin are core.accel._robust's, shared by all accels.

Ties: when two primitives are hit at exactly the same t, the smaller global
index wins, in brute force and in every accel, so results are
deterministic and identical across accels.

A grid hierarchy's items name slots, its own order of the primitives
(layout.py, core.accel._order): the traversal tests ``acc.slot_tri`` (or the
scene's triangles, where the accel keeps the scene's order), mailboxes by
slot, decides a tie by the slots' scene indices (``slot_before``) and maps
the winner to its scene index once, in ``grid_traverse`` (``grid_walk``
answers in slots).

Grid hierarchy traversal
------------------------
Iterative 3D-DDA (Amanatides & Woo 1987) over the grid at the top of an
explicit stack of frames.  A voxel's items are tested in list order: a
primitive once per ray (mailbox ``scratch.mailbox[p] == stamp``); a child grid
``-(g + 1)`` is screened once per ray, where the ray first meets it in a
voxel's list: the exact slab test over [tmin, best hit] (the paper's
ray-box cull).  A miss is mailboxed for good (the best hit only shrinks); a
hit [t0, t1] is entered at once when t0 lies within the voxel (t0 <= voxel exit
or best hit, plus T_MARGIN relative), else it waits in ``scratch.child_t``
and a later voxel of the same parent, which lists it too because the ray
reaches the child's box there, enters it with a comparison.  Entering pushes
the parent's frame (with the cursor into the voxel's item list) and traverses
the child over [t0, min(t1, best hit)]; then the parent resumes with the
voxel's next item.  (Before: a six-comparison prefilter of the ray's segment
in the voxel against the child's box in every voxel listing it, then the
slab test: 7.4 screenings a teapot eye ray for 5.1 distinct children.)
After a voxel the ray steps to the next one, and the
frame stops once that step leaves the grid or the new voxel starts beyond
t_lim = min(grid exit, best hit) by more than a rounding margin (the best hit
lay in the voxel just done; the margin keeps a voxel from being left early).
t_lim follows every new best hit.

``grid_traverse`` enters the root grid and hands the ray to ``grid_walk``,
which traverses any grid of the hierarchy over a given interval (the packet
traversal hands it the grids too fine for a packet, lane by lane).

Frame layout (row d of the scratch stacks):

- ``istack[d]``: grid id, voxel steps left on x, y, z, item cursor, item end,
  cell (the voxel's index into ``cell_start``)
- ``fstack[d]``: tMax x, y, z, tDelta x, y, z, t_lim

A voxel whose bit in ``cell_bits`` is clear is empty and stepped over
without reading ``cell_start`` (a table 64 times larger).

Step directions are not stored: they are the signs of the ray's direction
(0 for a component that is 0.0 or -0.0, which then never steps).  The voxel is
kept as its cell index, moved by +-1, +-rx or +-rx*ry per step, and as the
number of voxels left before the grid's far side on each axis, so a step is an
add, a decrement and a sign test.  That bounds a grid's walk too: every step
takes one of the three counts down and the walk stops once one is below 0,
so a ray whose t arithmetic went wrong (NaN or inf tMax, which always step one
axis) still leaves after at most rx + ry + rz + 6 steps.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from core._jit import INLINE, JIT, KERNEL
from core.accel._bvh_kernels import bvh_traverse
from core.accel._prims import hit_cone, hit_prim_pre, hit_sphere, hit_triangle_pre, prim_kind, woop_setup
from core.accel._robust import T_MARGIN, next_up, slab
from core.accel.layout import (
    KIND_BVH,
    KIND_GRID,
    NSTATS,
    STACK,
    STAT_EMPTY,
    STAT_GRID_ENTRIES,
    STAT_QUERIES,
    STAT_STEPS,
    STAT_TESTS_CONE,
    STAT_TESTS_SPHERE,
    STAT_TESTS_TRI,
    Scratch,
)

INF = np.inf
#: Largest mailbox stamp (int32; _next_stamp starts again below it).
MAX_STAMP = np.iinfo(np.int32).max


@njit(**JIT)
def new_scratch(n_prims, n_grids):
    """Per-chunk working memory (layout.Scratch) for ``n_prims`` primitives and
    ``n_grids`` grids; callable from kernels.  One per thread, reused by every
    ray of the chunk."""
    return Scratch(
        np.full(n_prims + n_grids, -1, np.int32),
        np.full((n_grids, 2), INF),
        np.zeros(1, np.int64),
        np.zeros((STACK, 8), np.int64),
        np.zeros((STACK, 8), np.float64),
        np.zeros(NSTATS, np.int64),
    )


@njit(**INLINE)
def _next_stamp(scratch):
    """The query's mailbox stamp (layout.Scratch: int32 stamps, half the
    mailbox's bytes): the next ray id; once the ids would pass int32 the
    mailbox is cleared and they start again, so a stamp never meets an old
    ray's."""
    if scratch.ray_id[0] >= MAX_STAMP:
        scratch.mailbox[:] = -1
        scratch.ray_id[0] = 0
    scratch.ray_id[0] += 1
    return np.int32(scratch.ray_id[0])


@njit(**INLINE)
def skip_in_next_query(scratch, acc, p):
    """The next grid query on ``scratch`` does not test primitive p (a scene
    index): its slot's mailbox entry gets that query's stamp ahead
    (``_next_stamp``).  For a ray that leaves p's surface and cannot meet it
    again (a triangle's shadow ray, offset to the side it travels).  Other
    accels test p, and miss it."""
    if acc.kind[0] != KIND_GRID or scratch.ray_id[0] >= MAX_STAMP:
        return
    if acc.prim_slot.shape[0] != 0:
        p = acc.prim_slot[p]
    scratch.mailbox[p] = scratch.ray_id[0] + 1


@njit(**INLINE)
def slot_before(slot_prim, a, b):
    """The tie rule in slots: true when slot b holds a hit (b >= 0) and slot
    a's scene index is the smaller (layout.slot_prim; empty: slots are scene
    indices)."""
    if b < 0:
        return False
    if slot_prim.shape[0] == 0:
        return a < b
    return slot_prim[a] < slot_prim[b]


@njit(**INLINE)
def slot_scene(slot_prim, s):
    """The scene index of slot s; -1 (no hit) stays -1."""
    if s < 0 or slot_prim.shape[0] == 0:
        return s
    return np.int64(slot_prim[s])


@njit(**KERNEL)
def _n_prims(geom):
    return geom.tri.shape[0] + geom.sph.shape[0] + geom.cone.shape[0]


@njit(**INLINE)
def voxel_listed(cell_bits, cell):
    """True when voxel ``cell`` lists any item: its bit in ``cell_bits``
    (layout.py), read without touching ``cell_start``."""
    return (cell_bits[cell >> 6] >> (cell & 63)) & 1 != 0


@njit(**INLINE)
def _axis_setup(lo, cs, inv_cs, r, inv, t0, p):
    """DDA set-up on one axis of a grid from ``lo`` with ``r`` voxels of edge
    ``cs`` (reciprocal ``inv_cs``, 0 for a zero edge), at the entry point
    coordinate p = o + t0 d, with ``inv`` = 1 / d: (voxel index, voxels left
    before the index leaves the grid, tMax, tDelta).  An axis that never
    steps (tMax inf) gets r + 1 voxels left."""
    # Truncation: below 0 clamps to 0 as floor would; min/max, not branches.
    i = min(max(int((p - lo) * inv_cs), 0), r - 1)
    if inv > 0.0 and inv < INF:
        return i, r - 1 - i, t0 + (lo + (i + 1) * cs - p) * inv, cs * inv
    if inv < 0.0 and inv > -INF:
        return i, i, t0 + (lo + i * cs - p) * inv, -cs * inv
    return i, r + 1, INF, INF


@njit(**INLINE)
def _enter(acc, g, ox, oy, oz, dx, dy, dz, idx, idy, idz, stx, sty, stz, t0):
    """DDA set-up of grid g of ``acc`` for the ray entering it at t0: (cell,
    voxels left on x, y, z, cell strides of a y and a z step, tMax x, y, z,
    tDelta x, y, z)."""
    box = acc.grid_box
    cs = acc.grid_cell
    rx = acc.grid_res[g, 0]
    ry = acc.grid_res[g, 1]
    rz = acc.grid_res[g, 2]
    ix, nx, tmx, tdx = _axis_setup(box[g, 0], cs[g, 0], cs[g, 3], rx, idx, t0, ox + t0 * dx)
    iy, ny, tmy, tdy = _axis_setup(box[g, 1], cs[g, 1], cs[g, 4], ry, idy, t0, oy + t0 * dy)
    iz, nz, tmz, tdz = _axis_setup(box[g, 2], cs[g, 2], cs[g, 5], rz, idz, t0, oz + t0 * dz)
    cell = acc.grid_cell0[g] + (iz * ry + iy) * rx + ix
    return cell, nx, ny, nz, sty * rx, stz * rx * ry, tmx, tmy, tmz, tdx, tdy, tdz


@njit(**KERNEL)
def brute_closest(geom, scratch, ox, oy, oz, dx, dy, dz, tmin, tmax):
    """Nearest hit over every primitive: (t, prim), (inf, -1) on a miss."""
    w = woop_setup(ox, oy, oz, dx, dy, dz)
    n = _n_prims(geom)
    t_best = tmax
    p_best = -1
    for p in range(n):
        # Strict <: in ascending order, the smallest index wins a tie.
        t = hit_prim_pre(geom, p, ox, oy, oz, dx, dy, dz, w, tmin, t_best)
        if t < t_best:
            t_best = t
            p_best = p
    c = scratch.counters
    c[STAT_QUERIES] += 1
    c[STAT_TESTS_TRI] += geom.tri.shape[0]
    c[STAT_TESTS_SPHERE] += geom.sph.shape[0]
    c[STAT_TESTS_CONE] += geom.cone.shape[0]
    if p_best < 0:
        return INF, -1
    return t_best, p_best


@njit(**KERNEL)
def brute_any(geom, scratch, ox, oy, oz, dx, dy, dz, tmin, tmax):
    """Any hit in (tmin, tmax) over every primitive, stopping at the first."""
    w = woop_setup(ox, oy, oz, dx, dy, dz)
    c = scratch.counters
    c[STAT_QUERIES] += 1
    for p in range(_n_prims(geom)):
        c[STAT_TESTS_TRI + prim_kind(geom, p)] += 1
        t = hit_prim_pre(geom, p, ox, oy, oz, dx, dy, dz, w, tmin, tmax)
        if t < tmax:
            return True
    return False


@njit(**INLINE)
def grid_traverse(geom, acc, scratch, ox, oy, oz, dx, dy, dz, tmin, tmax, shadow):
    """Traverse the grid hierarchy ``acc``: (t, prim) of the nearest hit in
    (tmin, tmax), prim a scene index, (inf, -1) on a miss.  With ``shadow``
    true it returns at the first hit found (any hit), t and prim of that hit."""
    t, s = grid_traverse_slots(geom, acc, scratch, ox, oy, oz, dx, dy, dz, tmin, tmax, shadow)
    return t, slot_scene(acc.slot_prim, s)


@njit(**INLINE)
def grid_traverse_slots(geom, acc, scratch, ox, oy, oz, dx, dy, dz, tmin, tmax, shadow):
    """``grid_traverse`` with the hit as a slot."""
    # --- Enter the root grid.
    ok, t0, t1 = slab(acc.grid_box, 0, ox, oy, oz, 1.0 / dx, 1.0 / dy, 1.0 / dz, tmin, tmax)
    stamp = _next_stamp(scratch)  # every query takes one, hit or miss (skip_in_next_query)
    scratch.counters[STAT_QUERIES] += 1
    if not ok:
        return INF, -1
    return grid_walk(geom, acc, scratch, stamp, ox, oy, oz, dx, dy, dz, tmin, tmax, shadow, 0, t0, t1)


@njit(**INLINE)
def grid_walk(geom, acc, scratch, stamp, ox, oy, oz, dx, dy, dz, tmin, tmax, shadow, g0, t_in, t_out):
    """``grid_traverse`` from grid ``g0`` of the hierarchy, which the ray
    crosses over [t_in, t_out] (its slab interval, inside [tmin, tmax]), with
    mailbox stamp ``stamp`` (``_next_stamp``): the nearest hit (any hit with
    ``shadow``) in (tmin, tmax) among g0's items and its children's, as (t,
    slot), (inf, -1) on a miss.  The packet traversal hands child grids to it lane by lane
    (core.accel._packet)."""
    nt = geom.tri.shape[0]
    ns = geom.sph.shape[0]
    n_prims = nt + ns + geom.cone.shape[0]
    mailbox = scratch.mailbox
    child_t = scratch.child_t
    istack = scratch.istack
    fstack = scratch.fstack
    cnt = scratch.counters
    grid_box = acc.grid_box
    grid_res = acc.grid_res
    cell_start = acc.cell_start
    cell_bits = acc.cell_bits
    items = acc.items
    w = woop_setup(ox, oy, oz, dx, dy, dz)
    # Reciprocal directions: inf (of the sign of d) for 0.0 and -0.0.
    idx = 1.0 / dx
    idy = 1.0 / dy
    idz = 1.0 / dz
    stx = 1 if dx > 0.0 else (-1 if dx < 0.0 else 0)
    sty = 1 if dy > 0.0 else (-1 if dy < 0.0 else 0)
    stz = 1 if dz > 0.0 else (-1 if dz < 0.0 else 0)
    t_best = tmax
    hi = tmax
    p_best = -1
    slot_prim = acc.slot_prim
    tri = acc.slot_tri if acc.slot_tri.shape[0] != 0 else geom.tri  # the triangles the slots index
    sph = geom.sph
    sph_inside = geom.sph_inside
    cone = geom.cone
    cone_inside = geom.cone_inside
    nts = nt + ns
    n_tri = 0
    n_sph = 0
    n_cone = 0
    n_steps = 0
    n_empty = 0
    n_entries = 0

    # --- Enter grid g0 (the root, for a whole query).
    g = g0
    cell, nx, ny, nz, cy, cz, tmx, tmy, tmz, tdx, tdy, tdz = _enter(acc, g, ox, oy, oz, dx, dy, dz, idx, idy, idz,
                                                                    stx, sty, stz, t_in)
    t_lim = t_out
    n_entries += 1
    depth = 0
    cursor = -1
    end = -1

    while True:
        # --- Start a voxel: find its item list.
        if cursor < 0:
            n_steps += 1
            if voxel_listed(cell_bits, cell):
                # The int32 tables (layout.py) widened once, at the load: the
                # loop's indices stay int64 (mixed widths cost eye rays ~4 %).
                cursor = np.int64(cell_start[cell])
                end = np.int64(cell_start[cell + 1])
            else:  # empty: stepped over on its bit, cell_start untouched
                n_empty += 1
                cursor = 0
                end = 0

        # --- Test the voxel's items from the cursor on.
        descended = False
        while cursor < end:
            it = np.int64(items[cursor])
            cursor += 1
            if it >= 0:
                if mailbox[it] == stamp:
                    continue
                mailbox[it] = stamp
                if it < nt:
                    n_tri += 1
                    t = hit_triangle_pre(tri, it, w, tmin, hi)
                elif it < nts:
                    n_sph += 1
                    t = hit_sphere(sph, sph_inside, it - nt, ox, oy, oz, dx, dy, dz, tmin, hi)
                else:
                    n_cone += 1
                    t = hit_cone(cone, cone_inside, it - nts, ox, oy, oz, dx, dy, dz, tmin, hi)
                if t < t_best or (t == t_best and slot_before(slot_prim, it, p_best)):
                    t_best = t
                    p_best = it
                    if shadow:
                        break
                    # Inclusive bound from now on, so a tie at t_best is seen (tie rule).
                    hi = next_up(t_best)
                    t_lim = min(t_lim, t_best)
                continue
            # --- A child grid: screened once per ray, entered in the voxel
            # where the ray reaches it.
            cg = -it - 1
            tb = min(tmx, tmy, tmz, t_lim)  # voxel exit or best hit (t_lim <= t_best)
            if mailbox[n_prims + cg] == stamp:
                # Screened in an earlier voxel: its interval waits in child_t
                # (t0 inf once entered or missed).
                c0 = child_t[cg, 0]
                if c0 > tb + T_MARGIN * abs(tb):
                    continue
                c1 = min(child_t[cg, 1], t_best)
                ok = c0 <= c1
            else:
                mailbox[n_prims + cg] = stamp
                ok, c0, c1 = slab(grid_box, cg, ox, oy, oz, idx, idy, idz, tmin, t_best)
                if not ok:
                    child_t[cg, 0] = INF  # missed (t_best only shrinks)
                    continue
                if c0 > tb + T_MARGIN * abs(tb):
                    # The ray reaches it in a later voxel, which lists it too.
                    child_t[cg, 0] = c0
                    child_t[cg, 1] = c1
                    continue
            child_t[cg, 0] = INF
            if not ok or depth + 1 >= STACK:
                continue  # (the builders reject hierarchies deeper than STACK)
            # Push the parent's frame; it resumes at the voxel's next item.
            istack[depth, 0] = g
            istack[depth, 1] = nx
            istack[depth, 2] = ny
            istack[depth, 3] = nz
            istack[depth, 4] = cursor
            istack[depth, 5] = end
            istack[depth, 6] = cell
            fstack[depth, 0] = tmx
            fstack[depth, 1] = tmy
            fstack[depth, 2] = tmz
            fstack[depth, 3] = tdx
            fstack[depth, 4] = tdy
            fstack[depth, 5] = tdz
            fstack[depth, 6] = t_lim
            depth += 1
            g = cg
            cell, nx, ny, nz, cy, cz, tmx, tmy, tmz, tdx, tdy, tdz = _enter(acc, g, ox, oy, oz, dx, dy, dz, idx, idy,
                                                                            idz, stx, sty, stz, c0)
            t_lim = c1
            n_entries += 1
            cursor = -1
            descended = True
            break
        if descended:
            continue
        if shadow and p_best >= 0:
            break

        # --- Voxel done: step; stop this grid once the step leaves it or the
        # voxel left holds the best hit (the new voxel starts after t_lim).
        if tmx <= tmy and tmx <= tmz:
            cell += stx
            nx -= 1
            t_vin = tmx  # the new voxel's entry t
            tmx += tdx
            done = nx < 0
        elif tmy <= tmz:
            cell += cy
            ny -= 1
            t_vin = tmy
            tmy += tdy
            done = ny < 0
        else:
            cell += cz
            nz -= 1
            t_vin = tmz
            tmz += tdz
            done = nz < 0
        if not (done | (t_vin > t_lim + T_MARGIN * abs(t_vin))):
            cursor = -1
            continue

        # --- Leave this grid: the query ends at the root, else the parent resumes.
        if depth == 0:
            break
        depth -= 1
        g = istack[depth, 0]
        nx = istack[depth, 1]
        ny = istack[depth, 2]
        nz = istack[depth, 3]
        cursor = istack[depth, 4]
        end = istack[depth, 5]
        cell = istack[depth, 6]
        tmx = fstack[depth, 0]
        tmy = fstack[depth, 1]
        tmz = fstack[depth, 2]
        tdx = fstack[depth, 3]
        tdy = fstack[depth, 4]
        tdz = fstack[depth, 5]
        t_lim = min(fstack[depth, 6], t_best)
        rx = grid_res[g, 0]
        cy = sty * rx
        cz = stz * rx * grid_res[g, 1]

    cnt[STAT_TESTS_TRI] += n_tri
    cnt[STAT_TESTS_SPHERE] += n_sph
    cnt[STAT_TESTS_CONE] += n_cone
    cnt[STAT_STEPS] += n_steps
    cnt[STAT_EMPTY] += n_empty
    cnt[STAT_GRID_ENTRIES] += n_entries
    if p_best < 0:
        return INF, -1
    return t_best, p_best


@njit(**INLINE)
def closest_hit(geom, acc, scratch, ox, oy, oz, dx, dy, dz, tmin, tmax):
    """Nearest hit in (tmin, tmax): (t float, prim int), (inf, -1) on a miss.

    ``geom`` layout.Geometry, ``acc`` layout.AccelArrays, ``scratch`` from
    ``new_scratch`` (its mailbox sized for this geometry and accel)."""
    if acc.kind[0] == KIND_GRID:
        return grid_traverse(geom, acc, scratch, ox, oy, oz, dx, dy, dz, tmin, tmax, False)
    if acc.kind[0] == KIND_BVH:
        return bvh_traverse(geom, acc, scratch, ox, oy, oz, dx, dy, dz, tmin, tmax, False)
    return brute_closest(geom, scratch, ox, oy, oz, dx, dy, dz, tmin, tmax)


@njit(**INLINE)
def any_hit(geom, acc, scratch, ox, oy, oz, dx, dy, dz, tmin, tmax):
    """True if anything is hit in (tmin, tmax) (shadow rays); stops at the first hit."""
    if acc.kind[0] == KIND_GRID:
        t, p = grid_traverse(geom, acc, scratch, ox, oy, oz, dx, dy, dz, tmin, tmax, True)
        return p >= 0
    if acc.kind[0] == KIND_BVH:
        t, p = bvh_traverse(geom, acc, scratch, ox, oy, oz, dx, dy, dz, tmin, tmax, True)
        return p >= 0
    return brute_any(geom, scratch, ox, oy, oz, dx, dy, dz, tmin, tmax)
