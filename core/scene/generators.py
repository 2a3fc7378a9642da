"""Procedural test scenes: the SPD databases and the adaptive-grids paper's stress scenes.

Written from the published descriptions of Eric Haines' Standard Procedural
Databases (SPD) and of the scenes of Klimaszewski & Sederberg (1997):

==============  ====================================================  ==========
name            what                                                  size
==============  ====================================================  ==========
``sphereflake`` SPD "balls": recursive sphereflake on a ground         level 0-7
                polygon; level k has sum_{i<=k} 9^i spheres (4: 7,381)
``teapot``      SPD "teapot": the 32 Bezier patches of the Utah        K 1-512
                teapot, K x K quads per patch, smooth normals, over a
                12 x 12 checkerboard (K = 12: 9,120 + 144 polygons)
``tetra``       SPD "tetra": Sierpinski tetrahedron, 4^k triangles     level 1-10
``stadium``     "teapot in a stadium": a teapot ~1e-3 of a huge        K 1-512
                sparse stadium of big triangles and floodlight spheres
``space``       many small clusters (sphereflakes, tetrahedra) far     clusters
                apart in an empty volume, seeded and deterministic     1-20000
``patch``       one flat bicubic Bezier patch in the plane z = 0,      K 1-1024
                parallel to the image plane (the paper's Table 1)
``gears``       SPD-style gears: prisms over non-convex 144-vertex     per side
                outlines (not the SPD file's exact layout)             1-64
``mount``       SPD-style "mount": a fractal (diamond-square) height   level 1-10
                field of 2 x 4^k triangles and 4 glass spheres over it
``tree``        SPD-style "tree": a binary tree of 2^k - 1 cones with  levels 1-18
                a sphere at every joint (green leaves at the tips)
``rings``       SPD-style "rings": tilted rings of 12 cylinders and    layers 1-100
                12 spheres each on concentric pentagons
==============  ====================================================  ==========

Every generator is ``generator(size=None) -> Scene`` (``None``: the default
size above), vectorised with numpy, deterministic, and validates ``size``.
Source primitives are numbered in global primitive order (triangles, then
spheres), which is also the order an NFF writer lists them in, so a scene
survives ``write -> read`` with its source counts.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from core.errors import AdagridError
from core.scene.model import (
    SOURCE_CONE,
    SOURCE_PATCH,
    SOURCE_POLYGON,
    SOURCE_SPHERE,
    SOURCE_TRIANGLE,
    Camera,
    Scene,
)
from core.scene.teapot_data import TEAPOT_PATCHES, TEAPOT_VERTICES
from core.scene.triangulate import triangle_is_degenerate, triangulate_many

#: Background colour of every SPD database.
SPD_BACKGROUND = (0.078, 0.361, 0.753)

#: Sphereflake child radius over parent radius (SPD balls).
FLAKE_RADIUS_RATIO = 1.0 / 3.0


# -- scene assembly -----------------------------------------------------------


class _Parts:
    """Collects triangles (grouped into source polygons), spheres and cones,
    then numbers sources in global primitive order and builds the Scene."""

    def __init__(self) -> None:
        self.materials: list[tuple[float, ...]] = []
        self.tris: list[tuple[np.ndarray, np.ndarray | None, np.ndarray, int, int]] = []
        self.spheres: list[tuple[np.ndarray, int]] = []
        self.cones: list[tuple[np.ndarray, int]] = []

    def material(self, r, g, b, kd, ks, shine, t, ior) -> int:
        """NFF ``f`` order: colour, Kd, Ks, shine, T, index of refraction."""
        self.materials.append((r, g, b, kd, ks, shine, t, ior))
        return len(self.materials) - 1

    def triangles(self, tri: np.ndarray, material: int, kind: int, group=None, normals=None) -> None:
        """``tri`` float64 (m, 3, 3), ``normals`` float64 (m, 3, 3) or None (flat);
        ``group`` int (m,) non-decreasing source polygon of each triangle (None:
        each triangle its own source)."""
        tri = np.asarray(tri, dtype=np.float64).reshape(-1, 3, 3)
        if group is None:
            group = np.arange(len(tri))
            # the readers' canonical corner order for a ``p 3`` (a rotation that
            # starts at the lexicographically smallest corner), so that
            # write -> read keeps the content hash
            index = triangulate_many(tri.reshape(-1, 3), np.arange(0, 3 * len(tri) + 1, 3))
            tri = tri.reshape(-1, 3)[index]
            if normals is not None:
                normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)[index]
        self.tris.append((tri, normals, np.asarray(group, dtype=np.int64), material, kind))

    def quads(self, quads: np.ndarray, material: int) -> None:
        """Planar quads float64 (m, 4, 3), each one SOURCE_POLYGON of two
        triangles, split as the NFF reader splits a ``p 4`` (so the scene
        survives write -> read unchanged)."""
        quads = np.asarray(quads, dtype=np.float64).reshape(-1, 3)
        index = triangulate_many(quads, np.arange(0, len(quads) + 1, 4))
        self.triangles(quads[index], material, SOURCE_POLYGON, group=np.repeat(np.arange(len(quads) // 4), 2))

    def add_spheres(self, spheres: np.ndarray, material: int) -> None:
        self.spheres.append((np.asarray(spheres, dtype=np.float64).reshape(-1, 4), material))

    def add_cones(self, cones: np.ndarray, material: int) -> None:
        """Cones float64 (m, 8): base centre, base radius, apex centre, apex
        radius (NFF ``c``; equal radii make a cylinder)."""
        self.cones.append((np.asarray(cones, dtype=np.float64).reshape(-1, 8), material))

    def build(self, *, name: str, camera: Camera, lights, background=SPD_BACKGROUND) -> Scene:
        tri_v, tri_n, tri_s, mats, srcs, kinds = [], [], [], [], [], []
        next_source = 0
        for tri, normals, group, material, kind in self.tris:
            if len(tri) == 0:
                continue
            smooth = normals is not None
            tri_v.append(tri)
            tri_n.append(normals if smooth else np.zeros_like(tri))
            tri_s.append(np.full(len(tri), smooth))
            mats.append(np.full(len(tri), material, dtype=np.int32))
            # dense renumbering of the groups keeps sources consecutive
            first = np.concatenate([[True], group[1:] != group[:-1]])
            local = np.cumsum(first) - 1
            srcs.append(next_source + local)
            kinds.append(np.full(int(local[-1]) + 1, kind, dtype=np.int8))
            next_source += int(local[-1]) + 1
        sph, con = [], []
        for out, items, kind in ((sph, self.spheres, SOURCE_SPHERE), (con, self.cones, SOURCE_CONE)):
            for rows, material in items:
                out.append(rows)
                mats.append(np.full(len(rows), material, dtype=np.int32))
                srcs.append(next_source + np.arange(len(rows)))
                kinds.append(np.full(len(rows), kind, dtype=np.int8))
                next_source += len(rows)
        cat = lambda parts, shape, dtype: (  # noqa: E731
            np.concatenate(parts) if parts else np.zeros(shape, dtype=dtype)
        )
        lights = np.asarray(lights, dtype=np.float64).reshape(-1, 3)
        # canonical material table, as the NFF reader builds it: rows in order of
        # first use along the global primitive order, equal rows shared
        prim_material = cat(mats, (0,), np.int32)
        table = np.asarray(self.materials, dtype=np.float64).reshape(-1, 8)
        _, first = np.unique(prim_material, return_index=True)
        rows: dict[bytes, int] = {}
        remap = np.zeros(len(table), dtype=np.int32)
        for m in prim_material[np.sort(first)]:
            remap[m] = rows.setdefault(table[m].tobytes(), len(rows))
        used = [np.frombuffer(key) for key in rows]
        return Scene.from_arrays(
            tri_vertices=cat(tri_v, (0, 3, 3), np.float64),
            tri_normals=cat(tri_n, (0, 3, 3), np.float64),
            tri_smooth=cat(tri_s, (0,), bool),
            spheres=cat(sph, (0, 4), np.float64),
            cones=cat(con, (0, 8), np.float64),
            prim_material=remap[prim_material],
            prim_source=cat(srcs, (0,), np.int64),
            source_kind=cat(kinds, (0,), np.int8),
            materials=used,
            # NFF lights without a colour are white
            lights=np.concatenate([lights, np.ones_like(lights)], axis=1),
            background=background,
            camera=camera,
            name=name,
        )


#: Each generator's size argument: (lowest, highest, default, meaning).
SIZES = {
    "sphereflake": (0, 7, 4, "(recursion level)"),
    "teapot": (1, 512, 12, "(quads per patch edge)"),
    "tetra": (1, 10, 6, "(recursion level)"),
    "stadium": (1, 512, 12, "(teapot quads per patch edge)"),
    "space": (1, 20000, 100, "(number of clusters)"),
    "patch": (1, 1024, 32, "(quads per patch edge)"),
    "gears": (1, 64, 4, "(gears per side)"),
    "mount": (1, 10, 6, "(subdivision level)"),
    "tree": (1, 18, 12, "(branch levels)"),
    "rings": (1, 100, 11, "(pentagonal layers)"),
}


def check_size(name: str, size) -> int:
    """The size generator ``name`` runs at (``size``, or its default for
    None); AdagridError naming the valid range otherwise."""
    lo, hi, default, meaning = SIZES[name]
    if size is None:
        return default
    if isinstance(size, (bool, np.bool_)) or not isinstance(size, (int, np.integer)):
        raise AdagridError(
            f"{name}: size must be an integer {meaning} in [{lo}, {hi}] (default {default}), got {size!r}"
        )
    if not lo <= int(size) <= hi:
        raise AdagridError(
            f"{name}: size {int(size)} is out of range; use an integer {meaning} in [{lo}, {hi}] (default {default})"
        )
    return int(size)


# -- small geometry helpers ----------------------------------------------------


def _axis_rotation(axis, angle: float) -> np.ndarray:
    """float64 (3, 3): right-handed rotation by ``angle`` radians about ``axis``."""
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) * math.cos(angle) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * np.outer(k, k)


def _rotations_from_z(d: np.ndarray) -> np.ndarray:
    """float64 (n, 3, 3): for unit directions ``d`` (n, 3), the shortest-arc
    rotation taking +z to d (about z x d); +z itself gives the identity and -z a
    half turn about y."""
    sin = np.hypot(d[:, 0], d[:, 1])
    cos = d[:, 2]
    safe = np.where(sin > 1e-12, sin, 1.0)
    kx, ky = -d[:, 1] / safe, d[:, 0] / safe  # unit z x d; its z component is 0
    one_c = 1.0 - cos
    r = np.empty((len(d), 3, 3))
    r[:, 0, 0] = cos + one_c * kx * kx
    r[:, 0, 1] = one_c * kx * ky
    r[:, 0, 2] = sin * ky
    r[:, 1, 0] = one_c * kx * ky
    r[:, 1, 1] = cos + one_c * ky * ky
    r[:, 1, 2] = -sin * kx
    r[:, 2, 0] = -sin * ky
    r[:, 2, 1] = sin * kx
    r[:, 2, 2] = cos
    polar = sin <= 1e-12
    if polar.any():
        r[polar] = np.where(cos[polar, None, None] > 0, np.eye(3), np.diag([-1.0, 1.0, -1.0]))
    return r


def _checkerboard(n: int, lo: float, hi: float, z: float) -> tuple[np.ndarray, np.ndarray]:
    """Quads float64 (n*n, 4, 3) of an n x n board in the plane z, x outer and
    y inner loop, corners (x0,y0) (x1,y0) (x1,y1) (x0,y1); and bool (n*n,),
    true on the cells with i + j odd."""
    edges = np.linspace(lo, hi, n + 1)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    i, j = i.ravel(), j.ravel()
    x0, x1, y0, y1 = edges[i], edges[i + 1], edges[j], edges[j + 1]
    zz = np.full_like(x0, z)
    quads = np.stack(
        [np.stack([x0, y0, zz], 1), np.stack([x1, y0, zz], 1), np.stack([x1, y1, zz], 1), np.stack([x0, y1, zz], 1)],
        axis=1,
    )
    return quads, (i + j) % 2 == 1


# -- Bezier patches --------------------------------------------------------------


def _bernstein(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cubic Bernstein basis and its derivative at ``t``: two float64 (len(t), 4)."""
    s = 1.0 - t
    b = np.stack([s**3, 3 * t * s**2, 3 * t**2 * s, t**3], axis=1)
    db = np.stack([-3 * s**2, 3 * s**2 - 6 * t * s, 6 * t * s - 3 * t**2, 3 * t**2], axis=1)
    return b, db


