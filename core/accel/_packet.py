"""Packet traversal of the grid hierarchy: up to LANES coherent rays at once.

Coherent grid traversal after Wald, Ize, Kensler, Knoll & Parker ("Ray
Tracing Animated Scenes using Coherent Grid Traversal", SIGGRAPH 2006): the
packet walks a grid slice by slice along its dominant axis k (the axis of
the largest component of the lanes' summed direction; every lane's d[k] has
that sign, or the lane is traced alone by the scalar traversal).  In each
slice every lane's segment (its interval in the grid, cut to the slice and to
its best hit so far) spans a range on the two other axes u and v; the packet
visits the voxels of the slice that the union of those ranges covers, and in
each voxel only the lanes whose own range overlaps it (a lane mask, one bit
per lane of an int64):

- a primitive is tested once per lane (per packet, ``seen`` holds the mask of
  lanes that tested it) with the scalar float64 tests of core.accel._prims,
  so a lane's t and primitive are exactly those of the scalar traversal and
  of brute force: its nearest hit is the minimum over a superset of the
  primitives the scalar DDA tests (ties to the smaller index);
- a child grid is tried once per lane by the exact slab test over
  [tmin, best hit]; the lanes that pass enter it together, the parent's frame
  is pushed, and the packet walks the child's slices with those lanes alone.

A grid too fine for the packet is not walked as one (``_too_fine``): where
the lanes enter it and where they leave it, their points span its voxels on
u and v, and when a voxel would hold fewer than MIN_LANES_PER_VOXEL of them
on average, each lane walks that grid and its children alone
(``_walk_lanes``: the scalar traversal's ``grid_walk`` from that grid, over
the lane's own interval, below its best hit), and the packet goes on with
the grid's next item.  The root grid too: then the whole packet goes lane
by lane.  Slices of a grid whose voxels hold one or two lanes cost more
than the scalar DDA's steps; fine leaf grids and large scenes are where
packets used to lose.

A lane is finished in a grid once the slice it would enter next starts
beyond min(grid exit, best hit) by more than T_MARGIN (core.accel._robust:
the same margin as the scalar DDA), so a packet stops as early as its last
lane.  In any-hit mode (``shadow``) a lane stops at its first hit.

Conservative ranges: a lane's t interval in a slice is widened by T_MARGIN
relative, and its u and v extent by 4 SPAN_PAD of the magnitude of the terms
of o + t d (core.accel._robust), so rounding can only
add voxels, never drop one; an extra voxel costs tests, not exactness.

Lanes in SIMD: a slice's lane extents are one branch-free loop over all
LANES lanes (``_slice``: AVX2 ``ymm`` code, int32 voxel indices so that
their conversion vectorises), which also leaves the mask of lanes in each
voxel column and row of the slice, so a voxel's lanes are one AND
(``_cell_mask``).  A triangle met by at least VEC_LANES lanes of a packet
whose lanes share the watertight test's axes is tested for every lane at
once (``_tri_lanes``: the scalar test's float64 operations in the same
order, so bit-identical t); fewer lanes are tested one by one.

Where it stands (benchmarks/PAPER_TABLES.md, "Packets" and "Packets hand
fine grids to their lanes"): exact on every lane; on the adaptive grids of
the SPD views (384 x 384, 1 thread) 1.03-1.15x faster than ray by ray on
eye and shadow rays, and even (1.00-1.03x) on the 1.6M-triangle teapot,
where whole packets lost (0.64x / 0.51x) before fine grids went lane by lane.
``core.intersect`` / ``occluded`` take ``packets=True`` when asked; the
renderer traces ray by ray (its statistics are per lattice point, and a
packet's counts are not).

Counters: each lane counts as a query and adds the voxels it visits (N_TS),
the grids it enters (N_BIT) and the tests it makes (N_IT), whether in the
packet or in a walk of its own; the packet adds 1 to STAT_PACKETS and its
voxels, once each, to STAT_PACKET_STEPS (none for the grids its lanes walk
alone).
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from core._jit import INLINE, JIT, KERNEL
from core.accel._bvh_kernels import bvh_traverse
from core.accel._prims import hit_cone, hit_sphere, hit_triangle_pre, woop_setup
from core.accel._robust import SPAN_PAD, T_MARGIN, next_up, slab
from core.accel._traverse import (
    _next_stamp,
    brute_any,
    brute_closest,
    grid_traverse_slots,
    grid_walk,
    slot_before,
    slot_scene,
    voxel_listed,
)
from core.accel.layout import (
    KIND_BRUTE,
    KIND_GRID,
    LANES,
    STACK,
    STAT_EMPTY,
    STAT_GRID_ENTRIES,
    STAT_PACKET_STEPS,
    STAT_PACKETS,
    STAT_QUERIES,
    STAT_STEPS,
    STAT_TESTS_CONE,
    STAT_TESTS_SPHERE,
    STAT_TESTS_TRI,
    Packet,
)

INF = np.inf
PAD = 4.0 * SPAN_PAD  #: relative pad of a lane's u / v extent (module doc)
COHERENT_COS = 0.98  #: ``coherent``: cosine of the widest angle between a lane and the packet's mean
COHERENT_COS2 = COHERENT_COS * COHERENT_COS
#: Lanes meeting a triangle from which it is tested for all lanes at once
#: (``_tri_lanes``): for every triangle it was slower (0.56x against 0.71x);
#: 8, 16 and never measured the same on the SPD teapot and tetra.
VEC_LANES = 16
#: ``_too_fine``: a grid (the root or a child) is walked as a packet only
#: where its voxels hold at least this many of the entering lanes on average;
#: finer ones are walked lane by lane (``_walk_lanes``).  8 lost on a fine
#: regular grid, 32 lost the gains (benchmarks/PAPER_TABLES.md).
MIN_LANES_PER_VOXEL = 16.0


@intrinsic
def _ctz(typingctx, x):
    """Trailing zeros of a non-zero int64 (LLVM cttz): the lowest set lane."""
    sig = types.int64(types.int64)

    def codegen(context, builder, signature, args):
        return builder.cttz(args[0], ir.Constant(ir.IntType(1), 1))

    return sig, codegen


@intrinsic
def _popcount(typingctx, x):
    """Set bits of an int64 (LLVM ctpop): the lanes of a mask."""
    sig = types.int64(types.int64)

    def codegen(context, builder, signature, args):
        return builder.ctpop(args[0])

    return sig, codegen


@njit(**JIT)
def new_packet(n_prims, n_grids):
    """Per-thread packet memory (layout.Packet) for ``n_prims`` primitives and
    ``n_grids`` grids; callable from kernels."""
    return Packet(
        np.zeros((3, LANES)), np.zeros((3, LANES)), np.zeros(LANES), np.full(LANES, INF),
        np.full(LANES, INF), np.full(LANES, -1, np.int64), np.zeros(LANES),
        np.zeros((3, LANES)), np.zeros(LANES), np.zeros((3, LANES), np.int64), np.zeros((6, LANES)),
        np.full((STACK, 2, LANES), INF), np.zeros((STACK, 4, LANES), np.int32),
        np.zeros((STACK, LANES), np.int64), np.zeros((STACK, LANES), np.int64),
        np.full(n_prims + n_grids, -1, np.int64), np.zeros(n_prims + n_grids, np.int64),
        np.zeros(1, np.int64), np.zeros((STACK, 16), np.int64),
    )


@njit(**INLINE)
def coherent(d, i, n):
    """True if rays i..i+n-1 of the directions ``d`` (float64 (m, 3), any
    magnitudes; n >= 2) are worth one packet: every direction within
    COHERENT_COS of their mean (a cone of ~11 degrees).  Any rays give the
    exact answer as a packet; incoherent ones only cost more there than
    alone.  Read from the caller's array, before any copy into lanes."""
    if n < 2:
        return False
    mx = 0.0
    my = 0.0
    mz = 0.0
    for r in range(i, i + n):
        dx = d[r, 0]
        dy = d[r, 1]
        dz = d[r, 2]
        q = 1.0 / np.sqrt(dx * dx + dy * dy + dz * dz)
        mx += dx * q
        my += dy * q
        mz += dz * q
    mm = mx * mx + my * my + mz * mz
    for r in range(i, i + n):
        dx = d[r, 0]
        dy = d[r, 1]
        dz = d[r, 2]
        c = dx * mx + dy * my + dz * mz
        if not (c > 0.0 and c * c >= COHERENT_COS2 * mm * (dx * dx + dy * dy + dz * dz)):
            return False
    return True


