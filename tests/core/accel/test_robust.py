"""core.accel._robust: the one box test holds the exact interval (rational
arithmetic as the oracle) on far, thin and axis-parallel cases; the margins
cover the error analysis they are documented with; next_up is the successor
or the one after; the padding rule is one formula; the BVH's hoisted-planes
form of the box test gives the grid's form bit for bit, and both the former
formula; every accel uses this module, and the kernel cache is
invalidated by it."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

import core
from core._jit import kernel_sources
from core.accel import _adaptive_grids, _bvh_kernels, _grid_build, _robust, _traverse, bvh
from core.accel._robust import (
    EPS_COORD,
    EPS_EXTENT,
    EPS_FLOOR,
    MACHINE_EPSILON,
    SLAB_WIDEN,
    SPAN_PAD,
    T_MARGIN,
    ULP_UP,
    gamma,
    near_planes,
    next_up,
    pad_of,
    slab,
    slab_planes,
)


def test_gamma_is_higham_bound():
    assert MACHINE_EPSILON == np.finfo(np.float64).eps / 2
    assert gamma(1) == pytest.approx(2.0**-53, rel=1e-15)
    assert gamma(3) == 3 * 2.0**-53 / (1 - 3 * 2.0**-53)
    assert gamma(3) < gamma(4)


def test_margins_cover_their_documented_bounds():
    # The slab's own rounding needs 2 gamma(3) (Ize 2013); the widening keeps
    # room for the primitive tests' t on top, and stays far below 1e-9 (the
    # stress suite's t tolerance).
    assert 100 * 2 * gamma(3) < SLAB_WIDEN < 1e-9
    # next_up: over one ulp of a float at the bottom of its binade, under two.
    assert 2 * MACHINE_EPSILON < ULP_UP < 4 * MACHINE_EPSILON
    # The DDA's worst-case accumulated rounding up to 900 000 voxel steps.
    assert gamma(900_000) < T_MARGIN
    assert SPAN_PAD >= T_MARGIN
    assert EPS_COORD > 1000 * MACHINE_EPSILON and 0 < EPS_FLOOR < EPS_COORD < EPS_EXTENT


def _exact_interval(box, o, d):
    """[lo, hi] (Fractions) of the real line o + t d against the closed box,
    or None when it misses."""
    lo, hi = None, None
    for a in range(3):
        oa, da = Fraction(float(o[a])), Fraction(float(d[a]))
        b0, b1 = Fraction(float(box[a])), Fraction(float(box[a + 3]))
        if da == 0:
            if not b0 <= oa <= b1:
                return None
            continue
        ta, tb = sorted(((b0 - oa) / da, (b1 - oa) / da))
        lo = ta if lo is None else max(lo, ta)
        hi = tb if hi is None else min(hi, tb)
    return (lo, hi) if lo <= hi else None


def _cases(rng, n):
    """(box (1, 6), o, d) triples that strain the slab arithmetic: unit-size
    boxes hit from near and from 1e8 away, boxes thin to a few ulps, boxes far
    from the origin, direction components 0.0 / -0.0, tiny and huge."""
    for k in range(n):
        centre = rng.uniform(-1, 1, 3) * (10.0 ** rng.integers(0, 9))
        half = np.abs(rng.standard_normal(3)) * (10.0 ** rng.integers(-3, 3))
        if k % 3 == 0:
            a = rng.integers(3)
            half[a] = np.spacing(abs(centre[a])) * rng.integers(0, 4)  # thin to a few ulps
        box = np.concatenate([centre - half, centre + half])[None]
        target = centre + rng.uniform(-1.2, 1.2, 3) * half
        d = rng.standard_normal(3)
        d /= np.linalg.norm(d)
        far = 10.0 ** rng.integers(0, 9)
        o = target - far * d
        if k % 5 == 0:
            a = rng.integers(3)
            d[a] = 0.0 if k % 2 else -0.0
            o[a] = target[a]
        d *= 10.0 ** rng.integers(-150, 150) if k % 7 == 0 else 1.0
        yield box, o, d


def test_the_box_test_holds_the_exact_interval():
    rng = np.random.default_rng(14)
    hits = 0
    for box, o, d in _cases(rng, 4000):
        with np.errstate(divide="ignore"):
            inv = 1.0 / d
        ok, t0, t1 = slab(box, 0, *o, *inv, -np.inf, np.inf)
        exact = _exact_interval(box[0], o, d)
        if exact is None:
            continue
        hits += 1
        assert ok, (box, o, d, exact)
        assert t0 <= exact[0] and t1 >= exact[1], (box, o, d, exact, t0, t1)
        # Clipped to [tmin, tmax]: a hit interval that contains tmin still passes.
        mid = float((exact[0] + exact[1]) / 2)
        ok, c0, c1 = slab(box, 0, *o, *inv, mid, mid)
        assert ok and c0 == c1 == mid
    assert hits > 1000


def test_the_box_test_rejects_a_clear_miss():
    box = np.array([[0.0, 0.0, 0.0, 1.0, 1.0, 1.0]])
    ok, _, _ = slab(box, 0, 2.0, 0.5, 0.5, 1.0, np.inf, np.inf, -np.inf, np.inf)  # d = (1, 0, 0) from x = 2
    assert ok  # the line meets the box at t < 0 ...
    ok, _, _ = slab(box, 0, 2.0, 0.5, 0.5, 1.0, np.inf, np.inf, 0.0, np.inf)
    assert not ok  # ... but not in [0, inf)
    ok, _, _ = slab(box, 0, 0.5, 2.0, 0.5, 1.0, np.inf, np.inf, -np.inf, np.inf)
    assert not ok  # parallel to x, outside the y slab
    ok, t0, t1 = slab(box, 0, 0.5, 1.0, 0.5, 1.0, np.inf, -np.inf, -np.inf, np.inf)
    assert ok and t0 <= -0.5 and t1 >= 0.5  # in the face plane y = 1: the closed slab


def _former_slab(box, o, inv, tmin, tmax):
    """The box test as 970adc9 wrote it (swap by the sign of inv, then the
    INF checks, then the widening), in plain Python floats: the oracle that
    the restructured kernel must match bit for bit."""
    inf = float("inf")
    t0, t1 = -inf, inf
    for a in range(3):
        tn = (float(box[a]) - o[a]) * inv[a]
        tf = (float(box[a + 3]) - o[a]) * inv[a]
        if inv[a] < 0.0:
            tn, tf = tf, tn
        if tn > t0:
            t0 = tn
        if tf < t1:
            t1 = tf
    if t0 == inf or t1 == -inf:
        return False, tmin, tmax
    w = SLAB_WIDEN * (abs(t0) + abs(t1)) if t0 > -inf and t1 < inf else 0.0
    t0 = max(t0 - w, tmin)
    t1 = min(t1 + w, tmax)
    return t0 <= t1, t0, t1


def _bits(x):
    return np.float64(x).tobytes()


def _edge_cases():
    """(box (1, 6), o, inv) where the rare branches of the box test decide:
    axis-parallel rays (inv +-inf) inside, outside and in a face plane, ends
    that overflow to inf, and |t0| + |t1| overflowing."""
    inf = np.inf
    unit = np.array([[0.0, 0.0, 0.0, 1.0, 1.0, 1.0]])
    huge = np.array([[-1e308, -1e308, -1e308, 1.5e308, 1.5e308, 1.5e308]])
    yield unit, (0.5, 0.5, 0.5), (inf, inf, 1.0)
    yield unit, (0.5, 2.0, 0.5), (1.0, inf, 1.0)
    yield unit, (0.5, 1.0, 0.5), (1.0, -inf, 1.0)
    yield unit, (0.0, 0.0, 0.0), (-inf, -inf, 1.0)
    yield unit, (0.5, 0.5, 0.5), (inf, -inf, inf)  # every t NaN or inf: an open interval
    yield unit, (0.5, 0.5, 0.5), (-inf, inf, -inf)
    yield unit, (2.0, 0.5, 0.5), (inf, inf, inf)
    yield unit, (-3.0, 0.5, 0.5), (1e308, 1e308, 1e308)  # the products overflow
    yield huge, (0.0, 0.0, 0.0), (1.7e308 / 1.5e308, 1.0, -1.0)
    yield huge, (-1e308, -1e308, -1e308), (1.5, 1.5, 1.5)  # |t0| + |t1| overflows
    yield huge, (1.5e308, 1.5e308, 1.5e308), (-1.2, -1.2, -1.2)


def test_the_hoisted_planes_give_the_former_box_test_bit_for_bit():
    rng = np.random.default_rng(41)
    cases = [(b, tuple(map(float, o)), tuple(float(1.0 / x) if x != 0 else float(np.copysign(np.inf, x))
                                             for x in d))
             for b, o, d in _cases(rng, 3000)]
    cases += list(_edge_cases())
    inf = float("inf")
    for k, (box, o, inv) in enumerate(cases):
        for tmin, tmax in ((-inf, inf), (0.0, inf), (1e-3, 7.5), (-0.0, 0.0), (5.0, 1.0)):
            want = _former_slab(box[0], o, inv, tmin, tmax)
            got = slab(box, 0, *o, *inv, tmin, tmax)
            hoisted = slab_planes(box, 0, *near_planes(*inv), *o, *inv, tmin, tmax)
            for res in (got, hoisted):
                assert res[0] == want[0] and _bits(res[1]) == _bits(want[1]) and _bits(res[2]) == _bits(want[2]), \
                    (k, box, o, inv, tmin, tmax, want, res)


def test_near_planes_follow_the_sign_of_the_reciprocal():
    inf = np.inf
    assert near_planes(1.0, -1.0, inf) == (0, 3, 0)
    assert near_planes(-inf, 0.5, -1e-300) == (3, 0, 3)


def test_the_adaptive_kernels_pad_by_the_one_rule():
    rng = np.random.default_rng(8)
    for _ in range(300):
        lo = rng.standard_normal(3) * 10.0 ** rng.integers(-10, 10)
        box = np.concatenate([lo, lo + np.abs(rng.standard_normal(3)) * 10.0 ** rng.integers(-10, 10)])
        if rng.random() < 0.1:
            box[3] = box[0] - 1.0  # an empty box: no extent term
        assert _adaptive_grids.pad_epsilon(box) == _grid_build.pad_epsilon(box)


@pytest.mark.parametrize(
    "t",
    [1.0, -1.0, 2.0, -2.0, np.nextafter(2.0, 0), 3.0, 1e-300, -1e-300, 1e300, 0.0, -0.0, 5e-324,
     2.2250738585072014e-308, 12345.678, -0.1],
)
def test_next_up_is_the_successor_or_the_one_after(t):
    u = next_up(t)
    s1 = np.nextafter(t, np.inf)
    s2 = np.nextafter(s1, np.inf)
    assert u > t and u in (s1, s2)


def test_next_up_on_random_magnitudes():
    rng = np.random.default_rng(3)
    for t in rng.standard_normal(2000) * 10.0 ** rng.integers(-300, 300, 2000):
        u = next_up(t)
        s1 = np.nextafter(t, np.inf)
        assert u == s1 or u == np.nextafter(s1, np.inf), t


def test_one_padding_rule_for_grids_and_the_bvh():
    rng = np.random.default_rng(5)
    for extent, mag in zip(rng.random(200) * 10.0 ** rng.integers(-20, 20, 200),
                           rng.random(200) * 10.0 ** rng.integers(-20, 20, 200)):
        assert pad_of(extent, mag) == max(EPS_EXTENT * extent + EPS_COORD * mag, EPS_FLOOR)
        # The BVH passes extent 0: its former rule (1e-12 x magnitude) bit for bit.
        assert pad_of(0.0, mag) == max(1e-12 * mag, EPS_FLOOR)
    box = [1.0, -2.0, 3.0, 4.0, 5.0, 3.5]
    assert _grid_build.pad_epsilon(box) == pad_of(7.0, 5.0)


def test_every_accel_uses_this_module():
    assert _traverse.slab is _robust.slab and _bvh_kernels.slab_planes is _robust.slab_planes
    assert _traverse.next_up is _robust.next_up and _bvh_kernels.next_up is _robust.next_up
    assert bvh.pad_of is _robust.pad_of and _grid_build.pad_of is _robust.pad_of
    assert _adaptive_grids.pad_of is _robust.pad_of
    # No other kernel module steps to a successor with libm's nextafter (it
    # does not inline) or keeps a margin of its own.
    accel = Path(_robust.__file__).parent
    for path in sorted(accel.glob("*.py")):
        if path.name == "_robust.py":
            continue
        text = path.read_text()
        assert "nextafter" not in text, path.name
        for name in ("SLAB_WIDEN", "T_WIDEN", "BOX_PAD", "ULP_UP"):
            assert f"{name} =" not in text, (path.name, name)


def test_the_kernel_cache_depends_on_this_module():
    root = Path(core.__file__).parent
    sources = {p.relative_to(root).as_posix() for p in kernel_sources(root)}
    assert "accel/_robust.py" in sources