def _unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0), n[..., 0]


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


# -- the generators ----------------------------------------------------------------


def _flake_directions() -> np.ndarray:
    """float64 (9, 3): unit directions of a sphere's children in its own frame
    (parent direction +z): three triplets 120 degrees apart about z, each a
    triplet of cube-face diagonals tilted so one of them rises 54.7 degrees
    (asin(2 / sqrt 6)) from the equator; 3 children end up above, 6 below."""
    h = 1.0 / math.sqrt(2.0)
    trio = np.array([[h, h, 0.0], [h, 0.0, -h], [0.0, h, -h]])
    tilt = _axis_rotation([1.0, -1.0, 0.0], math.asin(2.0 / math.sqrt(6.0)))
    trio = trio @ tilt.T
    sets = [trio @ _axis_rotation([0.0, 0.0, 1.0], k * 2.0 * math.pi / 3.0).T for k in range(3)]
    return np.concatenate(sets)


def sphereflake(size: int | None = None) -> Scene:
    """SPD "balls": a sphereflake of recursion level ``size`` (default 4) on a
    24 x 24 ground square.

    The root sphere (radius 0.5 at the origin) points along +z; every sphere
    of radius r has 9 children of radius r/3 touching it, at distance 4r/3
    along the directions of :func:`_flake_directions` turned (shortest arc)
    from +z onto the parent's own direction, and each child points away from
    its parent.  Spheres are listed depth first (sphere, then each child's
    subtree), as the SPD file lists them.  Level k: sum_{i=0..k} 9^i spheres.
    """
    level = check_size("sphereflake", size)
    objset = _flake_directions()
    count = sum(9**i for i in range(level + 1))
    spheres = np.empty((count, 4))
    centres = np.zeros((1, 3))
    dirs = np.array([[0.0, 0.0, 1.0]])
    pos = np.zeros(1, dtype=np.int64)
    radius = 0.5
    spheres[0] = (0.0, 0.0, 0.0, radius)
    for depth in range(1, level + 1):
        child_dirs = np.einsum("nij,kj->nki", _rotations_from_z(dirs), objset)  # (n, 9, 3)
        centres = (centres[:, None, :] + radius * (1.0 + FLAKE_RADIUS_RATIO) * child_dirs).reshape(-1, 3)
        dirs = child_dirs.reshape(-1, 3)
        radius *= FLAKE_RADIUS_RATIO
        # depth-first position: parent, then 9 subtrees of this many spheres
        subtree = sum(9**i for i in range(level - depth + 1))
        pos = (pos[:, None] + 1 + np.arange(9) * subtree).reshape(-1)
        spheres[pos, :3] = centres
        spheres[pos, 3] = radius

    parts = _Parts()
    ground = parts.material(1.0, 0.75, 0.33, 0.8, 0.0, 100000.0, 0.0, 1.0)
    balls = parts.material(1.0, 0.9, 0.7, 0.5, 0.5, 3.0827, 0.0, 1.0)
    parts.quads([[[12, 12, -0.5], [-12, 12, -0.5], [-12, -12, -0.5], [12, -12, -0.5]]], ground)
    parts.add_spheres(spheres, balls)
    return parts.build(
        name=f"sphereflake-{level}",
        camera=Camera(eye=(2.1, 1.3, 1.7), at=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0), angle=45.0, hither=0.01),
        lights=[(4, 3, 2), (1, -4, 4), (-3, 1, 5)],
    )


