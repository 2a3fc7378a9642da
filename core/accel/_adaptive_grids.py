"""Kernels of the adaptive-grid construction, steps 5-7: voxelize one local
grid (its primitives and child grids as items) and grow its subvoxel grids,
emitting rows of the grid table and the voxels' item lists in the encoding of
core.accel.layout.

Boxes are float64 (6,) / (k, 6): lo x, y, z, hi x, y, z.  No recursion: the
subvoxel grids of a local grid are made breadth-first from a queue, so their
ids, and every array, come out in one deterministic order.  For a crowded
voxel, ``voxelize_family`` runs the steps below it in turn: the voxel as
binning saw it (``_binned_voxel``), the primitives that go down
(``_pick_members``), their box (``_members_box``), the subvoxel grid they
would get (``_plan_subgrid``, written straight into the next queue slot), and,
within the budgets, its place in the queue.  The queue is grown once per grid,
before its voxels (``_reserve``), so the voxel loop assigns no array: numba then
adds no reference counting to it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from core._jit import INLINE, JIT
from core.accel._merge import half_area
from core.accel._robust import pad_of
from core.accel._grid_build import (
    MAX_REFS_PER_ITEM,
    THIN,
    _fill_kernel,
    fit_refs,
)

#: Cap on the references of a local grid and all its subvoxel grids together,
#: per item of the local grid: each level may list a primitive in several
#: subvoxels, so a per-grid cap alone would still compound level by level.
#: Measured on the generators' scenes: at most ~40 per item (space, 2 levels).
FAMILY_REFS_PER_ITEM = 4 * MAX_REFS_PER_ITEM
#: A cell cap no Eq. 5 grid reaches (its cells are about lambda * n): Eq. 5 uncapped.
UNCAPPED = 1 << 40


@njit(**JIT)
def eq5_resolution(box, n, density, max_cells):
    """int64 (3,): voxels per axis of a heterogeneous grid over box (6,) for n
    items, Eq. 5 with the flat/thin rule of ``_grid_build.grid_resolution``
    (its jitted twin, for the many subvoxel grids; the tests hold them equal):
    N_i = ceil(x_i / s), s = cbrt(x1 x2 x3 / (lambda n)), an axis shorter than
    THIN * s gets one voxel and s is recomputed over the others, and the
    product is capped at max_cells.
    """
    res = np.ones(3, np.int64)
    ext = np.empty(3)
    active = np.zeros(3, np.bool_)
    target = float(density) * n
    any_ext = False
    for a in range(3):
        ext[a] = max(box[3 + a] - box[a], 0.0)
        active[a] = ext[a] > 0.0
        any_ext = any_ext or active[a]
    if not (target > 0.0) or not any_ext:
        return res
    while True:
        d = 0
        vol = 1.0
        for a in range(3):
            if active[a]:
                d += 1
                vol *= ext[a]
        s = (vol / target) ** (1.0 / d)
        thin = False
        for a in range(3):
            if active[a] and ext[a] < THIN * s:
                thin = True
        if not thin or d == 1:
            break
        for a in range(3):
            if active[a] and ext[a] < THIN * s:
                active[a] = False
    for a in range(3):
        if active[a]:
            res[a] = max(1, int(min(math.ceil(ext[a] / s), float(max_cells))))
    while res[0] * res[1] * res[2] > max_cells:
        total = res[0] * res[1] * res[2]
        dims = 0
        for a in range(3):
            if res[a] > 1:
                dims += 1
        scale = (max_cells / total) ** (1.0 / max(dims, 1))
        same = True
        shrunk = np.ones(3, np.int64)
        for a in range(3):
            if res[a] > 1:
                shrunk[a] = max(1, int(res[a] * scale))
            if shrunk[a] != res[a]:
                same = False
        if same:
            big = 0
            for a in range(1, 3):
                if res[a] > res[big]:
                    big = a
            shrunk[big] -= 1
        res = shrunk
    return res


@njit(**INLINE)
def pad_epsilon(box):
    """``_grid_build.pad_epsilon`` for kernels: the binning / bounding pad of
    box (6,), by the one padding rule (``_robust.pad_of``)."""
    extent = 0.0
    ok = True
    mag = 0.0
    for a in range(3):
        if box[3 + a] < box[a]:
            ok = False
        extent = max(extent, box[3 + a] - box[a])
    for a in range(6):
        mag = max(mag, abs(box[a]))
    if not ok:
        extent = 0.0
    return pad_of(extent, mag)


@njit(**JIT)
def pad(box):
    """box (6,) grown by its own pad_epsilon on every side (a new array)."""
    e = pad_epsilon(box)
    out = box.copy()
    for a in range(3):
        out[a] -= e
        out[3 + a] += e
    return out


@njit(**INLINE)
def _clip_box(boxes, r, clip, out):
    """out (6,): box ``boxes[r]`` clipped to clip, collapsed onto clip's face where it lies outside."""
    for a in range(3):
        out[a] = min(max(boxes[r, a], clip[a]), clip[3 + a])
        out[3 + a] = max(min(boxes[r, 3 + a], clip[3 + a]), clip[a])