@njit(**INLINE)
def _bit(l):
    return np.int64(1) << l


@njit(**INLINE)
def _lane_woop(pk, l):
    return (pk.wk[0, l], pk.wk[1, l], pk.wk[2, l], pk.wf[0, l], pk.wf[1, l], pk.wf[2, l],
            pk.wf[3, l], pk.wf[4, l], pk.wf[5, l])


@njit(**INLINE)
def _index(f, r):
    """Voxel index of the scaled coordinate f on an axis of r voxels, clamped
    (in float first, so a huge f cannot overflow the integer)."""
    if not (f > 0.0):
        return 0
    if f >= r - 1:
        return r - 1
    return int(f)


@njit(**INLINE)
def _slice(acc, pk, depth, g, j, k, u, v, s, live):
    """The voxel ranges of the lanes of ``live`` in slice j of grid g, into
    ``pk.span[depth]`` (u lo, u hi, v lo, v hi), and, when the union spans
    at most LANES voxels a side, the masks of the lanes in each of its
    columns and rows (``pk.umask`` / ``pk.vmask[depth]``, from the union's
    lo), so a voxel's lanes are one AND: (lanes active in the slice, lanes
    finished in the grid, the union's u range lo, hi and v range lo, hi)."""
    box = acc.grid_box
    cs = acc.grid_cell
    rk = acc.grid_res[g, k]
    ru = acc.grid_res[g, u]
    rv = acc.grid_res[g, v]
    a = box[g, k] + j * cs[g, k]
    b = box[g, 3 + k] if j == rk - 1 else box[g, k] + (j + 1) * cs[g, k]
    lo_u = box[g, u]
    lo_v = box[g, v]
    ics_u = cs[g, 3 + u]
    ics_v = cs[g, 3 + v]
    fu = ru - 1.0
    fv = rv - 1.0
    gin = pk.lane[depth, 0]
    gout = pk.lane[depth, 1]
    span = pk.span[depth]
    ok_ = pk.o[k]
    ik_ = pk.inv[k]
    ou_ = pk.o[u]
    du_ = pk.d[u]
    ov_ = pk.o[v]
    dv_ = pk.d[v]
    tb_ = pk.t
    act = 0
    fin = 0
    # One branch-free loop over every lane (LLVM vectorises it; the voxel
    # indices are int32 so that their conversion vectorises on AVX2 too).
    for l in range(LANES):
        ta = (a - ok_[l]) * ik_[l]
        tb = (b - ok_[l]) * ik_[l]
        if s < 0:
            ta, tb = tb, ta
        cap = min(gout[l], tb_[l])
        finished = ta > cap + T_MARGIN * abs(ta)
        t0 = max(ta, gin[l])
        t1 = min(tb, cap)
        on = (live >> l) & 1 != 0
        inside = on & (~finished) & (t0 <= t1 + T_MARGIN * abs(t1))
        t0 -= T_MARGIN * abs(t0)
        t1 += T_MARGIN * abs(t1)
        tr = max(abs(t0), abs(t1))
        pu = PAD * (abs(ou_[l]) + tr * abs(du_[l]))
        u0 = ou_[l] + t0 * du_[l]
        u1 = ou_[l] + t1 * du_[l]
        pv = PAD * (abs(ov_[l]) + tr * abs(dv_[l]))
        v0 = ov_[l] + t0 * dv_[l]
        v1 = ov_[l] + t1 * dv_[l]
        x0 = np.int32(min(max((min(u0, u1) - pu - lo_u) * ics_u, 0.0), fu))
        x1 = np.int32(min(max((max(u0, u1) + pu - lo_u) * ics_u, 0.0), fu))
        y0 = np.int32(min(max((min(v0, v1) - pv - lo_v) * ics_v, 0.0), fv))
        y1 = np.int32(min(max((max(v0, v1) + pv - lo_v) * ics_v, 0.0), fv))
        span[0, l] = x0 if inside else ru
        span[1, l] = x1 if inside else -1
        span[2, l] = y0 if inside else rv
        span[3, l] = y1 if inside else -1
        act |= np.int64(inside) << l
        fin |= np.int64(on & finished) << l
    iu0 = ru
    iu1 = -1
    iv0 = rv
    iv1 = -1
    for l in range(LANES):
        iu0 = min(iu0, span[0, l])
        iu1 = max(iu1, span[1, l])
        iv0 = min(iv0, span[2, l])
        iv1 = max(iv1, span[3, l])
    if act != 0 and iu1 - iu0 < LANES and iv1 - iv0 < LANES:
        um = pk.umask[depth]
        vm = pk.vmask[depth]
        for x in range(iu1 - iu0 + 1):
            um[x] = 0
        for y in range(iv1 - iv0 + 1):
            vm[y] = 0
        m = act
        while m != 0:
            l = _ctz(m)
            m &= m - 1
            bit = _bit(l)
            for x in range(span[0, l] - iu0, span[1, l] - iu0 + 1):
                um[x] |= bit
            for y in range(span[2, l] - iv0, span[3, l] - iv0 + 1):
                vm[y] |= bit
    return act, fin, iu0, iu1, iv0, iv1


