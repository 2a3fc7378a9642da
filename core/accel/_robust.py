"""Robust numerics, in one place: the error bounds every accel relies on,
the one ray-box test, the successor function, and the padding rule of boxes.

Every accel (grids and BVH alike) uses these and nothing else, the way
pbrt-v4 keeps ``gamma(n)`` and one ``Bounds3::IntersectP`` (util/float.h,
util/vecmath.h) for every aggregate.  A kernel bakes these constants in when
it is compiled; this module imports core._jit, so core._jit.kernel_sources
fingerprints it and a change here drops every cached kernel.

Error analysis
--------------
float64 rounds each operation to within a relative ``u = 2**-53``
(``MACHINE_EPSILON``); n operations in a row stay within ``gamma(n) = n u /
(1 - n u)`` of the exact result (Higham, *Accuracy and Stability of
Numerical Algorithms*, Lemma 3.1; pbrt-v4 ``gamma``).

- The box test (``slab_planes``; ``slab`` finds its near planes first):
  each t = (plane - o) * (1 / d) is three roundings (the subtraction, the
  reciprocal, the product), so it is within ``gamma(3) |t|`` of the exact
  distance to the plane (Ize, "Robust BVH Ray Traversal", JCGT 2(2), 2013,
  which makes the far end conservative with
  ``1 + 2 gamma(3)``; pbrt-v4 likewise).  That bounds the interval against
  the exact box.  The test must also never reject a ray that a primitive test
  would accept, and a primitive's t carries its own error (the watertight
  triangle's t is within a few tens of u relative for a triangle not seen
  edge-on, pbrt-v4 section 6.8.7's deltaT; edge-on, the box's pad in space
  takes over), as does the grid's t_lim that follows it.  ``SLAB_WIDEN``,
  the relative widening, is 1e-13, about 300 gamma(3): far above both, far
  below any distance that changes which boxes a ray really crosses.  It is
  applied as ``SLAB_WIDEN (|t0| + |t1|)`` on both ends, at least the larger
  end's own bound, because a ray from far away crosses a thin box within
  less than one ulp of t, and rounding can empty that interval.
- The successor (``next_up``): ``t + |t| ULP_UP`` with ``ULP_UP`` a little
  over ``2 u`` (one ulp of a float at the bottom of its binade) rounds to t's
  successor or the one after, so a hit at exactly t passes a strict
  ``< next_up(t)`` (the tie rule: equal t, the smaller primitive index wins).
- The grid DDA (core.accel._traverse): after k voxel steps, tMax carries k
  roundings, at worst ``gamma(k + 3) |t|`` (about sqrt(k) u typically).
  ``T_MARGIN`` (1e-10) on the voxel-entry / t_lim comparison covers that
  worst case up to about 900 000 steps; a cubic grid of MAX_CELLS = 2**26
  voxels is about 400 across (1e-13 after its 1200 steps).
  ``SPAN_PAD`` (1e-10) pads the packet traversal's lane extents
  (core.accel._packet) by the same relative amount in space, times the terms
  of o + t d: the t they are made of carry up to ``T_MARGIN`` relative.
- Boxes (``pad_of``): primitive boxes are rounded (a sphere's centre minus
  its radius may land an ulp inside the surface), and so are the ray points
  and voxel boundaries a traversal computes.  A box is grown by
  ``EPS_COORD`` per unit of its largest absolute coordinate (about 4500 ulps
  at that magnitude: the rounding of coordinates, wherever the box lies) plus
  ``EPS_EXTENT`` per unit of the extent its voxel arithmetic spans (lo + i
  cs and (p - lo) / cs round relative to the grid's size; a BVH has no
  voxels and passes 0), and at least ``EPS_FLOOR``.  The extent term stays
  far below a voxel edge (a grid has at most 2**26 voxels, a few hundred a
  side).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from core._jit import INLINE, JIT

INF = np.inf

#: u: the largest relative rounding error of one float64 operation (2**-53,
#: half an ulp of 1; pbrt-v4's MachineEpsilon).
MACHINE_EPSILON = 2.0**-53


def gamma(n: int) -> float:
    """Bound on the relative error of n float64 operations in a row:
    ``n u / (1 - n u)`` (pbrt-v4 ``gamma``)."""
    return n * MACHINE_EPSILON / (1.0 - n * MACHINE_EPSILON)


#: Relative widening of a box's slab interval, in units of t (see the module
#: doc: about 300 gamma(3), for the slab's rounding and the primitive tests').
SLAB_WIDEN = 1e-13
#: A little over one ulp relative (2 u = 2**-52 = 2.2204e-16): ``next_up``.
ULP_UP = 2.3e-16
#: Relative margin on the grid DDA's voxel entry / t_lim comparison: far above
#: the rounding of tMax after a few thousand incremental steps (~1e-13), far
#: below anything that costs work.
T_MARGIN = 1e-10
#: Relative pad of a packet lane's extent in a grid slice (rounding of
#: o + t d, with t carrying up to T_MARGIN).
SPAN_PAD = 1e-10
#: Pad per unit of the extent an accel's voxel arithmetic spans.
EPS_EXTENT = 1e-9
#: Pad per unit of the largest absolute coordinate (about 4500 ulps).
EPS_COORD = 1e-12
#: Pad of a box that is a point at the origin.
EPS_FLOOR = 1e-30


@njit(**JIT)
def pad_of(extent, magnitude):
    """The padding rule of every accel's boxes (float): ``extent`` is the
    span of the voxel arithmetic the box serves (a grid's largest edge; 0 for
    a BVH), ``magnitude`` the largest absolute coordinate (module doc)."""
    return max(EPS_EXTENT * extent + EPS_COORD * magnitude, EPS_FLOOR)


@njit(**INLINE)
def near_planes(ix, iy, iz):
    """(nx, ny, nz) int: per axis, the offset of the near plane's column in a
    box row from the axis's lo column: 0 (lo is near) for a reciprocal
    direction component >= 0, 3 (hi is near) for one < 0 (-0.0 gives -inf:
    3).  The far plane's offset is 3 minus it.  Once per ray, for
    ``slab_planes``."""
    return 3 if ix < 0.0 else 0, 3 if iy < 0.0 else 0, 3 if iz < 0.0 else 0


@njit(**INLINE)
def _slab_axis(box, g, a, n, o, inv, t0, t1):
    """(t0, t1) narrowed by axis a's slab of box[g]: the near plane at column
    a + n, the far one at a + 3 - n (``near_planes``: by the sign of ``inv``,
    not by comparing the two t).  With a zero direction component (inv
    +-inf) and the origin on a plane, one t is 0 * inf = NaN, which both
    comparisons ignore: the closed slab keeps the ray.  With the origin
    outside, both t are inf of one sign: a miss."""
    tn = (box[g, a + n] - o) * inv
    tf = (box[g, a + 3 - n] - o) * inv
    if tn > t0:
        t0 = tn
    if tf < t1:
        t1 = tf
    return t0, t1


@njit(**INLINE)
def slab_planes(box, g, nx, ny, nz, ox, oy, oz, ix, iy, iz, tmin, tmax):
    """The ray-box test of every accel: ray against box ``box[g]`` (lo
    xyz, hi xyz) within [tmin, tmax]: ``(hit, t_enter, t_exit)``, the interval
    widened by ``SLAB_WIDEN`` (module doc) and clipped to [tmin, tmax].

    ``ix, iy, iz`` are the reciprocals of the ray's direction components,
    ``nx, ny, nz`` their ``near_planes``, computed once per ray by a caller
    that tests many boxes (the BVH); ``slab`` computes them itself.  A zero
    (or -0.0) direction component (reciprocal inf) constrains only through
    the origin's position on that axis: the closed slab, so a ray in a box's
    face plane keeps the box.  Branch-light on purpose: it runs once per BVH
    node and per child grid."""
    t0, t1 = _slab_axis(box, g, 0, nx, ox, ix, -INF, INF)
    t0, t1 = _slab_axis(box, g, 1, ny, oy, iy, t0, t1)
    t0, t1 = _slab_axis(box, g, 2, nz, oz, iz, t0, t1)
    # Widen by the slab arithmetic's rounding, relative in t: a ray from far
    # away crosses a thin (padded) box within less than one ulp of t, and
    # rounding can make that interval empty although the ray's hits lie in it.
    # t0 and t1 are never NaN (NaN fails the comparisons above), so w is inf
    # exactly when an end is infinite or |t0| + |t1| overflows: one test on
    # the common path, the rare cases sorted out behind it.
    w = SLAB_WIDEN * (abs(t0) + abs(t1))
    if w == INF:
        if t0 == INF or t1 == -INF:
            return False, tmin, tmax  # outside a slab the ray runs parallel to (or overflow)
        if t0 == -INF or t1 == INF:
            w = 0.0  # an open end stays open (inf - inf would be NaN)
    t0 = max(t0 - w, tmin)
    t1 = min(t1 + w, tmax)
    return t0 <= t1, t0, t1


@njit(**INLINE)
def slab(box, g, ox, oy, oz, ix, iy, iz, tmin, tmax):
    """``slab_planes`` with the near planes found here from the signs of
    ``ix, iy, iz`` (the grid traversal's root and child grids)."""
    nx, ny, nz = near_planes(ix, iy, iz)
    return slab_planes(box, g, nx, ny, nz, ox, oy, oz, ix, iy, iz, tmin, tmax)


@njit(**INLINE)
def next_up(t):
    """A float a little above t: t's successor or the one after it (so a hit
    at exactly t passes a strict ``< next_up(t)``).  Arithmetic instead of
    libm's nextafter, which does not inline; nextafter only where the
    arithmetic does not move t (0 and subnormals)."""
    u = t + abs(t) * ULP_UP
    if u > t:
        return u
    return np.nextafter(t, INF)
