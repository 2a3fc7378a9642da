"""Scene assembly shared by every generator: :class:`_Parts` collects
triangles, spheres and cones and numbers their sources in global primitive
order, as an NFF reader would.
"""

from __future__ import annotations

import numpy as np

from core.scene.model import SOURCE_CONE, SOURCE_POLYGON, SOURCE_SPHERE, Camera, Scene
from core.scene.triangulate import triangulate_many


#: Background colour of every SPD database.
SPD_BACKGROUND = (0.078, 0.361, 0.753)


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