@njit(**INLINE)
def _cell_mask(pk, depth, iu, iv, iu0, iu1, iv0, iv1, act):
    """The lanes of ``act`` whose voxel ranges in the slice hold voxel (iu,
    iv): one AND of its column's and row's masks (``_slice``), or, for a
    union wider than LANES voxels, a loop over the lanes."""
    if iu1 - iu0 < LANES and iv1 - iv0 < LANES:
        return pk.umask[depth, iu - iu0] & pk.vmask[depth, iv - iv0] & act
    span = pk.span[depth]
    c = 0
    m = act
    while m != 0:
        l = _ctz(m)
        m &= m - 1
        if span[0, l] <= iu and iu <= span[1, l] and span[2, l] <= iv and iv <= span[3, l]:
            c |= _bit(l)
    return c


@njit(**INLINE)
def _tri_lanes(tri, i, pk, m, kx, ky, kz):
    """The watertight test of triangle ``tri[i]`` for every lane at once
    (core.accel._prims.hit_triangle_pre, the same operations in the same
    order, so each lane's t is bit-identical to the scalar test's), for
    packets whose lanes share the test's axes (kx, ky, kz): t into
    ``pk.tt``, and the lanes of ``m`` hit inside (tmin, hi).  Branch-free
    over every lane, so LLVM vectorises it."""
    vax = tri[i, 0, kx]
    vay = tri[i, 0, ky]
    vaz = tri[i, 0, kz]
    vbx = tri[i, 1, kx]
    vby = tri[i, 1, ky]
    vbz = tri[i, 1, kz]
    vcx = tri[i, 2, kx]
    vcy = tri[i, 2, ky]
    vcz = tri[i, 2, kz]
    wf = pk.wf
    tmin = pk.tmin
    hi = pk.hi
    tt = pk.tt
    hits = 0
    for l in range(LANES):
        sx = wf[0, l]
        sy = wf[1, l]
        sz = wf[2, l]
        okx = wf[3, l]
        oky = wf[4, l]
        okz = wf[5, l]
        ax = vax - okx
        ay = vay - oky
        az = vaz - okz
        bx = vbx - okx
        by = vby - oky
        bz = vbz - okz
        cx = vcx - okx
        cy = vcy - oky
        cz = vcz - okz
        ax = ax - sx * az
        ay = ay - sy * az
        bx = bx - sx * bz
        by = by - sy * bz
        cx = cx - sx * cz
        cy = cy - sy * cz
        u = cx * by - cy * bx
        v = ax * cy - ay * cx
        w_ = bx * ay - by * ax
        out = ((u < 0.0) | (v < 0.0) | (w_ < 0.0)) & ((u > 0.0) | (v > 0.0) | (w_ > 0.0))
        det = u + v + w_
        t = (u * (sz * az) + v * (sz * bz) + w_ * (sz * cz)) / det
        tt[l] = t
        hits |= np.int64((~out) & (det != 0.0) & (t > tmin[l]) & (t < hi[l])) << l
    return hits & m


