"""Single-primitive kernels against slow, obvious numpy references."""

from __future__ import annotations

import numpy as np
import pytest

from core.accel._prims import hit_cone, hit_prim, hit_sphere, hit_triangle, surface
from core.accel.layout import geometry_of
from core.scene.model import Scene

INF = np.inf
LD = np.longdouble


def _ray_args(o, d):
    return float(o[0]), float(o[1]), float(o[2]), float(d[0]), float(d[1]), float(d[2])


# --- references ---------------------------------------------------------------


def moller_trumbore(v, o, d):
    """(t, u, v) of the ray against the triangle's plane, barycentrics u, v (float64)."""
    e1, e2 = v[1] - v[0], v[2] - v[0]
    p = np.cross(d, e2)
    det = e1 @ p
    if abs(det) < 1e-300:
        return INF, -1.0, -1.0
    s = o - v[0]
    u = (s @ p) / det
    q = np.cross(s, e1)
    w = (d @ q) / det
    return (e2 @ q) / det, u, w


def sphere_ref(c, r, o, d):
    """Both roots of the textbook quadratic in long double."""
    o, d, c = o.astype(LD), d.astype(LD), c.astype(LD)
    f = o - c
    a, b, cc = d @ d, 2 * (f @ d), f @ f - LD(r) * LD(r)
    disc = b * b - 4 * a * cc
    if disc < 0:
        return None
    s = np.sqrt(disc)
    return (-b - s) / (2 * a), (-b + s) / (2 * a)


def cone_ref(cone, o, d):
    """Roots (t, axial s) of the cone in its local frame (axis = z), long double."""
    base, rb, apex, ra = cone[:3].astype(LD), LD(cone[3]), cone[4:7].astype(LD), LD(cone[7])
    axis = apex - base
    length = np.sqrt(axis @ axis)
    w = axis / length
    helper = np.array([1, 0, 0], LD) if abs(w[0]) < 0.9 else np.array([0, 1, 0], LD)
    u = np.cross(w, helper)
    u /= np.sqrt(u @ u)
    v = np.cross(w, u)
    q = o.astype(LD) - base
    lo = np.array([q @ u, q @ v, q @ w])
    ld = np.array([d.astype(LD) @ u, d.astype(LD) @ v, d.astype(LD) @ w])
    k = (ra - rb) / length
    # x^2 + y^2 = (rb + k z)^2
    a = ld[0] ** 2 + ld[1] ** 2 - (k * ld[2]) ** 2
    b = 2 * (lo[0] * ld[0] + lo[1] * ld[1] - k * ld[2] * (rb + k * lo[2]))
    c = lo[0] ** 2 + lo[1] ** 2 - (rb + k * lo[2]) ** 2
    if abs(a) < 1e-30:
        roots = [-c / b] if b != 0 else []
    else:
        disc = b * b - 4 * a * c
        if disc < 0:
            return [], length
        s = np.sqrt(disc)
        roots = [(-b - s) / (2 * a), (-b + s) / (2 * a)]
    return [(t, lo[2] + t * ld[2]) for t in roots], length


# --- triangles ----------------------------------------------------------------


def test_triangle_matches_moller_trumbore():
    rng = np.random.default_rng(11)
    tri = rng.normal(size=(400, 3, 3))
    compared = 0
    for i in range(len(tri)):
        o = rng.normal(size=3) * 4
        d = tri[i].mean(axis=0) + rng.normal(size=3) * 0.6 - o
        t_ref, u, v = moller_trumbore(tri[i], o, d)
        margin = min(u, v, 1 - u - v)
        t = hit_triangle(tri, i, *_ray_args(o, d), 0.0, INF)
        if margin > 1e-7 and t_ref > 1e-9:
            assert t == pytest.approx(t_ref, rel=1e-9)
            compared += 1
        elif margin < -1e-7 or t_ref < -1e-9:
            assert t == INF
            compared += 1
    assert compared > 350


