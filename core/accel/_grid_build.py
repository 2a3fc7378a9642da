"""Shared pieces of every grid builder (regular grid, adaptive grids): voxel
resolution, the padding rule, and binning items into voxels (CSR).

The padding rule
----------------
A primitive is listed in every voxel its box overlaps *after padding the box by
``pad_epsilon(grid_box)``* (and that its shape reaches, below), and every grid
box is itself padded the same way.
The traversal computes voxel boundaries and ray points with rounding; the pad
makes sure a hit point that rounding puts a few ulps into a neighbouring voxel
still finds its primitive listed there, so no hit is lost at voxel boundaries::

    eps = EPS_EXTENT * (largest edge of the box) + EPS_COORD * (largest |coordinate|)

(core.accel._robust.pad_of, the padding rule of every accel's boxes, with
the constants and the error analysis behind them.)

The first term is scale-aware in the grid's own size (a few ulps of the voxel
arithmetic, far below a voxel), the second covers boxes far from the origin,
where absolute rounding grows with the coordinates' magnitude.  Both are many
orders of magnitude above float64 rounding and below anything visible: padding
only ever adds a primitive to a voxel it almost touches.

Shapes, not only boxes
----------------------
A primitive whose box spans more than one voxel on two or more axes is listed
only in the voxels its *surface* reaches (the padded voxel, tested: exactly for
triangles, by the separating-axis test of Akenine-Moeller, "Fast 3D
Triangle-Box Overlap Testing", 2001, and for spheres, by the distance from the
centre to the voxel's nearest and farthest points; for cones, by the capsule
around the axis with the larger radius, i.e. the axis segment clipped against
the voxel grown by that radius, a superset of the cone), not in every voxel of
its box.  A long diagonal sliver or branch, a fan of cap triangles or a large
sphere lists a fraction of the voxels its box covers; a primitive within one
voxel on two axes reaches every voxel of its box along the third (it is
connected), so those skip the test.  The item's code says what it is
(``codes[i]``: a global primitive index, triangles then spheres then cones in
``tri``, ``sph``, ``cone``; < 0, a child grid: the box is the shape).  Every
test leans towards listing: a relative slack far above its rounding and far
below the pad.  The caps on references below count by
boxes: an upper bound of the shapes' references that also bounds the shape
tests' work (one per voxel of an item's box), whatever the scene.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from core._jit import INLINE, JIT, KERNEL
from core.accel._order import check_slot_maps
from core.accel._robust import pad_of
from core.accel.layout import cell_bits, grid_cells

MAX_CELLS = 2**26  #: default cap on the voxels of one grid (cell_start alone is 4 bytes a voxel)
THIN = 0.5  #: an edge shorter than THIN voxel edges is degenerate: one voxel, sized out of Eq. 5
#: Cap on a grid's references (voxel list entries) per item binned into it.
#: Eq. 5 sizes voxels by item count alone, so items that overlap heavily
#: (coincident triangles, long slivers and fans spanning a grid) would list
#: each item in most voxels: n items x n voxels.  A grid over the cap is
#: coarsened (``fit_refs``); ordinary scenes stay far below it (1-25 per item).
MAX_REFS_PER_ITEM = 64


def pad_epsilon(box) -> float:
    """The padding (float) for binning into / bounding by ``box`` (6,): see the module doc."""
    b = np.asarray(box, dtype=np.float64).reshape(6)
    extent = float(np.max(b[3:] - b[:3])) if np.all(b[3:] >= b[:3]) else 0.0
    magnitude = float(np.max(np.abs(b)))
    return pad_of(extent, magnitude)


def pad_box(box, eps: float | None = None) -> np.ndarray:
    """``box`` (6,) or (k, 6) grown by ``eps`` on every side (default: its own
    ``pad_epsilon``, row by row); float64, a new array."""
    b = np.array(box, dtype=np.float64)
    single = b.ndim == 1
    b = b.reshape(-1, 6)
    if eps is None:
        e = np.array([pad_epsilon(row) for row in b])[:, None]
    else:
        e = float(eps)
    b[:, :3] -= e
    b[:, 3:] += e
    return b[0] if single else b


def cubic_resolution(n_items: int, max_cells: int = MAX_CELLS) -> tuple[int, int, int]:
    """(N, N, N) with N = ceil(n^(1/3)) (the paper's regular baseline), N >= 1,
    N^3 <= max_cells.  Integer-exact: no cube root rounding to N + 1."""
    n = max(int(n_items), 1)
    m = max(int(round(n ** (1.0 / 3.0))), 1)
    while m**3 < n:
        m += 1
    while m > 1 and (m - 1) ** 3 >= n:
        m -= 1
    while m > 1 and m**3 > max_cells:
        m -= 1
    return (m, m, m)


def grid_resolution(box, n_items: int, density: float = 1.0, max_cells: int = MAX_CELLS) -> tuple[int, int, int]:
    """Heterogeneous voxel counts per axis for ``n_items`` items in ``box`` (6,).

    Paper Eq. 5: N_i = ceil(x_i * cbrt(density * n / (x1 x2 x3))), i.e. cubic
    voxels of edge s = cbrt(x1 x2 x3 / (density n)).  Flat and thin boxes: an
    axis shorter than THIN * s gets one voxel and drops out, and s is recomputed
    over the remaining axes (2D form s = sqrt(x_a x_b / (density n)), or 1D),
    so a flat box gets about density * n voxels instead of density * n * s / x_i
    slivers, and a zero edge never divides.  Each N_i >= 1; if the product
    exceeds ``max_cells`` all axes shrink by one factor until it fits.
    """
    b = np.asarray(box, dtype=np.float64).reshape(6)
    ext = np.maximum(b[3:] - b[:3], 0.0)
    target = float(density) * int(n_items)
    if not (target > 0.0) or not np.any(ext > 0.0):
        return (1, 1, 1)
    active = ext > 0.0
    while True:
        d = int(active.sum())
        s = (float(np.prod(ext[active])) / target) ** (1.0 / d)
        thin = active & (ext < THIN * s)
        if not thin.any() or d == 1:
            break
        active &= ~thin
    res = [1, 1, 1]
    for k in range(3):
        if active[k]:
            res[k] = max(1, int(min(math.ceil(ext[k] / s), float(max_cells))))
    while res[0] * res[1] * res[2] > max_cells:
        total = res[0] * res[1] * res[2]
        dims = sum(1 for r in res if r > 1)
        scale = (max_cells / total) ** (1.0 / max(dims, 1))
        shrunk = [max(1, int(r * scale)) if r > 1 else 1 for r in res]
        if shrunk == res:
            shrunk[int(np.argmax(res))] -= 1
        res = shrunk
    return (res[0], res[1], res[2])


@njit(**INLINE)
def _axis_range(blo, bhi, lo, hi, r):
    """Voxel index range [i0, i1] on one axis of a grid over [lo, hi] with r
    voxels for an item spanning [blo, bhi] (already padded):
    (inside, i0, i1), inside false when the item misses the grid's slab."""
    if bhi < lo or blo > hi:
        return False, 0, 0
    ext = hi - lo
    if ext <= 0.0:
        return True, 0, 0
    # Clamped as floats: a tiny grid edge can put the quotient past int64, and
    # converting an out-of-range float to int is undefined.
    i0 = int(min(max(math.floor((blo - lo) / ext * r), 0.0), r - 1.0))
    i1 = int(min(max(math.floor((bhi - lo) / ext * r), 0.0), r - 1.0))
    return True, i0, i1


SHAPE_SLACK = 1e-10  #: relative slack of the shape tests (their rounding is ~1e-15)


#: Length of a triangle's set-up for the box tests of one grid
#: (``_tri_setup``): normal (3), its offset, the plane test's bound, the
#: three edges (9), and per edge and box axis the interval of the voxel
#: centre's projection outside which the axis separates (18).
TRI_SETUP = 32


@njit(**INLINE)
def _edge_axis(e, ex, ey, ez, vx, vy, vz):
    """Point v projected on the cross product of the edge (ex, ey, ez) and box
    axis e (0, 1, 2), in the sign convention of ``_tri_row`` and ``_tri_cell``."""
    if e == 0:
        return ez * vy - ey * vz
    if e == 1:
        return ex * vz - ez * vx
    return ey * vx - ex * vy


@njit(**INLINE)
def _half_sides(grid_box, cw, eps):
    """(hx, hy, hz): half the side of every voxel of a grid (edges cw, padded
    by eps on each side) on each axis, a few ulps of the grid's coordinates
    over it, so no voxel's own rounded half side (``_voxel_side``) exceeds it."""
    ulps = 4.0 * 2.220446049250313e-16
    return (0.5 * cw[0] + eps + ulps * (abs(grid_box[0]) + abs(grid_box[3]) + cw[0]),
            0.5 * cw[1] + eps + ulps * (abs(grid_box[1]) + abs(grid_box[4]) + cw[1]),
            0.5 * cw[2] + eps + ulps * (abs(grid_box[2]) + abs(grid_box[5]) + cw[2]))


@njit(**INLINE)
def _tri_setup(tri, p, half, tp):
    """tp (TRI_SETUP,): what the box tests of triangle ``tri[p]`` (3, 3)
    against the voxels of one grid share (``_tri_row``, ``_tri_cell``), made once per
    triangle and grid; half: the grid's ``_half_sides``.

    A separating axis test compares the vertices' projection range, less the
    box centre's projection c, with the box's radius r on the axis, with the
    shape slack S: [pmin, pmax] separates when pmin > r + S (r + |pmin| +
    |pmax|) or pmax < -r - S (...).  With pmax = pmin + span that is pmin > T
    or pmax < -T, T = (r (1 + S) + S span) / (1 - 2 S), so c itself must lie
    in [min - T, max + T]; the plane's |d| > r + S (r + |d|) is |d| > r (1 +
    S) / (1 - S).  r is the same for every voxel of the grid, so each axis is
    a multiply-add and two compares a voxel."""
    hx, hy, hz = half
    grow = (1.0 + SHAPE_SLACK) / (1.0 - 2.0 * SHAPE_SLACK)
    for k in range(3):  # edge k runs from vertex k to vertex k + 1
        for a in range(3):
            tp[5 + 3 * k + a] = tri[p, (k + 1) % 3, a] - tri[p, k, a]
    e0x, e0y, e0z, e1x, e1y, e1z = tp[5], tp[6], tp[7], tp[8], tp[9], tp[10]
    tp[0] = e0y * e1z - e0z * e1y
    tp[1] = e0z * e1x - e0x * e1z
    tp[2] = e0x * e1y - e0y * e1x
    tp[3] = tp[0] * tri[p, 0, 0] + tp[1] * tri[p, 0, 1] + tp[2] * tri[p, 0, 2]
    tp[4] = (hx * abs(tp[0]) + hy * abs(tp[1]) + hz * abs(tp[2])) * (1.0 + SHAPE_SLACK) / (1.0 - SHAPE_SLACK)
    for k in range(3):
        ex, ey, ez = tp[5 + 3 * k], tp[6 + 3 * k], tp[7 + 3 * k]
        for e in range(3):
            q0 = _edge_axis(e, ex, ey, ez, tri[p, 0, 0], tri[p, 0, 1], tri[p, 0, 2])
            q1 = _edge_axis(e, ex, ey, ez, tri[p, 1, 0], tri[p, 1, 1], tri[p, 1, 2])
            q2 = _edge_axis(e, ex, ey, ez, tri[p, 2, 0], tri[p, 2, 1], tri[p, 2, 2])
            lo = min(q0, q1, q2)
            hi = max(q0, q1, q2)
            if e == 0:
                r = hy * abs(ez) + hz * abs(ey)
            elif e == 1:
                r = hx * abs(ez) + hz * abs(ex)
            else:
                r = hx * abs(ey) + hy * abs(ex)
            t = r * grow + SHAPE_SLACK * (hi - lo) / (1.0 - 2.0 * SHAPE_SLACK)
            tp[14 + 6 * k + 2 * e] = lo - t
            tp[15 + 6 * k + 2 * e] = hi + t


@njit(**INLINE)
def _tri_row(tp, cy, cz):
    """A triangle (its ``_tri_setup`` tp for this grid) against one row of
    the grid's voxels, those centred on (*, cy, cz): (row_ok, row), row_ok
    False when an axis that does not depend on x (an edge x the x axis)
    separates every voxel of the row; row: what ``_tri_cell`` needs of cy and
    cz, worked out once per row."""
    sep = False
    for k in range(3):
        c = tp[7 + 3 * k] * cy - tp[6 + 3 * k] * cz
        sep |= (c < tp[14 + 6 * k]) | (c > tp[15 + 6 * k])
    row = (tp[3] - (tp[1] * cy + tp[2] * cz), tp[5] * cz, tp[8] * cz, tp[11] * cz, tp[5] * cy, tp[8] * cy, tp[11] * cy)
    return not sep, row


@njit(**INLINE)
def _tri_cell(tp, row, cx):
    """The rest of the separating-axis test of a triangle against the voxel
    centred on cx in a row (``_tri_row``): the triangle's plane and every
    edge x the y and z axes (the box's own axes were settled by the caller's
    box ranges).  False only when one separates; branch-free.  Degenerate
    triangles have zero axes, which never separate: they are listed wherever
    their box is."""
    sep = abs(row[0] - tp[0] * cx) > tp[4]
    c = row[1] - tp[7] * cx
    sep |= (c < tp[16]) | (c > tp[17])
    c = tp[6] * cx - row[4]
    sep |= (c < tp[18]) | (c > tp[19])
    c = row[2] - tp[10] * cx
    sep |= (c < tp[22]) | (c > tp[23])
    c = tp[9] * cx - row[5]
    sep |= (c < tp[24]) | (c > tp[25])
    c = row[3] - tp[13] * cx
    sep |= (c < tp[28]) | (c > tp[29])
    c = tp[12] * cx - row[6]
    sep |= (c < tp[30]) | (c > tp[31])
    return not sep


@njit(**INLINE)
def _sphere_overlaps(sph, s, lo0, lo1, lo2, hi0, hi1, hi2):
    """Sphere surface ``sph[s]`` (centre, radius) against the box [lo, hi]:
    the box's nearest point lies within the radius and its farthest beyond it."""
    r2 = sph[s, 3] * sph[s, 3]
    near = 0.0
    far = 0.0
    for a in range(3):
        c = sph[s, a]
        lo = lo0 if a == 0 else (lo1 if a == 1 else lo2)
        hi = hi0 if a == 0 else (hi1 if a == 1 else hi2)
        g = max(lo - c, 0.0, c - hi)
        near += g * g
        f = max(c - lo, hi - c)
        far += f * f
    return near <= r2 * (1.0 + SHAPE_SLACK) and far >= r2 * (1.0 - SHAPE_SLACK)


@njit(**INLINE)
def _cone_overlaps(cone, c, lo0, lo1, lo2, hi0, hi1, hi2):
    """Cone ``cone[c]`` (base, radius, apex, radius) against the box [lo, hi]:
    whether its axis segment meets the box grown by the larger radius on every
    side (which holds the capsule, and so the cone, within that distance)."""
    r = max(abs(cone[c, 3]), abs(cone[c, 7]))
    s0 = 0.0
    s1 = 1.0
    for a in range(3):
        lo = lo0 if a == 0 else (lo1 if a == 1 else lo2)
        hi = hi0 if a == 0 else (hi1 if a == 1 else hi2)
        p = cone[c, a]
        d = cone[c, a + 4] - p
        grow = r + SHAPE_SLACK * (r + abs(lo) + abs(hi) + abs(p) + abs(d))
        lo -= grow
        hi += grow
        if d == 0.0:
            if p < lo or p > hi:
                return False
            continue
        ta = (lo - p) / d
        tb = (hi - p) / d
        if ta > tb:
            ta, tb = tb, ta
        s0 = max(s0, ta)
        s1 = min(s1, tb)
        if s0 > s1 + SHAPE_SLACK:
            return False
    return True


@njit(**INLINE)
def _item_ranges(boxes, i, grid_box, res, eps, rng):
    """Voxel ranges of item box i into rng (6,): (inside, spans), spans the
    number of axes on which the range holds more than one voxel."""
    spans = 0
    for a in range(3):
        inside, i0, i1 = _axis_range(boxes[i, a] - eps, boxes[i, a + 3] + eps,
                                     grid_box[a], grid_box[a + 3], res[a])
        if not inside:
            return False, 0
        rng[a] = i0
        rng[a + 3] = i1
        if i1 > i0:
            spans += 1
    return True, spans


@njit(**INLINE)
def _voxel_side(grid_box, res, w, a, i, eps):
    """(lo, hi) of voxel i on axis a of a grid with voxel edge w, padded by eps."""
    hi = grid_box[a] + (i + 1) * w if i + 1 < res[a] else grid_box[a + 3]
    return grid_box[a] + i * w - eps, hi + eps


SHAPE_BOX, SHAPE_TRI, SHAPE_SPHERE, SHAPE_CONE = 0, 1, 2, 3  #: ``_shape_setup``: what an item's voxels test


@njit(**INLINE)
def _shape_setup(codes, tri, sph, cone, i, half, tp):
    """What the voxels of item i in a grid (``_half_sides`` half) test (see
    the module doc): SHAPE_TRI with its ``_tri_setup`` in tp,
    SHAPE_SPHERE, SHAPE_CONE, or SHAPE_BOX for an item without a shape test
    (listed wherever its box is)."""
    p = codes[i]
    nt = tri.shape[0]
    ns = sph.shape[0]
    if p < 0 or p >= nt + ns + cone.shape[0]:
        return SHAPE_BOX
    if p < nt:
        _tri_setup(tri, p, half, tp)
        return SHAPE_TRI
    return SHAPE_SPHERE if p < nt + ns else SHAPE_CONE


@njit(**INLINE)
def _reaches(shape, codes, tri, sph, cone, tp, row_ok, row, i, grid_box, res, cw, eps, ix, y, z):
    """Whether item i's shape (``_shape_setup``) reaches voxel ix of a row,
    padded by eps; y and z: the row's sides on those axes (``_voxel_side``),
    row_ok and row its ``_tri_row`` for a triangle."""
    lo0, hi0 = _voxel_side(grid_box, res, cw[0], 0, ix, eps)
    if shape == SHAPE_TRI:
        return row_ok and _tri_cell(tp, row, 0.5 * (lo0 + hi0))
    p = codes[i] - tri.shape[0]
    if shape == SHAPE_SPHERE:
        return _sphere_overlaps(sph, p, lo0, y[0], z[0], hi0, y[1], z[1])
    if shape == SHAPE_CONE:
        return _cone_overlaps(cone, p - sph.shape[0], lo0, y[0], z[0], hi0, y[1], z[1])
    return True


@njit(**INLINE)
def _row(shape, tp, grid_box, res, cw, eps, iy, iz):
    """(y, z, row_ok, row): the sides of row (iy, iz) on y and z
    (``_voxel_side``) and, for a triangle, its ``_tri_row``; nothing (zeros)
    for SHAPE_BOX, whose voxels test nothing."""
    y = z = (0.0, 0.0)
    row_ok, row = True, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    if shape != SHAPE_BOX:
        y = _voxel_side(grid_box, res, cw[1], 1, iy, eps)
        z = _voxel_side(grid_box, res, cw[2], 2, iz, eps)
        if shape == SHAPE_TRI:
            row_ok, row = _tri_row(tp, 0.5 * (y[0] + y[1]), 0.5 * (z[0] + z[1]))
    return y, z, row_ok, row


@njit(**JIT)
def count_refs(boxes, grid_box, rx, ry, rz, eps):
    """References (int) of item boxes (k, 6) in grid_box (6,) at (rx, ry, rz)
    by their boxes alone, in O(k): an upper bound of what ``_fill_kernel``
    makes (shapes list fewer), so the caps below bound its shape tests too."""
    res = (rx, ry, rz)
    total = 0
    for i in range(boxes.shape[0]):
        n = 1
        for a in range(3):
            inside, i0, i1 = _axis_range(boxes[i, a] - eps, boxes[i, a + 3] + eps, grid_box[a], grid_box[a + 3], res[a])
            n = n * (i1 - i0 + 1) if inside else 0
        total += n
    return total


@njit(**JIT)
def fit_refs(boxes, grid_box, rx, ry, rz, eps, max_refs):
    """(rx, ry, rz, refs): the resolution coarsened, the longest axis halved
    at a time, until the grid's references (``count_refs``) are at most
    ``max_refs`` (a single voxel always fits: an item is listed at most once
    there), and refs, its ``count_refs`` at the resolution returned."""
    refs = count_refs(boxes, grid_box, rx, ry, rz, eps)
    while rx * ry * rz > 1 and refs > max_refs:
        if rx >= ry and rx >= rz:
            rx = max(1, rx // 2)
        elif ry >= rz:
            ry = max(1, ry // 2)
        else:
            rz = max(1, rz // 2)
        refs = count_refs(boxes, grid_box, rx, ry, rz, eps)
    return rx, ry, rz, refs


@njit(**JIT)
def _fill_kernel(boxes, codes, rows, tri, sph, cone, grid_box, rx, ry, rz, eps):
    """Two-pass CSR binning of the items ``rows`` (int64, ascending) of
    ``boxes`` / ``codes``: count (``_count_pass``), prefix sum, fill
    (``_fill_pass``); each voxel lists the rows of its items, ascending.
    Returns (cell_start int64 (C + 1,), the rows int64 (M,))."""
    rng = np.empty(6, np.int64)
    tp = np.empty(TRI_SETUP)
    bits = np.zeros(rows.shape[0], np.uint64)
    counts = np.zeros(rx * ry * rz + 1, np.int64)
    _count_pass(boxes, codes, rows, tri, sph, cone, grid_box, rx, ry, rz, eps, rng, tp, bits, counts)
    for c in range(1, counts.shape[0]):
        counts[c] += counts[c - 1]
    cursor = counts[:-1].copy()
    items = np.empty(counts[-1], np.int64)
    _fill_pass(boxes, codes, rows, tri, sph, cone, grid_box, rx, ry, rz, eps, rng, tp, bits, cursor, items)
    return counts, items


# The two passes allocate nothing, so they run without reference counting
# (core._jit.KERNEL).


@njit(**KERNEL)
def _count_pass(boxes, codes, rows, tri, sph, cone, grid_box, rx, ry, rz, eps, rng, tp, bits, counts):
    """counts[c + 1]: the items of ``rows`` listed in voxel c.  Items whose
    shape is tested (``_reaches``) keep the outcome for up to 64 voxels of
    their box as bits (``bits``, one word per row) for ``_fill_pass``; larger
    ones are tested again there (storing every pair would double the build's
    memory).  rng (6,), tp (TRI_SETUP,): scratch."""
    res = (rx, ry, rz)
    cw = ((grid_box[3] - grid_box[0]) / rx, (grid_box[4] - grid_box[1]) / ry, (grid_box[5] - grid_box[2]) / rz)
    half = _half_sides(grid_box, cw, eps)
    one = np.uint64(1)
    for q in range(rows.shape[0]):
        i = rows[q]
        inside, spans = _item_ranges(boxes, i, grid_box, res, eps, rng)
        if not inside:
            continue
        tested = spans >= 2
        shape = _shape_setup(codes, tri, sph, cone, i, half, tp) if tested else SHAPE_BOX
        j = 0
        for iz in range(rng[2], rng[5] + 1):
            for iy in range(rng[1], rng[4] + 1):
                y, z, row_ok, row = _row(shape, tp, grid_box, res, cw, eps, iy, iz)
                for ix in range(rng[0], rng[3] + 1):
                    if tested:
                        keep = _reaches(shape, codes, tri, sph, cone, tp, row_ok, row, i, grid_box, res, cw, eps, ix, y, z)
                        if keep and j < 64:
                            bits[q] |= one << np.uint64(j)
                        j += 1
                        if not keep:
                            continue
                    counts[(iz * ry + iy) * rx + ix + 1] += 1


@njit(**KERNEL)
def _fill_pass(boxes, codes, rows, tri, sph, cone, grid_box, rx, ry, rz, eps, rng, tp, bits, cursor, items):
    """items[cursor[c]...]: the rows listed in voxel c, ascending, each
    voxel's range as ``_count_pass`` counted it (cursor: its first entry,
    advanced).  Works each item's voxel range out again rather than keeping
    it: fresh memory costs more than the arithmetic."""
    res = (rx, ry, rz)
    cw = ((grid_box[3] - grid_box[0]) / rx, (grid_box[4] - grid_box[1]) / ry, (grid_box[5] - grid_box[2]) / rz)
    half = _half_sides(grid_box, cw, eps)
    one = np.uint64(1)
    for q in range(rows.shape[0]):
        i = rows[q]
        inside, spans = _item_ranges(boxes, i, grid_box, res, eps, rng)
        if not inside:
            continue
        tested = spans >= 2
        big = tested and (rng[3] - rng[0] + 1) * (rng[4] - rng[1] + 1) * (rng[5] - rng[2] + 1) > 64
        shape = _shape_setup(codes, tri, sph, cone, i, half, tp) if big else SHAPE_BOX  # past its 64 bits
        j = 0
        for iz in range(rng[2], rng[5] + 1):
            for iy in range(rng[1], rng[4] + 1):
                y, z, row_ok, row = _row(shape, tp, grid_box, res, cw, eps, iy, iz)
                for ix in range(rng[0], rng[3] + 1):
                    if tested:
                        if j < 64:
                            keep = (bits[q] >> np.uint64(j)) & one != 0
                        else:
                            keep = _reaches(shape, codes, tri, sph, cone, tp, row_ok, row, i, grid_box, res, cw, eps, ix, y, z)
                        j += 1
                        if not keep:
                            continue
                    c = (iz * ry + iy) * rx + ix
                    items[cursor[c]] = i
                    cursor[c] += 1


def no_shapes(k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(codes, tri, sph, cone) for k items binned by their boxes alone."""
    return np.full(k, -1, np.int64), np.zeros((0, 3, 3)), np.zeros((0, 4)), np.zeros((0, 8))


def scene_shapes(scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(tri (nt, 3, 3), sph (ns, 4), cone (nc, 8)) of a scene, for items
    coded by global primitive index."""
    return (np.ascontiguousarray(scene.tri_vertices, dtype=np.float64).reshape(-1, 3, 3),
            np.ascontiguousarray(scene.spheres, dtype=np.float64).reshape(-1, 4),
            np.ascontiguousarray(scene.cones, dtype=np.float64).reshape(-1, 8))


def fill_cells(item_boxes, grid_box, res, eps: float | None = None, shapes=None) -> tuple[np.ndarray, np.ndarray]:
    """Bin items into the voxels of one grid.

    ``item_boxes`` float64 (k, 6), ``grid_box`` float64 (6,), ``res`` (rx, ry, rz).
    Every item is listed in each voxel its box, padded by ``eps`` (default
    ``pad_epsilon(grid_box)``), overlaps, and that its shape reaches when
    ``shapes`` = (codes (k,), tri, sph, cone) says what each item is (module doc);
    items wholly outside the grid are not listed.  Returns CSR
    ``(cell_start int64 (C + 1,), cell_items int64 (M,))``
    with C = rx * ry * rz, voxel (ix, iy, iz) at ``(iz * ry + iy) * rx + ix``,
    entries being row indices into ``item_boxes`` (ascending within a voxel);
    the caller maps them to global primitive or child-grid items.
    """
    boxes = np.ascontiguousarray(item_boxes, dtype=np.float64).reshape(-1, 6)
    gbox = np.ascontiguousarray(grid_box, dtype=np.float64).reshape(6)
    rx, ry, rz = (int(r) for r in res)
    if min(rx, ry, rz) < 1:
        raise ValueError(f"fill_cells: resolution {res} must be >= 1 on every axis")
    e = pad_epsilon(gbox) if eps is None else float(eps)
    codes, tri, sph, cone = no_shapes(len(boxes)) if shapes is None else shapes
    return _fill_kernel(boxes, np.ascontiguousarray(codes, dtype=np.int64), np.arange(len(boxes), dtype=np.int64),
                        tri, sph, cone, gbox, rx, ry, rz, e)


def check_grid_accel(accel, n_prims: int) -> None:
    """Check a grid hierarchy's invariants (layout.py); ValueError naming the
    first broken one.  Cheap enough for every build in tests and for every
    accel read from bytes, so a kernel never indexes out of bounds."""
    G = accel.grid_box.shape[0]
    C = accel.cell_start.shape[0] - 1
    M = accel.items.shape[0]
    checks = [
        (G >= 1, "a grid accel needs at least the root grid"),
        (accel.grid_res.shape == (G, 3) and accel.grid_cell0.shape == (G,) and accel.grid_level.shape == (G,),
         "grid_res / grid_cell0 / grid_level must have one row per grid"),
        (bool(np.all(accel.grid_res >= 1)), "grid_res must be >= 1"),
        (bool(np.all(accel.grid_box[:, 3:] >= accel.grid_box[:, :3])), "grid boxes must have lo <= hi"),
        (bool(np.all(np.isfinite(accel.grid_box))), "grid boxes must be finite"),
        (C >= 0 and accel.cell_start[0] == 0 and accel.cell_start[-1] == M, "cell_start must run from 0 to len(items)"),
        (bool(np.all(np.diff(accel.cell_start) >= 0)), "cell_start must be non-decreasing"),
        (bool(np.all(accel.grid_cell0 >= 0)) and bool(np.all(accel.grid_cell0 + np.prod(accel.grid_res, axis=1) <= C)),
         "a grid's voxels run past cell_start"),
        (M == 0 or (int(accel.items.max()) < n_prims and int(accel.items.min()) >= -G), "items index past the primitives / grids"),
        (not bool(np.any(accel.items == -1)), "an item points at the root grid"),
    ]
    for ok, message in checks:
        if not ok:
            raise ValueError(f"invalid grid accel: {message}")
    if accel.grid_cell.shape != (G, 6) or not np.array_equal(accel.grid_cell, grid_cells(accel.grid_box, accel.grid_res)):
        raise ValueError("invalid grid accel: grid_cell must be the voxel edges of grid_box / grid_res and their reciprocals")
    if accel.cell_bits.shape != ((C + 63) // 64,) or not np.array_equal(accel.cell_bits, cell_bits(accel.cell_start)):
        raise ValueError("invalid grid accel: cell_bits must mark the voxels of cell_start that list items")
    check_slot_maps(accel, n_prims)
