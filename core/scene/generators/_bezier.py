"""Bicubic Bezier patches: evaluation with limit normals at collapsed edges,
tessellation in the SPD teapot's order, and the Utah teapot's mesh.
"""

from __future__ import annotations

import numpy as np

from core.scene.generators._geometry import _unit
from core.scene.teapot_data import TEAPOT_PATCHES, TEAPOT_VERTICES
from core.scene.triangulate import triangle_is_degenerate


def _bernstein(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cubic Bernstein basis and its derivative at ``t``: two float64 (len(t), 4)."""
    s = 1.0 - t
    b = np.stack([s**3, 3 * t * s**2, 3 * t**2 * s, t**3], axis=1)
    db = np.stack([-3 * s**2, 3 * s**2 - 6 * t * s, 6 * t * s - 3 * t**2, 3 * t**2], axis=1)
    return b, db


def bezier_grid(control: np.ndarray, level: int) -> tuple[np.ndarray, np.ndarray]:
    """Evaluate bicubic Bezier patches on a (level+1) x (level+1) grid.

    ``control`` float64 (np, 4, 4, 3): ``[p, i, j]`` is row i (v) column j (u).
    Returns points and unit normals dS/du x dS/dv, each float64
    (np, level+1, level+1, 3) indexed ``[p, iv, iu]``.

    Where a patch edge collapses to a point (the teapot's lid and bottom
    poles) one derivative vanishes along it; the normal there is the limit from
    inside the patch, taken by replacing the vanished derivative with the mixed
    derivative d2S/dudv (signed towards the interior).  A point where even that
    fails gets the normal of a point nudged 1e-4 into the patch.
    """
    control = np.asarray(control, dtype=np.float64)
    t = np.linspace(0.0, 1.0, level + 1)
    b, db = _bernstein(t)
    pts = np.einsum("vi,uj,pijc->pvuc", b, b, control)
    su = np.einsum("vi,uj,pijc->pvuc", b, db, control)
    sv = np.einsum("vi,uj,pijc->pvuc", db, b, control)
    extent = np.ptp(control.reshape(len(control), -1, 3), axis=1).max(axis=1)[:, None, None]
    tiny = 1e-9 * np.maximum(extent, 1e-300)
    bad_u = np.linalg.norm(su, axis=-1) <= tiny
    bad_v = np.linalg.norm(sv, axis=-1) <= tiny
    if bad_u.any() or bad_v.any():
        suv = np.einsum("vi,uj,pijc->pvuc", db, db, control)
        # dS/du ~ (v - v_edge) d2S/dudv near a collapsed v-edge
        sign_v = np.where(t < 0.5, 1.0, -1.0)[None, :, None, None]
        sign_u = np.where(t < 0.5, 1.0, -1.0)[None, None, :, None]
        su = np.where(bad_u[..., None], sign_v * suv, su)
        sv = np.where(bad_v[..., None], sign_u * suv, sv)
    normals, length = _unit(np.cross(su, sv))
    bad = length <= tiny * tiny
    if bad.any():
        p, iv, iu = np.nonzero(bad)
        nudge = 1e-4
        tv = t[iv] + np.where(t[iv] < 0.5, nudge, -nudge)
        tu = t[iu] + np.where(t[iu] < 0.5, nudge, -nudge)
        bv, dbv = _bernstein(tv)
        bu, dbu = _bernstein(tu)
        cu = np.einsum("ni,nj,nijc->nc", bv, dbu, control[p])
        cv = np.einsum("ni,nj,nijc->nc", dbv, bu, control[p])
        normals[p, iv, iu] = _unit(np.cross(cu, cv))[0]
    return pts, normals


def tessellate_bezier(control: np.ndarray, level: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Triangulate bicubic Bezier patches, level x level quads each.

    ``control`` float64 (np, 4, 4, 3) as in :func:`bezier_grid`.  Each quad
    (iv, iu), iu fastest, gives the triangles (v0u0, v0u1, v1u1) and
    (v1u1, v1u0, v0u0), the SPD teapot's order; zero-area triangles (at
    collapsed edges) are dropped.  Returns ``tri_vertices`` float64 (nt, 3, 3),
    ``tri_normals`` float64 (nt, 3, 3) (unit, from the patch derivatives) and
    ``tri_patch`` int64 (nt,): the patch of each triangle, non-decreasing.
    """
    pts, nrm = bezier_grid(control, level)
    npatch, k = len(pts), level
    iv, iu = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    iv, iu = iv.ravel(), iu.ravel()
    corners = np.stack(
        [
            np.stack([iv, iu], 1), np.stack([iv, iu + 1], 1), np.stack([iv + 1, iu + 1], 1),
            np.stack([iv + 1, iu + 1], 1), np.stack([iv + 1, iu], 1), np.stack([iv, iu], 1),
        ],
        axis=1,
    ).reshape(-1, 3, 2)  # (2 k^2, 3, [iv, iu])
    flat = corners[..., 0] * (k + 1) + corners[..., 1]  # (2 k^2, 3)
    base = (np.arange(npatch) * (k + 1) ** 2)[:, None, None]
    index = (base + flat[None]).reshape(-1, 3)
    tri = pts.reshape(-1, 3)[index]
    tri_n = nrm.reshape(-1, 3)[index]
    patch = np.repeat(np.arange(npatch, dtype=np.int64), 2 * k * k)
    keep = ~triangle_is_degenerate(tri)  # the readers' zero-area rule
    return np.ascontiguousarray(tri[keep]), np.ascontiguousarray(tri_n[keep]), patch[keep]


def teapot_mesh(level: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Utah teapot (z up, on z = 0) tessellated at ``level``; see
    :func:`tessellate_bezier` for the arrays.  32 * 2 * level^2 triangles less
    the 8 * level degenerate ones at the lid and bottom poles."""
    return tessellate_bezier(TEAPOT_VERTICES[TEAPOT_PATCHES], level)