def test_triangle_interval_and_both_sides():
    tri = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]])
    for oz, dz in ((1.0, -1.0), (-1.0, 1.0)):  # front and back
        assert hit_triangle(tri, 0, 0.2, 0.2, oz, 0.0, 0.0, dz, 0.0, INF) == pytest.approx(1.0)
    assert hit_triangle(tri, 0, 0.2, 0.2, 1.0, 0.0, 0.0, -1.0, 1.0, INF) == INF  # open at tmin
    assert hit_triangle(tri, 0, 0.2, 0.2, 1.0, 0.0, 0.0, -1.0, 0.0, 1.0) == INF  # open at tmax
    assert hit_triangle(tri, 0, 0.2, 0.2, 1.0, 0.0, 0.0, -2.0, 0.0, INF) == pytest.approx(0.5)  # t in units of d
    assert hit_triangle(tri, 0, 0.2, 0.2, 1.0, 1.0, 0.0, 0.0, 0.0, INF) == INF  # parallel


def test_triangle_mesh_is_watertight():
    """Rays aimed exactly at shared edges and vertices of a triangulated square
    never slip between its triangles."""
    n = 6
    g = np.linspace(0.0, 1.0, n + 1)
    tris = []
    for i in range(n):
        for j in range(n):
            a, b = (g[i], g[j], 0.0), (g[i + 1], g[j], 0.0)
            c, e = (g[i + 1], g[j + 1], 0.0), (g[i], g[j + 1], 0.0)
            tris += [(a, b, c), (a, c, e)]
    tri = np.array(tris)
    rng = np.random.default_rng(5)
    targets = [(x, y) for x in g[1:-1] for y in g[1:-1]]  # interior vertices
    targets += [((g[i] + g[i + 1]) / 2, g[j]) for i in range(n) for j in range(1, n)]  # edges
    targets += [((g[i] + g[i + 1]) / 2, (g[j] + g[j + 1]) / 2) for i in range(n) for j in range(n)]  # diagonals
    for x, y in targets:
        for _ in range(6):
            o = np.array([x, y, 0.0]) + rng.normal(size=3) * [1, 1, 0] + [0, 0, rng.choice([-2.0, 2.0])]
            d = np.array([x, y, 0.0]) - o
            hits = [hit_triangle(tri, i, *_ray_args(o, d), 0.0, INF) for i in range(len(tri))]
            assert min(hits) < INF, f"ray towards ({x}, {y}) from {o} slipped through the mesh"


# --- spheres ------------------------------------------------------------------


def test_sphere_matches_textbook_roots():
    rng = np.random.default_rng(2)
    sph = np.c_[rng.normal(size=(300, 3)) * 3, rng.random(300) + 0.2]
    outside = np.zeros(300, np.uint8)
    hits = 0
    for i in range(300):
        o = rng.normal(size=3) * 6
        d = sph[i, :3] + rng.normal(size=3) * sph[i, 3] - o
        ref = sphere_ref(sph[i, :3], sph[i, 3], o, d)
        t = hit_sphere(sph, outside, i, *_ray_args(o, d), 0.0, INF)
        if ref is None:
            assert t == INF
            continue
        near = [float(r) for r in ref if r > 1e-9]
        if near and abs(float(ref[1] - ref[0])) > 1e-6:
            assert t == pytest.approx(near[0], rel=1e-9)
            hits += 1
    assert hits > 100


def test_far_small_sphere_keeps_its_discriminant():
    """A unit sphere 1e9 away: the textbook discriminant b^2 - ac cancels to
    noise there; ours keeps the silhouette exact and t to float64 precision."""
    sph = np.array([[0.0, 0.0, 1e9, 1.0]])
    flag = np.zeros(1, np.uint8)
    for off in np.linspace(-1.3, 1.3, 27):
        d = np.array([off, 0.0, 1e9])
        t = hit_sphere(sph, flag, 0, 0.0, 0.0, 0.0, *d, 0.0, INF)
        if abs(off) < 0.999:
            # exact: the ray hits at distance 1e9 - sqrt(1 - off^2) along z (d has z = 1e9)
            assert t * 1e9 == pytest.approx(1e9 - np.sqrt(1 - off * off), abs=1e-5)
        elif abs(off) > 1.001:
            assert t == INF


