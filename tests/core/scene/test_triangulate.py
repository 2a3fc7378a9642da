"""Ear clipping against obvious geometry: areas add up, triangles stay inside,
and for non-convex outlines a fan would not have."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.scene.triangulate import triangle_is_degenerate, triangulate, triangulate_many


# -- slow, obvious oracles -------------------------------------------------------------


def shoelace(p2: np.ndarray) -> float:
    x, y = p2[:, 0], p2[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def inside(p2: np.ndarray, q) -> bool:
    """Even-odd point-in-polygon test."""
    x, y = q
    c = False
    k = len(p2)
    for i in range(k):
        (x0, y0), (x1, y1) = p2[i], p2[(i + 1) % k]
        if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
            c = not c
    return c


def tri_area(t2: np.ndarray) -> float:
    (ax, ay), (bx, by), (cx, cy) = t2
    return 0.5 * abs((bx - ax) * (cy - ay) - (by - ay) * (cx - ax))


def all_inside(p2: np.ndarray, tris: np.ndarray) -> bool:
    """Interior sample points of every triangle lie inside the polygon."""
    w = np.array([[1, 1, 1], [4, 1, 1], [1, 4, 1], [1, 1, 4], [2, 2, 1], [1, 2, 2], [2, 1, 2]], float)
    w /= w.sum(1, keepdims=True)
    for t in tris:
        for q in w @ p2[t]:
            if not inside(p2, q):
                return False
    return True


def star(k: int, r_in: float = 0.35) -> np.ndarray:
    a = np.arange(2 * k) * np.pi / k
    r = np.where(np.arange(2 * k) % 2 == 0, 1.0, r_in)
    return np.c_[r * np.cos(a), r * np.sin(a)]


def gear(teeth: int = 36, r_root: float = 0.8, r_tip: float = 1.0) -> np.ndarray:
    """A gear outline with 4 vertices per tooth (144 for 36 teeth), as SPD's gears."""
    pts = []
    for i in range(teeth):
        a0 = 2 * np.pi * i / teeth
        step = 2 * np.pi / teeth / 4
        for j, r in enumerate((r_root, r_tip, r_tip, r_root)):
            a = a0 + j * step
            pts.append((r * np.cos(a), r * np.sin(a)))
    return np.array(pts)


def comb(teeth: int = 8) -> np.ndarray:
    """A comb: a bar along the bottom with long thin teeth on top, deeply non-convex."""
    w = 2.0 * teeth - 1.0
    pts = [(0.0, 0.0), (w, 0.0), (w, 6.0)]
    x = w
    for _ in range(teeth - 1):
        pts += [(x - 1.0, 6.0), (x - 1.0, 1.0), (x - 2.0, 1.0), (x - 2.0, 6.0)]
        x -= 2.0
    pts.append((0.0, 6.0))
    return np.array(pts)


def lift(p2: np.ndarray, seed: int = 0) -> np.ndarray:
    """Place a 2-D outline in a random plane of 3-D space."""
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return np.c_[p2, np.zeros(len(p2))] @ q.T + rng.normal(size=3)


def fan(k: int) -> np.ndarray:
    return np.array([[0, i, i + 1] for i in range(1, k - 1)])


# -- tests -----------------------------------------------------------------------------------


@pytest.mark.parametrize("outline", [star(5), star(12, 0.2), gear(), comb(), gear(36)[::-1]],
                         ids=["star5", "star12", "gear144", "comb", "gear-clockwise"])
def test_non_convex_outlines(outline):
    k = len(outline)
    tris = triangulate(lift(outline))
    assert tris.shape == (k - 2, 3)
    assert set(np.unique(tris)) <= set(range(k))
    areas = [tri_area(outline[t]) for t in tris]
    assert sum(areas) == pytest.approx(shoelace(outline), rel=1e-9)
    assert all_inside(outline, tris)
    assert min(areas) > 0
    # The point of ear clipping: a fan from the first vertex leaves the polygon.
    assert not all_inside(outline, fan(k))


def test_triangles_keep_the_loop_orientation():
    outline = lift(gear(12), seed=3)
    tris = triangulate(outline)
    newell = np.zeros(3)
    for a in range(len(outline)):
        p, q = outline[a], outline[(a + 1) % len(outline)]
        newell += np.cross(p, q)
    for t in tris:
        a, b, c = outline[t]
        assert np.dot(np.cross(b - a, c - a), newell) > 0


def test_collinear_and_duplicate_vertices():
    # A square with extra vertices on its edges and a repeated corner.
    sq = np.array([(0, 0), (0.5, 0), (1, 0), (1, 0), (1, 0.25), (1, 0.5), (1, 1), (0, 1)], float)
    tris = triangulate(lift(sq, 1))
    assert tris.shape == (len(sq) - 2, 3)
    areas = [tri_area(sq[t]) for t in tris]
    assert sum(areas) == pytest.approx(1.0)
    # only the duplicate point forces a zero-area triangle; collinear points do not
    assert sum(a < 1e-12 for a in areas) == 1


def test_all_collinear_gives_only_degenerate_triangles():
    line = np.c_[np.linspace(0, 1, 6), np.linspace(0, 2, 6), np.zeros(6)]
    tris = triangulate(line)
    assert tris.shape == (4, 3)
    assert triangle_is_degenerate(line[tris]).all()


def test_result_does_not_depend_on_the_starting_vertex():
    outline = lift(gear(9), seed=5)
    base = outline[triangulate(outline)]
    for r in (1, 7, 20):
        rolled = np.roll(outline, r, axis=0)
        assert np.array_equal(rolled[triangulate(rolled)], base)


def test_batch_matches_single_polygons():
    polys = [lift(star(5), 1), lift(gear(6), 2), lift(np.array([(0, 0), (1, 0), (0, 1.0)]), 3)]
    off = np.cumsum([0] + [len(p) for p in polys])
    got = triangulate_many(np.concatenate(polys), off)
    want = np.concatenate([triangulate(p) + o for p, o in zip(polys, off)])
    assert np.array_equal(got, want)


def test_bad_input_is_rejected():
    with pytest.raises(ValueError):
        triangulate(np.zeros((2, 3)))
    with pytest.raises(ValueError):
        triangulate_many(np.zeros((5, 3)), [0, 2, 5])


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0.2, 1.0), min_size=3, max_size=40), st.integers(0, 10))
def test_random_star_shaped_polygons(radii, seed):
    """Star-shaped polygons around the origin with random radii: often non-convex."""
    k = len(radii)
    a = np.arange(k) * 2 * np.pi / k
    p2 = np.c_[np.array(radii) * np.cos(a), np.array(radii) * np.sin(a)]
    tris = triangulate(lift(p2, seed))
    areas = [tri_area(p2[t]) for t in tris]
    assert sum(areas) == pytest.approx(shoelace(p2), rel=1e-7)
    assert all_inside(p2, tris[np.array(areas) > 1e-9])