@njit(**INLINE)
def _first_slice(acc, pk, depth, g, k, s, mask):
    """The slice where the lanes of ``mask`` first meet grid g (one before,
    so rounding of the entry point cannot skip a slice)."""
    e = INF if s > 0 else -INF
    m = mask
    while m != 0:
        l = _ctz(m)
        m &= m - 1
        p = pk.o[k, l] + pk.lane[depth, 0, l] * pk.d[k, l]
        e = min(e, p) if s > 0 else max(e, p)
    r = acc.grid_res[g, k]
    j = _index((e - acc.grid_box[g, k]) * acc.grid_cell[g, 3 + k], r)
    if s > 0:
        return max(j - 1, 0)
    return min(j + 1, r - 1)


@njit(**INLINE)
def _too_fine(acc, pk, depth, g, u, v, mask):
    """True when grid g's voxels are too fine for the lanes of ``mask`` (their
    intervals in lane[depth]): where they enter it or where they leave it
    (rays from one eye spread as they go), their points span more than
    popcount(mask) / MIN_LANES_PER_VOXEL of its voxels on axes u and v, so a
    voxel would hold fewer lanes than that on average."""
    cells = 0.0
    for end in range(2):
        ulo = vlo = INF
        uhi = vhi = -INF
        m = mask
        while m != 0:
            l = _ctz(m)
            m &= m - 1
            t = pk.lane[depth, end, l]
            pu = pk.o[u, l] + t * pk.d[u, l]
            pv = pk.o[v, l] + t * pk.d[v, l]
            ulo = min(ulo, pu)
            uhi = max(uhi, pu)
            vlo = min(vlo, pv)
            vhi = max(vhi, pv)
        cells = max(cells, ((uhi - ulo) * acc.grid_cell[g, 3 + u] + 1.0) * ((vhi - vlo) * acc.grid_cell[g, 3 + v] + 1.0))
    return cells * MIN_LANES_PER_VOXEL > _popcount(mask)