def test_huge_sphere_hit_lies_on_it():
    r = 1e6
    sph = np.array([[0.0, 0.0, -r, r]])
    flag = np.zeros(1, np.uint8)
    rng = np.random.default_rng(3)
    for _ in range(50):
        o = np.array([*(rng.normal(size=2) * 10), 1.0 + rng.random()])
        d = np.array([*(rng.normal(size=2) * 0.3), -1.0])
        t = hit_sphere(sph, flag, 0, *_ray_args(o, d), 0.0, INF)
        p = (o + t * d).astype(LD) - sph[0, :3].astype(LD)
        assert abs(float(np.sqrt(p @ p) - LD(r))) < 1e-8


def test_inside_visible_sphere_shows_only_its_inside():
    sph = np.array([[0.0, 0.0, 0.0, 1.0]])
    inside = np.ones(1, np.uint8)
    outside = np.zeros(1, np.uint8)
    # From outside: the plain sphere is hit in front, the inside-only one at its back.
    assert hit_sphere(sph, outside, 0, 0.0, 0.0, -3.0, 0.0, 0.0, 1.0, 0.0, INF) == pytest.approx(2.0)
    assert hit_sphere(sph, inside, 0, 0.0, 0.0, -3.0, 0.0, 0.0, 1.0, 0.0, INF) == pytest.approx(4.0)
    # From inside both see the wall ahead.
    for flag in (inside, outside):
        assert hit_sphere(sph, flag, 0, 0.0, 0.0, 0.5, 0.0, 0.0, 1.0, 0.0, INF) == pytest.approx(0.5)
    # Tangent rays do not leave the sphere.
    assert hit_sphere(sph, inside, 0, 1.0, 0.0, -3.0, 0.0, 0.0, 1.0, 0.0, INF) == INF


# --- cones --------------------------------------------------------------------


def test_cone_matches_local_frame_solution():
    rng = np.random.default_rng(4)
    n = 300
    base = rng.normal(size=(n, 3))
    apex = base + rng.normal(size=(n, 3))
    radii = rng.random((n, 2)) * 0.8
    radii[::5, 1] = 0.0  # pointed
    radii[1::5, 1] = radii[1::5, 0]  # cylinders
    radii[:, 0] += 0.05
    cones = np.c_[base, radii[:, 0], apex, radii[:, 1]]
    flag = np.zeros(n, np.uint8)
    compared = 0
    for i in range(n):
        o = rng.normal(size=3) * 5
        d = (base[i] + apex[i]) / 2 + rng.normal(size=3) * 0.5 - o
        roots, length = cone_ref(cones[i], o, d)
        t = hit_cone(cones, flag, i, *_ray_args(o, d), 0.0, INF)
        valid = sorted(float(tr) for tr, s in roots if tr > 1e-9 and 0 <= s <= length)
        ambiguous = any(min(abs(s), abs(s - length)) < 1e-6 for _, s in roots) or (
            len(roots) == 2 and abs(float(roots[0][0] - roots[1][0])) < 1e-6
        )
        if ambiguous:
            continue
        compared += 1
        if valid:
            assert t == pytest.approx(valid[0], rel=1e-9)
        else:
            assert t == INF
    assert compared > 250


def test_cylinder_end_caps_are_open_and_inside_flag():
    cyl = np.array([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 2.0, 1.0]])  # z from 0 to 2, radius 1
    out, ins = np.zeros(1, np.uint8), np.ones(1, np.uint8)
    # Along the axis: through both open ends, nothing.
    assert hit_cone(cyl, out, 0, 0.0, 0.0, -5.0, 0.0, 0.0, 1.0, 0.0, INF) == INF
    # Across: front wall at t = 4, back wall at t = 6 for the inside-only one.
    assert hit_cone(cyl, out, 0, -5.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, INF) == pytest.approx(4.0)
    assert hit_cone(cyl, ins, 0, -5.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, INF) == pytest.approx(6.0)
    # Above the top: misses.
    assert hit_cone(cyl, out, 0, -5.0, 0.0, 2.5, 1.0, 0.0, 0.0, 0.0, INF) == INF
    # Through the open top to the inner wall.
    t = hit_cone(cyl, out, 0, 0.0, 0.0, 3.0, 0.5, 0.0, -1.0, 0.0, INF)
    assert t == pytest.approx(2.0)


