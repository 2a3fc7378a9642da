"""Ray/primitive intersection kernels, float64, two-sided.

Every kernel takes the ray as scalars ``(ox, oy, oz, dx, dy, dz)`` (``d`` need
not be unit length; t is measured in units of ``d``) and an open interval
``(tmin, tmax)``, and returns the hit's t inside it, or ``inf``.  The t a
kernel returns depends only on the primitive and the ray, never on the
interval, so every accel that tests a primitive gets bit-identical t values
(that is what makes "nearest hit equals brute force" exact).

- ``hit_triangle``: watertight (Woop, Benthin & Wald, "Watertight Ray/Triangle
  Intersection", JCGT 2(1), 2013): a ray through a shared edge or vertex hits
  at least one of the triangles that share it.
- ``hit_sphere``: the quadratic of Haines et al. (Ray Tracing Gems ch. 7): the
  discriminant from the vector between the centre and the ray's closest point,
  roots as ``c / q`` and ``q / a`` with ``q = -(b + sign(b) sqrt(disc))``, so
  neither far-away nor huge spheres lose digits to cancellation.
- ``hit_cone``: NFF's open truncated cone (or cylinder) between a base disc and
  an apex disc, no end caps; the same stable quadratic after moving the ray's
  origin to its point closest to the base centre.

``inside`` flags (NFF negative radii): only the inside is visible, i.e. only
hits where the ray leaves the solid, ``dot(d, outward normal) > 0``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from core._jit import INLINE, KERNEL

INF = np.inf


# --- triangles ---------------------------------------------------------------


@njit(**INLINE)
def woop_setup(ox, oy, oz, dx, dy, dz):
    """Per-ray constants of the watertight test, one tuple
    ``(kx, ky, kz, sx, sy, sz, okx, oky, okz)``.

    kz is the axis where |d| is largest; kx, ky the other two, swapped when
    d[kz] < 0 so the winding is kept (which only matters for the sign of the
    edge functions, since triangles are two-sided).  ok* are the origin's
    coordinates on those axes, so a test never indexes the origin by a
    run-time axis."""
    ax, ay, az = abs(dx), abs(dy), abs(dz)
    if ax >= ay and ax >= az:
        kz = 0
    elif ay >= az:
        kz = 1
    else:
        kz = 2
    kx = kz + 1 if kz < 2 else 0
    ky = kx + 1 if kx < 2 else 0
    if kz == 0:
        dkx, dky, dkz = dy, dz, dx
        okx, oky, okz = oy, oz, ox
    elif kz == 1:
        dkx, dky, dkz = dz, dx, dy
        okx, oky, okz = oz, ox, oy
    else:
        dkx, dky, dkz = dx, dy, dz
        okx, oky, okz = ox, oy, oz
    if dkz < 0.0:
        kx, ky = ky, kx
        dkx, dky = dky, dkx
        okx, oky = oky, okx
    return kx, ky, kz, dkx / dkz, dky / dkz, 1.0 / dkz, okx, oky, okz


@njit(**INLINE)
def hit_triangle_pre(tri, i, w, tmin, tmax):
    """Watertight test of triangle ``tri[i]`` (float64 (nt, 3, 3)) with the
    per-ray constants ``w`` of ``woop_setup``; t in (tmin, tmax) or inf."""
    kx, ky, kz, sx, sy, sz, okx, oky, okz = w
    # Vertices relative to the origin, then sheared so the ray is the +z axis.
    ax = tri[i, 0, kx] - okx
    ay = tri[i, 0, ky] - oky
    az = tri[i, 0, kz] - okz
    bx = tri[i, 1, kx] - okx
    by = tri[i, 1, ky] - oky
    bz = tri[i, 1, kz] - okz
    cx = tri[i, 2, kx] - okx
    cy = tri[i, 2, ky] - oky
    cz = tri[i, 2, kz] - okz
    ax = ax - sx * az
    ay = ay - sy * az
    bx = bx - sx * bz
    by = by - sy * bz
    cx = cx - sx * cz
    cy = cy - sy * cz
    # Edge functions; a shared edge gives exactly negated values in both
    # triangles (the products are the same), which is what makes it watertight.
    u = cx * by - cy * bx
    v = ax * cy - ay * cx
    w_ = bx * ay - by * ax
    # Bitwise operators, not `or` / `and`: those short-circuit into up to six
    # data-dependent branches, this is one.  (Computing t for every test and
    # selecting it, with no branch at all, measured slower: the division.)
    if ((u < 0.0) | (v < 0.0) | (w_ < 0.0)) & ((u > 0.0) | (v > 0.0) | (w_ > 0.0)):
        return INF
    det = u + v + w_
    if det == 0.0:
        return INF
    az = sz * az
    bz = sz * bz
    cz = sz * cz
    t = (u * az + v * bz + w_ * cz) / det
    if (t > tmin) & (t < tmax):
        return t
    return INF


@njit(**KERNEL)
def hit_triangle(tri, i, ox, oy, oz, dx, dy, dz, tmin, tmax):
    """Watertight two-sided test of triangle ``tri[i]``; t in (tmin, tmax) or inf."""
    return hit_triangle_pre(tri, i, woop_setup(ox, oy, oz, dx, dy, dz), tmin, tmax)


# --- spheres -----------------------------------------------------------------


@njit(**INLINE)
def hit_sphere(sph, inside, i, ox, oy, oz, dx, dy, dz, tmin, tmax):
    """Sphere ``sph[i]`` (float64 (ns, 4): centre, radius) with flag
    ``inside[i]`` (uint8); t in (tmin, tmax) or inf."""
    r = sph[i, 3]
    fx = ox - sph[i, 0]
    fy = oy - sph[i, 1]
    fz = oz - sph[i, 2]
    a = dx * dx + dy * dy + dz * dz
    b = fx * dx + fy * dy + fz * dz  # half of the usual b
    # Discriminant / a from the centre's distance to the ray's closest point.
    s = b / a
    lx = fx - s * dx
    ly = fy - s * dy
    lz = fz - s * dz
    disc = r * r - (lx * lx + ly * ly + lz * lz)
    if disc < 0.0:
        return INF
    c = fx * fx + fy * fy + fz * fz - r * r
    root = math.sqrt(a * disc)
    q = -(b + root) if b >= 0.0 else -(b - root)
    if q == 0.0:
        t0 = t1 = 0.0  # grazing the sphere exactly at the origin
    else:
        t0 = c / q
        t1 = q / a
    if t0 > t1:
        t0, t1 = t1, t0
    if inside[i] == 0:
        if t0 > tmin and t0 < tmax:
            return t0
    elif t0 == t1:
        return INF  # tangent: the ray does not leave the sphere
    if t1 > tmin and t1 < tmax:
        return t1
    return INF


# --- cones -------------------------------------------------------------------


@njit(**KERNEL)
def _cone_frame(cone, i):
    """Unit axis w, length L and slope k = (ra - rb) / L of cone ``i``."""
    wx = cone[i, 4] - cone[i, 0]
    wy = cone[i, 5] - cone[i, 1]
    wz = cone[i, 6] - cone[i, 2]
    length = math.sqrt(wx * wx + wy * wy + wz * wz)
    if length == 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0
    inv = 1.0 / length
    k = (abs(cone[i, 7]) - abs(cone[i, 3])) * inv
    return wx * inv, wy * inv, wz * inv, length, k


@njit(**KERNEL)
def _cone_root_ok(cone, inside, i, wx, wy, wz, length, k, ox, oy, oz, dx, dy, dz, t, tmin, tmax):
    if not (t > tmin and t < tmax):
        return False
    px = ox + t * dx - cone[i, 0]
    py = oy + t * dy - cone[i, 1]
    pz = oz + t * dz - cone[i, 2]
    s = px * wx + py * wy + pz * wz
    if s < 0.0 or s > length:
        return False
    if inside[i] != 0:
        # Outward normal direction: radial part minus k * r(s) * w.
        rs = abs(cone[i, 3]) + k * s
        nx = px - s * wx - k * rs * wx
        ny = py - s * wy - k * rs * wy
        nz = pz - s * wz - k * rs * wz
        if nx * dx + ny * dy + nz * dz <= 0.0:
            return False
    return True


@njit(**KERNEL)
def hit_cone(cone, inside, i, ox, oy, oz, dx, dy, dz, tmin, tmax):
    """Open cone ``cone[i]`` (float64 (nc, 8): base xyz, base r, apex xyz,
    apex r) with flag ``inside[i]``; t in (tmin, tmax) or inf.

    Surface: points x with |x_perp| = rb + k s, s = (x - base) . w in [0, L]."""
    wx, wy, wz, length, k = _cone_frame(cone, i)
    if length == 0.0:
        return INF
    rb = abs(cone[i, 3])
    a_dd = dx * dx + dy * dy + dz * dz
    # Move the origin to the ray's point closest to the base centre: the
    # quadratic's coefficients then have the size of the cone, not of the
    # distance to it.
    qx0 = ox - cone[i, 0]
    qy0 = oy - cone[i, 1]
    qz0 = oz - cone[i, 2]
    tc = -(qx0 * dx + qy0 * dy + qz0 * dz) / a_dd
    qx = qx0 + tc * dx
    qy = qy0 + tc * dy
    qz = qz0 + tc * dz
    qa = qx * wx + qy * wy + qz * wz
    da = dx * wx + dy * wy + dz * wz
    qpx = qx - qa * wx
    qpy = qy - qa * wy
    qpz = qz - qa * wz
    dpx = dx - da * wx
    dpy = dy - da * wy
    dpz = dz - da * wz
    rq = rb + k * qa
    a = dpx * dpx + dpy * dpy + dpz * dpz - k * k * da * da
    b = qpx * dpx + qpy * dpy + qpz * dpz - k * rq * da  # half
    c = qpx * qpx + qpy * qpy + qpz * qpz - rq * rq
    disc = b * b - a * c
    if disc < 0.0:
        return INF
    root = math.sqrt(disc)
    q = -(b + root) if b >= 0.0 else -(b - root)
    if q == 0.0:
        return INF
    # a == 0 (ray parallel to a side line) leaves the one finite root c / q.
    t0 = c / q + tc
    t1 = q / a + tc if a != 0.0 else INF
    if t0 > t1:
        t0, t1 = t1, t0
    if _cone_root_ok(cone, inside, i, wx, wy, wz, length, k, ox, oy, oz, dx, dy, dz, t0, tmin, tmax):
        return t0
    if _cone_root_ok(cone, inside, i, wx, wy, wz, length, k, ox, oy, oz, dx, dy, dz, t1, tmin, tmax):
        return t1
    return INF


# --- dispatch ------------------------------------------------------------------


@njit(**INLINE)
def hit_prim_pre(geom, p, ox, oy, oz, dx, dy, dz, w, tmin, tmax):
    """``hit_prim`` with the triangle constants of ``woop_setup`` already made
    (the traversal kernels compute them once per ray)."""
    nt = geom.tri.shape[0]
    if p < nt:
        return hit_triangle_pre(geom.tri, p, w, tmin, tmax)
    p -= nt
    ns = geom.sph.shape[0]
    if p < ns:
        return hit_sphere(geom.sph, geom.sph_inside, p, ox, oy, oz, dx, dy, dz, tmin, tmax)
    return hit_cone(geom.cone, geom.cone_inside, p - ns, ox, oy, oz, dx, dy, dz, tmin, tmax)


@njit(**KERNEL)
def hit_prim(geom, p, ox, oy, oz, dx, dy, dz, tmin, tmax):
    """t of the hit of global primitive ``p`` in (tmin, tmax), else inf.

    Global order: triangles, then spheres, then cones (core.scene.model)."""
    return hit_prim_pre(geom, p, ox, oy, oz, dx, dy, dz, woop_setup(ox, oy, oz, dx, dy, dz), tmin, tmax)


@njit(**INLINE)
def prim_kind(geom, p):
    """0 triangle, 1 sphere, 2 cone: the kind of global primitive p, and its
    counter's offset from STAT_TESTS_TRI (every traversal counts tests with it)."""
    nt = geom.tri.shape[0]
    if p < nt:
        return 0
    if p < nt + geom.sph.shape[0]:
        return 1
    return 2