@njit(**KERNEL)
def _walk_lanes(geom, acc, scratch, pk, depth, g, mask, shadow):
    """The lanes of ``mask`` through grid g one by one (``grid_walk``, each
    over its interval lane[depth] and below its bound ``pk.hi``), each hit
    merged into the lane's best by the tie rule: the mask of lanes that found
    one.  One call per grid that ``_too_fine`` hands over, not inlined: the
    scalar walk is inlined once, in grid_traverse."""
    hits = 0
    m = mask
    while m != 0:
        l = _ctz(m)
        m &= m - 1
        t, p = grid_walk(geom, acc, scratch, _next_stamp(scratch), pk.o[0, l], pk.o[1, l], pk.o[2, l],
                         pk.d[0, l], pk.d[1, l], pk.d[2, l], pk.tmin[l], pk.hi[l], shadow,
                         g, pk.lane[depth, 0, l], pk.lane[depth, 1, l])
        if p >= 0 and (t < pk.t[l] or (t == pk.t[l] and slot_before(acc.slot_prim, p, pk.prim[l]))):
            pk.t[l] = t
            pk.prim[l] = p
            pk.hi[l] = next_up(t)  # inclusive from now on (tie rule)
            hits |= _bit(l)
    return hits


@njit(**INLINE)
def _strides(grid_res, g, k, u, v):
    """Cell-index strides of a step on axes k, u and v of grid g."""
    rx = grid_res[g, 0]
    st = (1, rx, rx * grid_res[g, 1])
    return st[k], st[u], st[v]


@njit(**INLINE)
def _scalar_lane(geom, acc, scratch, pk, l, shadow):
    t, p = grid_traverse_slots(geom, acc, scratch, pk.o[0, l], pk.o[1, l], pk.o[2, l],
                               pk.d[0, l], pk.d[1, l], pk.d[2, l], pk.tmin[l], pk.tmax[l], shadow)
    pk.t[l] = t
    pk.prim[l] = p