# --- dispatch and surface -----------------------------------------------------


@pytest.fixture(scope="module")
def mixed():
    tri = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]])
    normals = np.array([[[0.0, 0, 1], [1, 0, 1], [0, 1, 1]]])
    return Scene.from_arrays(
        tri_vertices=tri, tri_normals=normals, tri_smooth=[True],
        spheres=[[5.0, 0.0, 0.0, 1.0], [8.0, 0.0, 0.0, 1.0]], sphere_inside=[False, True],
        cones=[[0.0, 5.0, 0.0, 1.0, 0.0, 5.0, 2.0, 0.5]],
    )


def test_hit_prim_dispatches_by_global_index(mixed):
    g = geometry_of(mixed)
    assert hit_prim(g, 0, 0.2, 0.2, 1.0, 0.0, 0.0, -1.0, 0.0, INF) == pytest.approx(1.0)
    assert hit_prim(g, 1, 5.0, 0.0, 3.0, 0.0, 0.0, -1.0, 0.0, INF) == pytest.approx(2.0)
    assert hit_prim(g, 2, 8.0, 0.0, 3.0, 0.0, 0.0, -1.0, 0.0, INF) == pytest.approx(4.0)  # inside-only
    assert hit_prim(g, 3, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, INF) == pytest.approx(5.0 - 0.75)
    assert hit_prim(g, 1, 0.2, 0.2, 1.0, 0.0, 0.0, -1.0, 0.0, INF) == INF


def test_surface_normals(mixed):
    g = geometry_of(mixed)
    # Smooth triangle: geometric normal +-z, shading normal interpolated.
    ng_ns = surface(g, 0, 0.0, 0.0, 1.0, 0.0, 0.0, -1.0, 1.0)  # hit at vertex 0
    assert np.allclose(np.abs(ng_ns[:3]), [0, 0, 1])
    assert np.allclose(ng_ns[3:], [0, 0, 1])
    ng_ns = surface(g, 0, 1.0, 0.0, 1.0, 0.0, 0.0, -1.0, 1.0)  # vertex 1: normal (1, 0, 1)/sqrt 2
    assert np.allclose(ng_ns[3:], np.array([1, 0, 1]) / np.sqrt(2))
    ng_ns = surface(g, 0, 0.25, 0.25, 1.0, 0.0, 0.0, -1.0, 1.0)
    expect = 0.5 * np.array([0, 0, 1.0]) + 0.25 * np.array([1, 0, 1]) + 0.25 * np.array([0, 1, 1])
    assert np.allclose(ng_ns[3:], expect / np.linalg.norm(expect))
    # Spheres: outward, flipped when inside-only.
    assert np.allclose(surface(g, 1, 5.0, 0.0, 3.0, 0.0, 0.0, -1.0, 2.0), [0, 0, 1] * 2)
    assert np.allclose(surface(g, 2, 8.0, 0.0, 3.0, 0.0, 0.0, -1.0, 4.0), [0, 0, 1] * 2)
    # Cone: unit, perpendicular to the side line, pointing away from the axis.
    o, d = np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
    t = hit_prim(g, 3, *_ray_args(o, d), 0.0, INF)
    n = np.array(surface(g, 3, *_ray_args(o, d), t)[:3])
    side = np.array([0.0, 0.5, 2.0])  # the side line from base rim (0, 4, 0) to apex rim (0, 4.5, 2)
    assert np.linalg.norm(n) == pytest.approx(1.0)
    assert abs(n @ side) < 1e-12
    assert n[1] < 0  # the hit is on the -y side of the axis (y = 5)