def _teapot_parts(parts: _Parts, level: int) -> None:
    """SPD teapot content: 12 x 12 checkerboard on [-4, 4]^2 (white cells
    first, then grey) and the tessellated teapot."""
    white = parts.material(1.0, 1.0, 1.0, 0.5, 0.5, 4.81884, 0.0, 0.0)
    grey = parts.material(0.5, 0.5, 0.5, 0.5, 0.5, 4.81884, 0.0, 0.0)
    pot = parts.material(1.0, 0.5, 0.1, 0.75, 0.25, 3.0827, 0.0, 0.0)
    quads, odd = _checkerboard(12, -4.0, 4.0, 0.0)
    parts.quads(quads[odd], white)
    parts.quads(quads[~odd], grey)
    tri, nrm, _ = teapot_mesh(level)
    parts.triangles(tri, pot, SOURCE_PATCH, normals=nrm)


def teapot(size: int | None = None) -> Scene:
    """SPD "teapot": the Utah teapot tessellated at ``size`` (default 12) over
    a 12 x 12 checkerboard.

    Triangles: 288 floor triangles (144 quads, SOURCE_POLYGON), then
    64 size^2 - 8 size smooth patch triangles (SOURCE_PATCH; size 12: 9,120,
    as the SPD file); at size 1 the spout tip's corners are collinear and its
    2 patches vanish too."""
    level = check_size("teapot", size)
    parts = _Parts()
    _teapot_parts(parts, level)
    return parts.build(
        name=f"teapot-{level}",
        camera=Camera(eye=(4.86, 7.2, 5.4), at=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0), angle=45.0, hither=1.0),
        lights=[(-3.1, 9.8, 12.1), (11.3, 5.1, 8.8)],
    )