# --- surface -------------------------------------------------------------------


@njit(**KERNEL)
def _unit(x, y, z):
    n = math.sqrt(x * x + y * y + z * z)
    if n == 0.0 or not math.isfinite(n):
        return 0.0, 0.0, 0.0, False
    return x / n, y / n, z / n, True


@njit(**KERNEL)
def surface(geom, p, ox, oy, oz, dx, dy, dz, t):
    """Unit geometric and shading normals at the hit of primitive ``p`` at t:
    ``(ngx, ngy, ngz, nsx, nsy, nsz)``.

    Triangles: ng = normalize((v1 - v0) x (v2 - v0)); smooth triangles
    interpolate ``tri_n`` barycentrically at the hit point.  Spheres and cones:
    the outward normal, flipped for inside-visible ones.  Not face-forwarded
    (the renderer turns them towards the ray)."""
    px = ox + t * dx
    py = oy + t * dy
    pz = oz + t * dz
    nt = geom.tri.shape[0]
    ns = geom.sph.shape[0]
    if p < nt:
        tri = geom.tri
        e1x = tri[p, 1, 0] - tri[p, 0, 0]
        e1y = tri[p, 1, 1] - tri[p, 0, 1]
        e1z = tri[p, 1, 2] - tri[p, 0, 2]
        e2x = tri[p, 2, 0] - tri[p, 0, 0]
        e2y = tri[p, 2, 1] - tri[p, 0, 1]
        e2z = tri[p, 2, 2] - tri[p, 0, 2]
        gx, gy, gz, ok = _unit(e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x)
        if not ok:
            gx, gy, gz, _ = _unit(-dx, -dy, -dz)
        if geom.tri_smooth[p] == 0:
            return gx, gy, gz, gx, gy, gz
        # Barycentrics of the hit point by least squares on the edges, clamped
        # so a hit on an edge (rounding) stays inside.
        vx = px - tri[p, 0, 0]
        vy = py - tri[p, 0, 1]
        vz = pz - tri[p, 0, 2]
        d00 = e1x * e1x + e1y * e1y + e1z * e1z
        d01 = e1x * e2x + e1y * e2y + e1z * e2z
        d11 = e2x * e2x + e2y * e2y + e2z * e2z
        d20 = vx * e1x + vy * e1y + vz * e1z
        d21 = vx * e2x + vy * e2y + vz * e2z
        den = d00 * d11 - d01 * d01
        if den == 0.0:
            return gx, gy, gz, gx, gy, gz
        b1 = min(max((d11 * d20 - d01 * d21) / den, 0.0), 1.0)
        b2 = min(max((d00 * d21 - d01 * d20) / den, 0.0), 1.0)
        if b1 + b2 > 1.0:
            s = b1 + b2
            b1 /= s
            b2 /= s
        b0 = 1.0 - b1 - b2
        tn = geom.tri_n
        sx, sy, sz, ok = _unit(
            b0 * tn[p, 0, 0] + b1 * tn[p, 1, 0] + b2 * tn[p, 2, 0],
            b0 * tn[p, 0, 1] + b1 * tn[p, 1, 1] + b2 * tn[p, 2, 1],
            b0 * tn[p, 0, 2] + b1 * tn[p, 1, 2] + b2 * tn[p, 2, 2],
        )
        if not ok:
            return gx, gy, gz, gx, gy, gz
        return gx, gy, gz, sx, sy, sz
    if p < nt + ns:
        i = p - nt
        sph = geom.sph
        gx, gy, gz, ok = _unit(px - sph[i, 0], py - sph[i, 1], pz - sph[i, 2])
        if not ok:
            gx, gy, gz, _ = _unit(-dx, -dy, -dz)
        if geom.sph_inside[i] != 0:
            gx, gy, gz = -gx, -gy, -gz
        return gx, gy, gz, gx, gy, gz
    i = p - nt - ns
    cone = geom.cone
    wx, wy, wz, length, k = _cone_frame(cone, i)
    qx = px - cone[i, 0]
    qy = py - cone[i, 1]
    qz = pz - cone[i, 2]
    s = qx * wx + qy * wy + qz * wz
    ux, uy, uz, ok = _unit(qx - s * wx, qy - s * wy, qz - s * wz)
    if ok:
        # (u - k w) / sqrt(1 + k^2): the radial direction tilted by the slope.
        gx, gy, gz, ok = _unit(ux - k * wx, uy - k * wy, uz - k * wz)
    if not ok:
        gx, gy, gz, _ = _unit(-dx, -dy, -dz)
    if geom.cone_inside[i] != 0:
        gx, gy, gz = -gx, -gy, -gz
    return gx, gy, gz, gx, gy, gz