@njit(**INLINE)
def packet_grid(geom, acc, scratch, pk, n, shadow):
    """Trace lanes 0..n-1 of ``pk`` through the grid hierarchy ``acc``: each
    lane's nearest hit (any hit with ``shadow``) into ``pk.t`` / ``pk.prim``
    (inf / -1 on a miss).  The lanes hold slots (core.accel._traverse) until
    ``_answers`` maps them to scene indices at the end."""
    nt = geom.tri.shape[0]
    ns = geom.sph.shape[0]
    nts = nt + ns
    n_prims = nts + geom.cone.shape[0]
    tri = acc.slot_tri if acc.slot_tri.shape[0] != 0 else geom.tri  # the triangles the slots index
    slot_prim = acc.slot_prim
    sph = geom.sph
    cone = geom.cone
    items = acc.items
    cell_start = acc.cell_start
    cell_bits = acc.cell_bits
    grid_box = acc.grid_box
    grid_res = acc.grid_res
    cnt = scratch.counters
    frames = pk.frames
    lane = pk.lane
    pk.pid[0] += 1
    stamp = pk.pid[0]

    # --- Lanes: set-up; the packet's axis; lanes off its direction go alone.
    sx = 0.0
    sy = 0.0
    sz = 0.0
    for l in range(n):
        sx += pk.d[0, l]
        sy += pk.d[1, l]
        sz += pk.d[2, l]
    if abs(sx) >= abs(sy) and abs(sx) >= abs(sz):
        k = 0
        s = 1 if sx > 0.0 else -1
    elif abs(sy) >= abs(sz):
        k = 1
        s = 1 if sy > 0.0 else -1
    else:
        k = 2
        s = 1 if sz > 0.0 else -1
    if k == 0:
        u, v = 1, 2
    elif k == 1:
        u, v = 2, 0
    else:
        u, v = 0, 1
    mg = 0
    n_lanes = 0
    n_entries = 0
    for l in range(n):
        ox = pk.o[0, l]
        oy = pk.o[1, l]
        oz = pk.o[2, l]
        dx = pk.d[0, l]
        dy = pk.d[1, l]
        dz = pk.d[2, l]
        pk.t[l] = pk.tmax[l]
        pk.hi[l] = pk.tmax[l]
        pk.prim[l] = -1
        dk = pk.d[k, l]
        if not ((s > 0 and dk > 0.0) or (s < 0 and dk < 0.0)):
            _scalar_lane(geom, acc, scratch, pk, l, shadow)
            continue
        n_lanes += 1
        idx = 1.0 / dx
        idy = 1.0 / dy
        idz = 1.0 / dz
        pk.inv[0, l] = idx
        pk.inv[1, l] = idy
        pk.inv[2, l] = idz
        kx, ky, kz, wsx, wsy, wsz, okx, oky, okz = woop_setup(ox, oy, oz, dx, dy, dz)
        pk.wk[0, l] = kx
        pk.wk[1, l] = ky
        pk.wk[2, l] = kz
        pk.wf[0, l] = wsx
        pk.wf[1, l] = wsy
        pk.wf[2, l] = wsz
        pk.wf[3, l] = okx
        pk.wf[4, l] = oky
        pk.wf[5, l] = okz
        ok, t0, t1 = slab(grid_box, 0, ox, oy, oz, idx, idy, idz, pk.tmin[l], pk.tmax[l])
        if ok:
            lane[0, 0, l] = t0
            lane[0, 1, l] = t1
            mg |= _bit(l)
            n_entries += 1
    cnt[STAT_QUERIES] += n_lanes
    # The vectorised triangle test needs the lanes to share the test's axes.
    uni = mg != 0
    l0 = _ctz(mg) if mg != 0 else 0
    ukx = pk.wk[0, l0]
    uky = pk.wk[1, l0]
    ukz = pk.wk[2, l0]
    m = mg
    while m != 0:
        l = _ctz(m)
        m &= m - 1
        if pk.wk[0, l] != ukx or pk.wk[1, l] != uky or pk.wk[2, l] != ukz:
            uni = False
    cnt[STAT_PACKETS] += 1
    if mg == 0:
        cnt[STAT_GRID_ENTRIES] += n_entries
        _answers(acc, pk, n)
        return
    root = mg
    if _too_fine(acc, pk, 0, 0, u, v, mg):
        _walk_lanes(geom, acc, scratch, pk, 0, 0, mg, shadow)
        _answers(acc, pk, n)
        return  # (grid_walk counted the lanes' root entries)

    n_tri = 0
    n_sph = 0
    n_cone = 0
    n_steps = 0
    n_empty = 0
    n_cells = 0
    done = 0  # lanes with a hit, in any-hit mode
    g = 0
    depth = 0
    fin = 0
    act = 0
    j = 0
    iu = iu0 = iu1 = iv = iv0 = iv1 = 0
    cursor = end = 0
    cmask = 0
    stride_k = stride_u = stride_v = 0
    enter = True
    new_slice = False
    new_cell = False
    while True:
        # --- Enter grid g with the lanes mg (their intervals in lane[depth, 0:2]).
        if enter:
            enter = False
            stride_k, stride_u, stride_v = _strides(grid_res, g, k, u, v)
            j = _first_slice(acc, pk, depth, g, k, s, mg)
            fin = 0
            new_slice = True

        # --- Next slice: the lanes in it and the voxels they span.
        if new_slice:
            live = mg & ~fin & ~done
            if live == 0 or j < 0 or j >= grid_res[g, k]:
                # Leave this grid: the packet ends at the root, else the parent resumes.
                if depth == 0:
                    break
                depth -= 1
                f = frames[depth]
                g = f[0]
                j = f[1]
                iu = f[2]
                iv = f[3]
                iu0 = f[4]
                iu1 = f[5]
                iv0 = f[6]
                iv1 = f[7]
                cursor = f[8]
                end = f[9]
                mg = f[10]
                fin = f[11]
                cmask = f[12]
                act = f[13]
                stride_k, stride_u, stride_v = _strides(grid_res, g, k, u, v)
                new_slice = False
                new_cell = False
            else:
                act, f_new, iu0, iu1, iv0, iv1 = _slice(acc, pk, depth, g, j, k, u, v, s, live)
                fin |= f_new
                if act == 0:
                    j += s
                    continue
                new_slice = False
                iu = iu0
                iv = iv0
                new_cell = True

        # --- Next voxel of the slice: the lanes that overlap it.
        if new_cell:
            if iv > iv1:
                j += s
                new_slice = True
                continue
            cmask = _cell_mask(pk, depth, iu, iv, iu0, iu1, iv0, iv1, act & ~done)
            cell = acc.grid_cell0[g] + j * stride_k + iu * stride_u + iv * stride_v
            iu += 1
            if iu > iu1:
                iu = iu0
                iv += 1
            if cmask == 0:
                continue
            new_cell = False
            nc = _popcount(cmask)
            n_cells += 1
            n_steps += nc
            if voxel_listed(cell_bits, cell):
                cursor = np.int64(cell_start[cell])  # int32 tables widened at the load (_traverse)
                end = np.int64(cell_start[cell + 1])
            else:  # empty (layout.cell_bits): cell_start untouched
                n_empty += nc
                cursor = 0
                end = 0

        # --- The voxel's items from the cursor on.
        descended = False
        while cursor < end:
            it = np.int64(items[cursor])
            cursor += 1
            if it >= 0:
                seen = pk.seen[it] if pk.stamp[it] == stamp else 0
                m = cmask & ~seen & ~done
                if m == 0:
                    continue
                pk.stamp[it] = stamp
                pk.seen[it] = seen | m
                vec = uni and it < nt and _popcount(m) >= VEC_LANES
                if vec:
                    n_tri += _popcount(m)
                    m = _tri_lanes(tri, it, pk, m, ukx, uky, ukz)
                while m != 0:
                    l = _ctz(m)
                    m &= m - 1
                    if vec:
                        t = pk.tt[l]
                    elif it < nt:
                        n_tri += 1
                        t = hit_triangle_pre(tri, it, _lane_woop(pk, l), pk.tmin[l], pk.hi[l])
                    elif it < nts:
                        n_sph += 1
                        t = hit_sphere(sph, geom.sph_inside, it - nt, pk.o[0, l], pk.o[1, l], pk.o[2, l],
                                       pk.d[0, l], pk.d[1, l], pk.d[2, l], pk.tmin[l], pk.hi[l])
                    else:
                        n_cone += 1
                        t = hit_cone(cone, geom.cone_inside, it - nts, pk.o[0, l], pk.o[1, l], pk.o[2, l],
                                     pk.d[0, l], pk.d[1, l], pk.d[2, l], pk.tmin[l], pk.hi[l])
                    if t < pk.t[l] or (t == pk.t[l] and slot_before(slot_prim, it, pk.prim[l])):
                        pk.t[l] = t
                        pk.prim[l] = it
                        if shadow:
                            done |= _bit(l)
                        else:
                            # Inclusive bound from now on, so a tie at t is seen (tie rule).
                            pk.hi[l] = next_up(t)
                continue
            cg = -it - 1
            slot = n_prims + cg
            seen = pk.seen[slot] if pk.stamp[slot] == stamp else 0
            m = cmask & ~seen & ~done
            if m == 0:
                continue
            pk.stamp[slot] = stamp
            pk.seen[slot] = seen | m
            if depth + 1 >= STACK:
                continue  # (the builders reject hierarchies deeper than STACK)
            enter_mask = 0
            while m != 0:
                l = _ctz(m)
                m &= m - 1
                ok, c0, c1 = slab(grid_box, cg, pk.o[0, l], pk.o[1, l], pk.o[2, l],
                                  pk.inv[0, l], pk.inv[1, l], pk.inv[2, l], pk.tmin[l], pk.t[l])
                if ok:
                    lane[depth + 1, 0, l] = c0
                    lane[depth + 1, 1, l] = c1
                    enter_mask |= _bit(l)
            if enter_mask == 0:
                continue
            if _too_fine(acc, pk, depth + 1, cg, u, v, enter_mask):
                hits = _walk_lanes(geom, acc, scratch, pk, depth + 1, cg, enter_mask, shadow)
                if shadow:
                    done |= hits
                continue
            f = frames[depth]
            f[0] = g
            f[1] = j
            f[2] = iu
            f[3] = iv
            f[4] = iu0
            f[5] = iu1
            f[6] = iv0
            f[7] = iv1
            f[8] = cursor
            f[9] = end
            f[10] = mg
            f[11] = fin
            f[12] = cmask
            f[13] = act
            depth += 1
            g = cg
            mg = enter_mask
            n_entries += _popcount(enter_mask)
            enter = True
            descended = True
            break
        if descended:
            continue
        if shadow and (root & ~done) == 0:
            break
        new_cell = True

    cnt[STAT_TESTS_TRI] += n_tri
    cnt[STAT_TESTS_SPHERE] += n_sph
    cnt[STAT_TESTS_CONE] += n_cone
    cnt[STAT_STEPS] += n_steps
    cnt[STAT_EMPTY] += n_empty
    cnt[STAT_GRID_ENTRIES] += n_entries
    cnt[STAT_PACKET_STEPS] += n_cells
    _answers(acc, pk, n)