@njit(**JIT)
def _grow(a, need):
    if need <= a.shape[0]:
        return a
    out = np.empty(max(need, 2 * a.shape[0]), a.dtype)
    out[: a.shape[0]] = a
    return out


@njit(**JIT)
def _grow2(a, need):
    if need <= a.shape[0]:
        return a
    out = np.empty((max(need, 2 * a.shape[0]), a.shape[1]), a.dtype)
    out[: a.shape[0]] = a
    return out


# -- steps of voxelize_family -----------------------------------------------------


@njit(**INLINE)
def _count_prims(rows, a0, a1, is_prim):
    """How many of the item rows rows[a0:a1] (one voxel's) are primitives."""
    n = 0
    for t in range(a0, a1):
        if is_prim[rows[t]]:
            n += 1
    return n


@njit(**INLINE)
def _binned_voxel(g_box, g_res, c, clip):
    """clip (6,): voxel c (layout order) of the grid g_box (6,), g_res (3,) as
    binning saw it: widened by this grid's pad, so a primitive listed there for
    touching the voxel stays inside."""
    ix = c % g_res[0]
    iy = (c // g_res[0]) % g_res[1]
    iz = c // (g_res[0] * g_res[1])
    geps = pad_epsilon(g_box)
    for a, i in ((0, ix), (1, iy), (2, iz)):
        w = (g_box[3 + a] - g_box[a]) / g_res[a]
        clip[a] = g_box[a] + i * w - geps
        clip[3 + a] = (g_box[a] + (i + 1) * w if i + 1 < g_res[a] else g_box[3 + a]) + geps


@njit(**INLINE)
def _pick_members(rows, a0, a1, ibox, is_prim, clip, big_item, max_objects, nprim, member, cb):
    """member[t - a0] for the voxel's item rows rows[a0:a1]: whether rows[t] goes into its
    subvoxel grid.  Every primitive, or with big_item > 0 only the small ones
    (box clipped to the voxel clip within big_item times its half area) when
    more than max_objects of those remain.  Returns how many members; cb (6,)
    is scratch."""
    big_lim = big_item * half_area(clip)
    nsmall = 0
    for t in range(a0, a1):
        member[t - a0] = False
        if is_prim[rows[t]]:
            _clip_box(ibox, rows[t], clip, cb)
            member[t - a0] = not (big_item > 0.0 and half_area(cb) > big_lim)
            if member[t - a0]:
                nsmall += 1
    if nsmall <= max_objects:
        for t in range(a0, a1):
            member[t - a0] = is_prim[rows[t]]
        nsmall = nprim
    return nsmall


@njit(**INLINE)
def _members_box(rows, a0, a1, ibox, member, clip, cb, sbox):
    """sbox (6,): the bounding box of the members' (rows[a0:a1]) boxes clipped to the voxel clip."""
    for a in range(3):
        sbox[a] = np.inf
        sbox[3 + a] = -np.inf
    for t in range(a0, a1):
        if member[t - a0]:
            _clip_box(ibox, rows[t], clip, cb)
            for a in range(3):
                sbox[a] = min(sbox[a], cb[a])
                sbox[3 + a] = max(sbox[3 + a], cb[3 + a])


@njit(**JIT)
def _plan_subgrid(rows, a0, a1, ibox, member, nsmall, sbox, density, cells_left, sb, sres, vrows, vbox):
    """The subvoxel grid over a voxel's (rows[a0:a1]) nsmall members, before the budgets
    decide whether it is made, written to sb (6,): its box, padded like every
    grid box, so it may poke out of the voxel by that pad; sres int64 (3,): its
    voxels per axis, Eq. 5 within cells_left, coarsened to MAX_REFS_PER_ITEM
    references per member; vrows int64 (>= nsmall,): its member rows.  vbox
    (>= nsmall, 6) is scratch.  Returns (its voxel count, its references, 0 for
    a single voxel, cells_left less its Eq. 5 voxels uncapped: negative where
    cells_left decided them)."""
    sb[:] = pad(sbox)
    res = eq5_resolution(sb, nsmall, density, UNCAPPED)
    slack = cells_left - res[0] * res[1] * res[2]
    if slack < 0:
        res = eq5_resolution(sb, nsmall, density, cells_left)
    p = 0
    for t in range(a0, a1):
        if member[t - a0]:
            vrows[p] = rows[t]
            vbox[p] = ibox[rows[t]]
            p += 1
    veps = pad_epsilon(sb)
    rx, ry, rz, refs = fit_refs(vbox[:nsmall], sb, res[0], res[1], res[2], veps, MAX_REFS_PER_ITEM * nsmall)
    sres[0], sres[1], sres[2] = rx, ry, rz
    sc = rx * ry * rz
    return sc, refs if sc > 1 else 0, slack


@njit(**JIT)
def _reserve(qbox, qres, qlev, qstart, qitems, nq, grids, nrows):
    """The queue of voxelize_family (nq grids) grown to take ``grids`` more
    grids binning ``nrows`` more item rows; returns its arrays."""
    return (_grow2(qbox, nq + grids), _grow2(qres, nq + grids), _grow(qlev, nq + grids),
            _grow(qstart, nq + grids + 1), _grow(qitems, qstart[nq] + nrows))


@njit(**JIT)
def voxelize_family(gbox, res, ibox, icode, is_prim, tri, sph, cone, max_objects, max_levels,
                    density, cell_budget, sub_base, big_item):
    """Voxelize one local grid and its subvoxel grids (steps 5-7).

    gbox (6,): the local grid's (padded) box; res int64 (3,): its voxels.
    ibox (k, 6), icode int64 (k,), is_prim bool (k,): its items' boxes and
    encoded ids (primitive >= 0, child grid -(g+1)), sorted by icode class;
    tri, sph, cone: the scene's triangles, spheres and cones, so a primitive is listed only
    in the voxels its shape reaches (core.accel._grid_build, "Shapes").
    A voxel listing more than max_objects primitives gets a subvoxel grid over
    the bounding box of those primitives clipped to the voxel (Eq. 5 with the
    voxel's count), down to max_levels levels, while its cells fit in
    cell_budget and its references stay within MAX_REFS_PER_ITEM per
    primitive of the voxel, and those of all the family's grids within
    FAMILY_REFS_PER_ITEM per item of the local grid (heavily overlapping
    primitives would otherwise multiply references level by level); its
    primitives then leave the voxel, which lists the subvoxel
    grid ``-(sub_base + j + 1)`` instead (child grids stay listed directly).
    With big_item > 0, primitives whose box clipped to the voxel has more
    than big_item times the voxel's half area stay in the voxel too, and the
    subvoxel grid covers the others, when more than max_objects of those
    remain (else it covers all, as above).

    Returns (gbox (G, 6), gres int64 (G, 3), glevel int64 (G,), counts int64
    (C,) items per voxel, items int64 (M,), margin), the local grid first,
    voxels of each grid in layout order.  ``margin``: the least, over every
    subvoxel grid planned, of the cells then left in cell_budget less the
    grid's Eq. 5 voxels uncapped (and cell_budget less the family's cells):
    negative where the budget decided something; any cell_budget smaller
    by at most a margin >= 0 gives the same family (so local grids may be
    voxelized side by side under a budget that assumes the others take
    nothing, then checked: core.accel.adaptive._flatten).
    """
    k = ibox.shape[0]
    # Queue of grids: box, res, level, and the item rows each one bins.
    qbox = np.empty((1, 6))
    qbox[0] = gbox
    qres = np.empty((1, 3), np.int64)
    qres[0] = res
    qlev = np.zeros(1, np.int64)
    qstart = np.zeros(2, np.int64)
    qstart[1] = k
    qitems = np.arange(k)
    nq = 1
    used = res[0] * res[1] * res[2]
    counts = np.empty(max(used, 8), np.int64)
    items = np.empty(max(2 * k, 8), np.int64)
    ncell = 0
    nitem = 0
    ref_budget = FAMILY_REFS_PER_ITEM * max(k, 1)
    ref_used = 0
    margin = cell_budget - used  # the least slack of the cell budget over every decision
    clip = np.empty(6)
    sbox = np.empty(6)
    cb = np.empty(6)
    member = np.empty(max(k, 1), np.bool_)  # a voxel lists each item row at most once
    vbox = np.empty((max(k, 1), 6))
    qi = 0
    while qi < nq:
        g_box = qbox[qi].copy()
        g_res = qres[qi].copy()
        lev = qlev[qi]
        nc = g_res[0] * g_res[1] * g_res[2]
        # Bin by the shared padding rule; rows: item rows per voxel, ascending.
        cstart, rows = _fill_kernel(ibox, icode, qitems[qstart[qi]:qstart[qi + 1]], tri, sph, cone,
                                    g_box, g_res[0], g_res[1], g_res[2], pad_epsilon(g_box))
        if qi == 0:
            ref_used += cstart[nc]  # subvoxel grids count theirs when made
        counts = _grow(counts, ncell + nc)
        items = _grow(items, nitem + cstart[nc])
        if lev < max_levels:  # room for a subvoxel grid in every crowded voxel
            crowded = 0
            crowded_rows = 0
            for c in range(nc):
                nprim = _count_prims(rows, cstart[c], cstart[c + 1], is_prim)
                if nprim > max_objects:
                    crowded += 1
                    crowded_rows += nprim
            qbox, qres, qlev, qstart, qitems = _reserve(qbox, qres, qlev, qstart, qitems, nq, crowded, crowded_rows)
        # Emit each voxel, or a subvoxel grid in its place (queue slot nq).
        for c in range(nc):
            a0 = cstart[c]
            a1 = cstart[c + 1]
            sub = -1  # the queue entry of the voxel's subvoxel grid, once made
            nsmall = 0
            nprim = _count_prims(rows, a0, a1, is_prim)
            if lev < max_levels and nprim > max_objects:
                _binned_voxel(g_box, g_res, c, clip)
                nsmall = _pick_members(rows, a0, a1, ibox, is_prim, clip, big_item, max_objects, nprim, member, cb)
                _members_box(rows, a0, a1, ibox, member, clip, cb, sbox)
                q0 = qstart[nq]
                sc, srefs, slack = _plan_subgrid(rows, a0, a1, ibox, member, nsmall, sbox, density,
                                                 cell_budget - used, qbox[nq], qres[nq], qitems[q0:], vbox)
                margin = min(margin, slack)
                if sc > 1 and used + sc <= cell_budget and ref_used + srefs <= ref_budget:
                    ref_used += srefs
                    used += sc
                    qlev[nq] = lev + 1
                    qstart[nq + 1] = q0 + nsmall
                    sub = nq
                    nq += 1
            if sub < 0:
                counts[ncell + c] = a1 - a0
                for t in range(a0, a1):
                    items[nitem] = icode[rows[t]]
                    nitem += 1
            else:
                # The voxel keeps its child grids and big primitives, then the subvoxel grid.
                counts[ncell + c] = a1 - a0 - nsmall + 1
                for t in range(a0, a1):
                    if not member[t - a0]:
                        items[nitem] = icode[rows[t]]
                        nitem += 1
                # grid sub_base + sub - 1 (queue entry 0 is the local grid), as -(id + 1)
                items[nitem] = -(sub_base + sub)
                nitem += 1
        ncell += nc
        qi += 1
    return qbox[:nq].copy(), qres[:nq].copy(), qlev[:nq].copy(), counts[:ncell].copy(), items[:nitem].copy(), margin