#: Tetrahedron corners A, B, C, D inscribed in the cube [-1, 1]^3.
_TETRA_CORNERS = np.array([[-1.0, -1.0, 1.0], [-1.0, 1.0, -1.0], [1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
#: Faces ABC, DCB, CDA, BAD (outward-facing, counter-clockwise seen from outside).
_TETRA_FACES = np.array([[0, 1, 2], [3, 2, 1], [2, 3, 0], [1, 0, 3]])


def _sierpinski(level: int, centre=(0.0, 0.0, 0.0), scale: float = 1.0) -> np.ndarray:
    """float64 (4^level, 3, 3): the faces of the 4^(level-1) leaf tetrahedra,
    each parent replaced by 4 half-size copies at its corners A, B, C, D."""
    centres = np.asarray(centre, dtype=np.float64).reshape(1, 3)
    half = scale
    for _ in range(level - 1):
        half *= 0.5
        centres = (centres[:, None, :] + half * _TETRA_CORNERS[None]).reshape(-1, 3)
    corners = centres[:, None, :] + half * _TETRA_CORNERS[None]  # (n, 4, 3)
    return corners[:, _TETRA_FACES].reshape(-1, 3, 3)


def tetra(size: int | None = None) -> Scene:
    """SPD "tetra": a Sierpinski tetrahedron of level ``size`` (default 6), the
    unit-cube-inscribed tetrahedron replaced size - 1 times by 4 half copies:
    4^size triangles (6: 4,096)."""
    level = check_size("tetra", size)
    parts = _Parts()
    red = parts.material(1.0, 0.2, 0.2, 1.0, 0.0, 100000.0, 0.0, 0.0)
    parts.triangles(_sierpinski(level), red, SOURCE_TRIANGLE)
    return parts.build(
        name=f"tetra-{level}",
        camera=Camera(
            eye=(1.02285, -3.17715, -2.17451), at=(-0.004103, -0.004103, 0.216539),
            up=(-0.816497, -0.816497, 0.816497), angle=45.0, hither=1.0,
        ),
        lights=[(2, -18, -5)],
    )


#: Stadium radius; the teapot (about 6.5 wide) is ~1e-3 of the scene.
STADIUM_RADIUS = 3000.0


def stadium(size: int | None = None) -> Scene:
    """"Teapot in a stadium": the SPD teapot scene (tessellated at ``size``,
    default 12) on the centre spot of a stadium 6 km across.

    Around it: an 8 x 8 field of 750-unit squares at z = -0.01 (just under the
    checkerboard), 6 tiers of stands (48 segments, a riser and a tread quad
    each) from radius 1500 to 3000 rising to z = 900, and 12 floodlight
    spheres of radius 60 on a ring of radius 3100 at z = 1500.  The camera
    frames the teapot, so renders show it with stands behind."""
    level = check_size("stadium", size)
    parts = _Parts()
    _teapot_parts(parts, level)
    field = parts.material(0.2, 0.6, 0.2, 0.8, 0.0, 1.0, 0.0, 1.0)
    stands = parts.material(0.6, 0.6, 0.65, 0.8, 0.1, 10.0, 0.0, 1.0)
    lamps = parts.material(1.0, 1.0, 0.9, 0.9, 0.3, 20.0, 0.0, 1.0)
    quads, _ = _checkerboard(8, -STADIUM_RADIUS, STADIUM_RADIUS, -0.01)
    parts.quads(quads, field)

    seg, tiers = 48, 6
    a = np.linspace(0.0, 2.0 * math.pi, seg + 1)
    ca, sa = np.cos(a), np.sin(a)
    radii = np.linspace(0.5 * STADIUM_RADIUS, STADIUM_RADIUS, tiers + 1)
    heights = np.linspace(0.0, 0.3 * STADIUM_RADIUS, tiers + 1)

    def ring(r, z, k):
        return np.stack([r * ca[k], r * sa[k], np.full(len(k), z)], axis=1)

    k0, k1 = np.arange(seg), np.arange(1, seg + 1)
    steps = []
    for t in range(tiers):
        r, z0, z1, r_next = radii[t], heights[t], heights[t + 1], radii[t + 1]
        riser = np.stack([ring(r, z0, k0), ring(r, z0, k1), ring(r, z1, k1), ring(r, z1, k0)], axis=1)
        tread = np.stack([ring(r, z1, k0), ring(r, z1, k1), ring(r_next, z1, k1), ring(r_next, z1, k0)], axis=1)
        steps += [riser, tread]
    parts.quads(np.concatenate(steps), stands)

    b = np.linspace(0.0, 2.0 * math.pi, 12, endpoint=False)
    ring_r = STADIUM_RADIUS + 100.0
    parts.add_spheres(
        np.stack([ring_r * np.cos(b), ring_r * np.sin(b), np.full(12, 1500.0), np.full(12, 60.0)], axis=1), lamps
    )
    return parts.build(
        name=f"stadium-{level}",
        camera=Camera(eye=(4.86, 7.2, 5.4), at=(0.0, 0.0, 1.0), up=(0.0, 0.0, 1.0), angle=45.0, hither=0.1),
        lights=[(-3.1, 9.8, 12.1), (0.0, 0.0, 2000.0)],
    )


#: Edge of the cube the space clusters are scattered in.
SPACE_EXTENT = 1000.0
#: Seed of the space scene's numpy Generator.
SPACE_SEED = 1997
#: Detail of the space clusters: sphereflake and Sierpinski levels.  A cluster
#: must hold hundreds of primitives for the scene to test what it is for: a
#: regular n^(1/3) grid puts each cluster in one or two voxels, so a ray
#: through a cluster's voxel tests the whole cluster.
SPACE_FLAKE_LEVEL = 3
SPACE_TETRA_LEVEL = 5
#: Primitives per even (sphereflake) and odd (Sierpinski) cluster.
SPACE_FLAKE_SPHERES = sum(9**i for i in range(SPACE_FLAKE_LEVEL + 1))
SPACE_TETRA_TRIANGLES = 4**SPACE_TETRA_LEVEL


def space(size: int | None = None) -> Scene:
    """Sparse "space": ``size`` clusters (default 100) scattered uniformly in a
    cube of edge 1000 centred on the origin (numpy Generator seeded 1997).

    Even clusters are sphereflakes of level SPACE_FLAKE_LEVEL (3: 820
    spheres), odd ones Sierpinski tetrahedra of level SPACE_TETRA_LEVEL (5:
    1,024 triangles), each scaled 2 to 8, so a cluster is ~1% of the scene.  The camera looks at the first cluster from just outside
    it, towards the centre, with the rest of the volume behind."""
    count = check_size("space", size)
    rng = np.random.default_rng(SPACE_SEED)
    centres = rng.uniform(-0.5 * SPACE_EXTENT, 0.5 * SPACE_EXTENT, size=(count, 3))
    scales = rng.uniform(2.0, 8.0, size=count)

    parts = _Parts()
    flake_mat = parts.material(0.9, 0.8, 0.6, 0.6, 0.4, 20.0, 0.0, 1.0)
    tetra_mat = parts.material(0.3, 0.6, 0.9, 0.8, 0.2, 10.0, 0.0, 1.0)
    flake = sphereflake(SPACE_FLAKE_LEVEL).spheres  # unit sphereflake, root radius 0.5 at the origin
    tet = _sierpinski(SPACE_TETRA_LEVEL)  # in [-1, 1]^3
    fl = np.arange(0, count, 2)
    te = np.arange(1, count, 2)
    sph = np.empty((len(fl), len(flake), 4))
    sph[..., :3] = centres[fl, None, :] + scales[fl, None, None] * flake[None, :, :3]
    sph[..., 3] = scales[fl, None] * flake[None, :, 3]
    tris = centres[te, None, None, :] + 0.5 * scales[te, None, None, None] * tet[None]
    parts.triangles(tris.reshape(-1, 3, 3), tetra_mat, SOURCE_TRIANGLE)
    parts.add_spheres(sph.reshape(-1, 4), flake_mat)
    # look at the first cluster from just outside it, towards the volume centre,
    # so that one cluster fills part of the view and the others lie behind it
    at = centres[0]
    out = at / max(float(np.linalg.norm(at)), 1e-9)
    eye = at + 6.0 * scales[0] * out
    d = SPACE_EXTENT
    return parts.build(
        name=f"space-{count}",
        camera=Camera(eye=tuple(eye), at=tuple(at), up=(0.0, 0.0, 1.0), angle=45.0, hither=0.1),
        lights=[tuple(eye + [0.0, 0.0, 4.0 * scales[0]]), (2 * d, 1.5 * d, 3 * d)],
        background=(0.0, 0.0, 0.02),
    )


#: Control points (4, 4, 3) of the flat patch: a warped grid in z = 0, u along
#: +x and v along +y, so dS/du x dS/dv = +z faces the camera.
_FLAT_PATCH = np.array(
    [
        [[-1.0, -1.0, 0], [-0.2, -1.1, 0], [0.4, -0.9, 0], [1.0, -1.0, 0]],
        [[-1.1, -0.3, 0], [-0.5, -0.1, 0], [0.3, -0.5, 0], [0.9, -0.3, 0]],
        [[-0.9, 0.3, 0], [-0.1, 0.6, 0], [0.6, 0.2, 0], [1.1, 0.4, 0]],
        [[-1.0, 1.0, 0], [-0.4, 0.9, 0], [0.2, 1.1, 0], [1.0, 1.0, 0]],
    ],
    dtype=np.float64,
)


def patch(size: int | None = None) -> Scene:
    """A flat bicubic Bezier patch in the plane z = 0 (zero thickness along the
    view axis), tessellated into ``size`` x ``size`` quads (default 32): 2 size^2
    smooth triangles, all normals +z.  The camera looks straight down -z."""
    level = check_size("patch", size)
    tri, nrm, _ = tessellate_bezier(_FLAT_PATCH[None], level)
    parts = _Parts()
    mat = parts.material(0.8, 0.7, 0.3, 0.8, 0.2, 20.0, 0.0, 1.0)
    parts.triangles(tri, mat, SOURCE_PATCH, normals=nrm)
    return parts.build(
        name=f"patch-{level}",
        camera=Camera(eye=(0.0, 0.0, 3.5), at=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), angle=45.0, hither=0.01),
        lights=[(1.0, 2.0, 4.0)],
    )


#: Teeth per gear; 4 outline vertices per tooth give the SPD gears' 144-gons.
GEAR_TEETH = 36


def _gear_outline(teeth: int, inner: float, outer: float, phase: float) -> np.ndarray:
    """float64 (4 * teeth, 2): a non-convex gear outline, counter-clockwise;
    per tooth a root point, two tip points and a root point again (trapezoid
    teeth with half the pitch on top)."""
    pitch = 2.0 * math.pi / teeth
    frac = np.array([0.0, 0.2, 0.45, 0.65])  # root, tip, tip, root, as fractions of a pitch
    rad = np.array([inner, outer, outer, inner])
    ang = phase + (np.arange(teeth)[:, None] + frac[None]) * pitch
    r = np.broadcast_to(rad, ang.shape)
    return np.stack([r * np.cos(ang), r * np.sin(ang)], axis=-1).reshape(-1, 2)


def gears(size: int | None = None) -> Scene:
    """SPD-style "gears": ``size`` x ``size`` gears (default 4) standing on a
    floor square; each gear a prism over a non-convex 144-vertex outline
    (:data:`GEAR_TEETH` trapezoid teeth): top and bottom faces are single
    144-gon polygon sources triangulated by the NFF reader's ear clipper, and
    the 144 side walls are quads.  Neighbours are turned half a tooth so their
    teeth interleave.  Not the SPD file's exact layout."""
    n = check_size("gears", size)
    parts = _Parts()
    floor = parts.material(0.6, 0.6, 0.6, 0.8, 0.0, 1.0, 0.0, 1.0)
    metal = [parts.material(0.9, 0.6, 0.2, 0.6, 0.4, 30.0, 0.0, 1.0),
             parts.material(0.4, 0.6, 0.9, 0.6, 0.4, 30.0, 0.0, 1.0)]
    spacing, thick = 1.88, 0.25
    half = 0.5 * spacing * n + 0.5
    parts.quads([[[-half, -half, 0.0], [half, -half, 0.0], [half, half, 0.0], [-half, half, 0.0]]], floor)
    pitch = 2.0 * math.pi / GEAR_TEETH
    for parity in (0, 1):
        ij = [(i, j) for i in range(n) for j in range(n) if (i + j) % 2 == parity]
        if not ij:
            continue
        outline = _gear_outline(GEAR_TEETH, 0.85, 1.0, 0.5 * pitch * parity)
        k = len(outline)
        centres = (np.array(ij, dtype=np.float64) - 0.5 * (n - 1)) * spacing
        xy = centres[:, None, :] + outline[None]  # (g, k, 2)
        bottom = np.concatenate([xy, np.zeros((len(ij), k, 1))], axis=2)
        top = np.concatenate([xy, np.full((len(ij), k, 1), thick)], axis=2)
        # caps: top counter-clockwise seen from above (normal +z), bottom reversed
        caps = np.stack([top, bottom[:, ::-1]], axis=1).reshape(-1, 3)
        index = triangulate_many(caps, np.arange(0, len(caps) + 1, k))
        parts.triangles(caps[index], metal[parity], SOURCE_POLYGON,
                        group=np.repeat(np.arange(2 * len(ij)), k - 2))
        nxt = np.roll(np.arange(k), -1)
        walls = np.stack([bottom, bottom[:, nxt], top[:, nxt], top], axis=2)  # outward, (g, k, 4, 3)
        parts.quads(walls.reshape(-1, 4, 3), metal[parity])
    return parts.build(
        name=f"gears-{n}",
        camera=Camera(eye=(0.6 * half, -2.2 * half, 1.6 * half), at=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0),
                      angle=45.0, hither=0.01),
        lights=[(2.0 * half, -half, 3.0 * half), (-2.0 * half, -2.0 * half, 2.0 * half)],
    )


# -- SPD-style mount, tree and rings (written from the SPD's descriptions, not
# its files' exact numbers) ------------------------------------------------------


#: Seed of the mount's midpoint displacement (the scene is deterministic).
MOUNT_SEED = 1997
#: Amplitude factor per subdivision level (2^-H with roughness H = 0.8).
MOUNT_ROUGHNESS = 2.0**-0.8


def _neighbour_mean(h: np.ndarray, rows: np.ndarray, cols: np.ndarray, d: int) -> np.ndarray:
    """Mean of the (up to 4) lattice neighbours at distance d of the points
    (rows, cols) that lie inside ``h``."""
    total = np.zeros(len(rows))
    count = np.zeros(len(rows))
    n = h.shape[0]
    for dr, dc in ((-d, 0), (d, 0), (0, -d), (0, d)):
        r, c = rows + dr, cols + dc
        ok = (r >= 0) & (r < n) & (c >= 0) & (c < n)
        total[ok] += h[r[ok], c[ok]]
        count[ok] += 1
    return total / count


def _diamond_square(level: int, rng: np.random.Generator) -> np.ndarray:
    """float64 (2^level + 1, 2^level + 1): a fractal height field by
    diamond-square midpoint displacement; corners 0, the first centre 1 (the
    peak), displacements uniform in +-amplitude, the amplitude shrinking by
    MOUNT_ROUGHNESS a level."""
    n = 2**level
    h = np.zeros((n + 1, n + 1))
    step, amp, first = n, 0.5, True
    while step > 1:
        half = step // 2
        centre = np.arange(half, n, step)
        cr, cc = np.meshgrid(centre, centre, indexing="ij")
        mean = 0.25 * (h[cr - half, cc - half] + h[cr - half, cc + half] + h[cr + half, cc - half] + h[cr + half, cc + half])
        h[cr, cc] = 1.0 if first else mean + amp * rng.uniform(-1.0, 1.0, mean.shape)
        for r0, c0 in ((0, half), (half, 0)):
            rr, cc2 = np.meshgrid(np.arange(r0, n + 1, step), np.arange(c0, n + 1, step), indexing="ij")
            rr, cc2 = rr.ravel(), cc2.ravel()
            h[rr, cc2] = _neighbour_mean(h, rr, cc2, half) + amp * rng.uniform(-1.0, 1.0, len(rr))
        step, amp, first = half, amp * MOUNT_ROUGHNESS, False
    return h


def mount(size: int | None = None) -> Scene:
    """SPD-style "mount": a fractal mountain over [-1, 1]^2 with four glass
    spheres above it.  The height field is ``_diamond_square`` at level
    ``size`` (default 6), each lattice cell two triangles (2 x 4^size
    triangles; 6: 8,192, as the SPD's mount), shared corners exactly equal so
    the surface has no cracks.  Not the SPD file's exact mountain."""
    level = check_size("mount", size)
    n = 2**level
    h = 0.45 * np.clip(_diamond_square(level, np.random.default_rng(MOUNT_SEED)), -0.2, None)
    xy = np.linspace(-1.0, 1.0, n + 1)
    gx, gy = np.meshgrid(xy, xy, indexing="ij")
    v = np.stack([gx, gy, h], axis=-1)  # (n + 1, n + 1, 3), x outer
    p00, p10, p11, p01 = v[:-1, :-1], v[1:, :-1], v[1:, 1:], v[:-1, 1:]
    # counter-clockwise seen from above: normals point up
    tri = np.stack([np.stack([p00, p10, p11], axis=2), np.stack([p00, p11, p01], axis=2)], axis=2).reshape(-1, 3, 3)
    parts = _Parts()
    rock = parts.material(1.0, 0.9, 0.7, 0.5, 0.0, 0.0, 0.0, 1.0)
    glass = parts.material(1.0, 1.0, 1.0, 0.0, 0.5, 30.0, 0.9, 1.5)
    parts.triangles(tri, rock, SOURCE_TRIANGLE)
    centres = np.array([[-0.45, -0.4], [0.4, -0.5], [0.35, 0.45], [-0.5, 0.35]])
    radius = 0.14
    top = float(h.max())
    parts.add_spheres([(x, y, top + 1.5 * radius, radius) for x, y in centres], glass)
    return parts.build(
        name=f"mount-{level}",
        camera=Camera(eye=(-1.6, -2.6, 1.5), at=(0.0, 0.0, 0.15), up=(0.0, 0.0, 1.0), angle=45.0, hither=0.01),
        lights=[(-3.0, -2.0, 4.0), (2.5, -3.0, 3.0)],
    )


#: Tree: branch angles (degrees) either side of the parent's direction, the
#: turn of the branching plane per level, and the shrink factors per level.
TREE_ANGLES = (32.0, -24.0)
TREE_TWIST = 90.0
TREE_LENGTH = (0.78, 0.68)
TREE_TAPER = 0.72


def _rotate(v: np.ndarray, k: np.ndarray, angle: float) -> np.ndarray:
    """Rows of ``v`` rotated by ``angle`` radians about the unit rows of ``k`` (Rodrigues)."""
    c, s = math.cos(angle), math.sin(angle)
    return v * c + np.cross(k, v) * s + k * np.sum(k * v, axis=1, keepdims=True) * (1.0 - c)


def tree(size: int | None = None) -> Scene:
    """SPD-style "tree": a binary tree of ``size`` branch levels (default 12)
    on a ground square.  Every branch is a cone (2^size - 1 of them; 12:
    4,095) narrowing by TREE_TAPER to a joint sphere of the same radius; the
    tips' spheres are green leaves, the rest bark.  Each branch forks into two
    turned by TREE_ANGLES about an axis normal to it, the axis turning by
    TREE_TWIST a level, so the crown fills 3D.  12 levels: 8,191 sources, the
    SPD tree's count.  Not the SPD file's exact tree."""
    levels = check_size("tree", size)
    base = np.zeros((1, 3))
    d = np.array([[0.0, 0.0, 1.0]])
    axis = np.array([[1.0, 0.0, 0.0]])
    length = np.array([1.0])
    radius = 0.09
    cones, joints = [], []
    for level in range(levels):
        top = base + length[:, None] * d
        r_top = radius * TREE_TAPER
        cones.append(np.column_stack([base, np.full(len(base), radius), top, np.full(len(base), r_top)]))
        joints.append(np.column_stack([top, np.full(len(top), r_top)]))
        if level == levels - 1:
            break
        kids = [_rotate(d, axis, math.radians(a)) for a in TREE_ANGLES]
        d = _unit(np.stack(kids, axis=1).reshape(-1, 3))[0]
        axis = _unit(_rotate(np.repeat(axis, 2, axis=0), d, math.radians(TREE_TWIST)))[0]
        base = np.repeat(top, 2, axis=0)
        length = (length[:, None] * np.array(TREE_LENGTH)[None]).reshape(-1)
        radius = r_top
    parts = _Parts()
    ground = parts.material(0.4, 0.6, 0.3, 0.8, 0.0, 1.0, 0.0, 1.0)
    bark = parts.material(0.55, 0.4, 0.25, 0.8, 0.1, 10.0, 0.0, 1.0)
    leaf = parts.material(0.2, 0.7, 0.2, 0.7, 0.2, 20.0, 0.0, 1.0)
    half = 4.0
    parts.quads([[[-half, -half, 0.0], [half, -half, 0.0], [half, half, 0.0], [-half, half, 0.0]]], ground)
    # leaves (the last level's joints) enlarged a little so the crown reads
    leaves = joints[-1].copy()
    leaves[:, 3] = max(leaves[0, 3] * 2.5, 0.02)
    if len(joints) > 1:
        parts.add_spheres(np.concatenate(joints[:-1]), bark)
    parts.add_spheres(leaves, leaf)
    parts.add_cones(np.concatenate(cones), bark)
    return parts.build(
        name=f"tree-{levels}",
        camera=Camera(eye=(4.2, -5.6, 2.6), at=(0.0, 0.0, 1.6), up=(0.0, 0.0, 1.0), angle=45.0, hither=0.01),
        lights=[(5.0, -4.0, 8.0), (-4.0, -3.0, 6.0)],
    )


#: Rings: segments per ring, ring radius and tube radius relative to the
#: pentagons' spacing, and the tilt of a ring's plane (alternating sign).
RING_SEGMENTS = 12
RING_RADIUS = 0.62
RING_TUBE = 0.06
RING_TILT = 55.0


def rings(size: int | None = None) -> Scene:
    """SPD-style "rings": one ring at the centre and 5 j rings evenly spaced
    along the j-th concentric pentagon (circumradius j), j = 1..``size``
    (default 11: 331 rings), over a floor square.  A ring is RING_SEGMENTS
    cylinders (cones of equal radii) between points of a circle of radius
    RING_RADIUS, with a sphere at every joint; its plane stands tilted by
    +-RING_TILT about the radial direction, alternating, so neighbours cross.
    Not the SPD file's exact pattern."""
    layers = check_size("rings", size)
    centres = [np.zeros((1, 2))]
    for j in range(1, layers + 1):
        corner = j * np.stack([np.cos(np.arange(6) * 0.4 * math.pi + 0.5 * math.pi),
                               np.sin(np.arange(6) * 0.4 * math.pi + 0.5 * math.pi)], axis=1)
        f = np.arange(j) / j  # j rings per edge, 5 j per pentagon
        centres.append((corner[:5, None] * (1.0 - f)[None, :, None] + corner[1:, None] * f[None, :, None]).reshape(-1, 2))
    c2 = np.concatenate(centres)
    m = len(c2)
    z = RING_RADIUS + 0.2
    c = np.column_stack([c2, np.full(m, z)])
    radial = np.column_stack([c2, np.zeros(m)])
    radial, norm = _unit(radial)
    radial[norm == 0] = (1.0, 0.0, 0.0)  # the centre ring
    up = np.tile([0.0, 0.0, 1.0], (m, 1))
    sign = np.where(np.arange(m) % 2 == 0, 1.0, -1.0)
    tilt = math.radians(RING_TILT)
    # the ring's plane holds e1 (tangential) and e2 (vertical, tilted about the radial direction)
    tangent = np.cross(up, radial)
    e1 = radial
    e2 = up * math.cos(tilt) + sign[:, None] * tangent * math.sin(tilt)
    theta = 2.0 * math.pi * np.arange(RING_SEGMENTS) / RING_SEGMENTS
    pts = c[:, None] + RING_RADIUS * (np.cos(theta)[None, :, None] * e1[:, None] + np.sin(theta)[None, :, None] * e2[:, None])
    nxt = np.roll(pts, -1, axis=1)
    r = np.full((m, RING_SEGMENTS, 1), RING_TUBE)
    parts = _Parts()
    floor = parts.material(0.7, 0.7, 0.7, 0.8, 0.0, 1.0, 0.0, 1.0)
    colours = [parts.material(*rgb, 0.6, 0.4, 25.0, 0.0, 1.0) for rgb in ((0.9, 0.3, 0.2), (0.2, 0.5, 0.9), (0.9, 0.8, 0.2))]
    half = layers + 1.5
    parts.quads([[[-half, -half, 0.0], [half, -half, 0.0], [half, half, 0.0], [-half, half, 0.0]]], floor)
    for k, mat in enumerate(colours):  # (the scene lists every sphere before every cone)
        sel = np.arange(m) % 3 == k
        if np.any(sel):
            parts.add_spheres(np.concatenate([pts[sel], r[sel]], axis=2).reshape(-1, 4), mat)
            parts.add_cones(np.concatenate([pts[sel], r[sel], nxt[sel], r[sel]], axis=2).reshape(-1, 8), mat)
    extent = layers + 1.0
    return parts.build(
        name=f"rings-{layers}",
        camera=Camera(eye=(0.35 * extent, -1.9 * extent, 1.5 * extent), at=(0.0, 0.0, 0.5), up=(0.0, 0.0, 1.0),
                      angle=45.0, hither=0.01),
        lights=[(extent, -2.0 * extent, 3.0 * extent), (-2.0 * extent, -extent, 2.0 * extent)],
    )


#: name -> generator(size=None) -> Scene.
GENERATORS: dict[str, Callable[..., Scene]] = {
    "sphereflake": sphereflake,
    "teapot": teapot,
    "tetra": tetra,
    "stadium": stadium,
    "space": space,
    "patch": patch,
    "gears": gears,
    "mount": mount,
    "tree": tree,
    "rings": rings,
}


def generate(name: str, size: int | None = None) -> Scene:
    """Generate the scene ``name`` (a key of GENERATORS) at ``size`` (None: its
    default).  Raises AdagridError for an unknown name or a bad size."""
    try:
        generator = GENERATORS[name]
    except (KeyError, TypeError):
        raise AdagridError(
            f"unknown scene generator {name!r}; choose one of: {', '.join(sorted(GENERATORS))}"
        ) from None
    return generator(size)