@njit(**INLINE)
def _answers(acc, pk, n):
    """Lanes 0..n-1 from slots to answers: each hit's scene index, t inf on a miss."""
    for l in range(n):
        pk.prim[l] = slot_scene(acc.slot_prim, pk.prim[l])
        if pk.prim[l] < 0:
            pk.t[l] = INF


@njit(**INLINE)
def packet_hits(geom, acc, scratch, pk, n, shadow):
    """Lanes 0..n-1 of ``pk`` through any accel: the grid hierarchy as a
    packet (``packet_grid``), a BVH or brute force lane by lane.  Results in
    ``pk.t`` / ``pk.prim`` (inf / -1 on a miss); with ``shadow`` any hit."""
    if acc.kind[0] == KIND_GRID:
        packet_grid(geom, acc, scratch, pk, n, shadow)
        return
    for l in range(n):
        ox = pk.o[0, l]
        oy = pk.o[1, l]
        oz = pk.o[2, l]
        dx = pk.d[0, l]
        dy = pk.d[1, l]
        dz = pk.d[2, l]
        if acc.kind[0] == KIND_BRUTE:
            t, p = _brute(geom, scratch, ox, oy, oz, dx, dy, dz, pk.tmin[l], pk.tmax[l], shadow)
        else:
            t, p = bvh_traverse(geom, acc, scratch, ox, oy, oz, dx, dy, dz, pk.tmin[l], pk.tmax[l], shadow)
        pk.t[l] = t if p >= 0 else INF
        pk.prim[l] = p


@njit(**KERNEL)
def _brute(geom, scratch, ox, oy, oz, dx, dy, dz, tmin, tmax, shadow):
    if shadow:
        return (0.0, 0) if brute_any(geom, scratch, ox, oy, oz, dx, dy, dz, tmin, tmax) else (INF, -1)
    return brute_closest(geom, scratch, ox, oy, oz, dx, dy, dz, tmin, tmax)
