"""The scene model: flat structure-of-arrays, ready for numba.

Primitives are numbered globally in one order that every accel, kernel and
statistic uses:

    [0, nt)              triangles
    [nt, nt + ns)        spheres
    [nt + ns, n)         open cones / cylinders

Every primitive has a material index and a *source* index: the primitive of the
input file it came from (a polygon with k vertices becomes k - 2 triangles that
share one source index).  Source primitives are numbered in file order.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field, replace

import numpy as np

from core.errors import AdagridError

# Kinds of source primitives, as stored in Scene.source_kind.
SOURCE_TRIANGLE = 0  #: a 3-vertex polygon (NFF ``p`` with 3 vertices, a mesh face)
SOURCE_POLYGON = 1  #: a planar polygon with more than 3 vertices, triangulated
SOURCE_PATCH = 2  #: a polygonal patch with vertex normals (NFF ``pp``)
SOURCE_SPHERE = 3
SOURCE_CONE = 4
SOURCE_KIND_NAMES = ("triangle", "polygon", "patch", "sphere", "cone")

#: Largest magnitude of any coordinate, radius or light position a scene may
#: hold.  The tracer multiplies up to four coordinates together (a triangle's
#: normal is a cross product of edges, normalised through its squared length),
#: so past ~1e77 float64 overflows; renders measured right up to 1e75 and
#: shaded wrongly at 1e80.  1e60 keeps a margin of 10^60 below the overflow.
MAX_COORD = 1e60

# Columns of Scene.materials.
MAT_R, MAT_G, MAT_B, MAT_KD, MAT_KS, MAT_SHINE, MAT_T, MAT_IOR = range(8)


@dataclass(frozen=True)
class Camera:
    """A pinhole camera as NFF's ``v`` entity gives it.

    ``angle`` is the full field of view in degrees, measured from the centre of
    the first to the centre of the last pixel column (or row, for the narrower
    side).  ``up`` need not be perpendicular to the view direction.
    """

    eye: tuple[float, float, float] = (0.0, 0.0, 1.0)
    at: tuple[float, float, float] = (0.0, 0.0, 0.0)
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    angle: float = 45.0
    hither: float = 1e-3
    width: int = 512
    height: int = 512

    def with_size(self, width: int, height: int) -> "Camera":
        return replace(self, width=int(width), height=int(height))


#: Array elements hashed at once by Scene.content_hash (1 MiB of float64).
_HASH_BLOCK = 1 << 17


def _f64(a, shape_tail: tuple[int, ...]) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(a, dtype=np.float64).reshape((-1,) + shape_tail))


def _i(a, dtype) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(a, dtype=dtype).reshape(-1))


@dataclass(frozen=True, eq=False)
class Scene:
    """Geometry, materials, lights and an optional camera and modeler hierarchy.

    Arrays (n* = count of that kind; every array is C-contiguous):

    - ``tri_vertices``  float64 (nt, 3, 3): vertex k of triangle i is ``[i, k]``.
    - ``tri_normals``   float64 (nt, 3, 3): per-vertex shading normals, used
      where ``tri_smooth[i]`` is true (zeros elsewhere).
    - ``tri_smooth``    bool (nt,)
    - ``spheres``       float64 (ns, 4): centre x, y, z and radius (> 0).
    - ``sphere_inside`` bool (ns,): NFF negative radius, only the inside is visible.
    - ``cones``         float64 (nc, 8): base x, y, z, base radius, apex x, y, z,
      apex radius (radii >= 0, not both 0; open, no end caps).
    - ``cone_inside``   bool (nc,): NFF negative radii.
    - ``prim_material`` int32 (n,): row of ``materials`` for every primitive.
    - ``prim_source``   int64 (n,): source primitive of every primitive.
    - ``source_kind``   int8 (n_source,): ``SOURCE_*`` kind of each source primitive.
    - ``materials``     float64 (nm, 8): r, g, b, Kd, Ks, shine, T, index of refraction.
    - ``lights``        float64 (nl, 6): position x, y, z and colour r, g, b.
    - ``background``    float64 (3,)
    - ``node_names`` / ``prim_node`` int32 (n,): the modeler hierarchy, a flat
      list of named groups (OBJ ``g``/``o``); -1 where a primitive has no group.
      NFF scenes have no nodes.
    """

    tri_vertices: np.ndarray
    tri_normals: np.ndarray
    tri_smooth: np.ndarray
    spheres: np.ndarray
    sphere_inside: np.ndarray
    cones: np.ndarray
    cone_inside: np.ndarray
    prim_material: np.ndarray
    prim_source: np.ndarray
    source_kind: np.ndarray
    materials: np.ndarray
    lights: np.ndarray
    background: np.ndarray
    camera: Camera | None = None
    node_names: tuple[str, ...] = ()
    prim_node: np.ndarray | None = None
    name: str = ""
    dropped_degenerate: int = 0  #: zero-area triangles dropped while reading
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    # -- construction -------------------------------------------------------
    @classmethod
    def from_arrays(
        cls,
        *,
        tri_vertices=None,
        tri_normals=None,
        tri_smooth=None,
        spheres=None,
        sphere_inside=None,
        cones=None,
        cone_inside=None,
        prim_material=None,
        prim_source=None,
        source_kind=None,
        materials=None,
        lights=None,
        background=(0.0, 0.0, 0.0),
        camera: Camera | None = None,
        node_names: tuple[str, ...] = (),
        prim_node=None,
        name: str = "",
        dropped_degenerate: int = 0,
    ) -> "Scene":
        """Build a scene, filling defaults: one grey material, every primitive its
        own source (kinds triangle/sphere/cone), no lights."""
        tv = _f64(tri_vertices if tri_vertices is not None else np.zeros((0, 3, 3)), (3, 3))
        nt = len(tv)
        tn = _f64(tri_normals if tri_normals is not None else np.zeros((nt, 3, 3)), (3, 3))
        ts = _i(tri_smooth if tri_smooth is not None else np.zeros(nt, bool), np.bool_)
        sp = _f64(spheres if spheres is not None else np.zeros((0, 4)), (4,))
        ns = len(sp)
        si = _i(sphere_inside if sphere_inside is not None else np.zeros(ns, bool), np.bool_)
        co = _f64(cones if cones is not None else np.zeros((0, 8)), (8,))
        nc = len(co)
        ci = _i(cone_inside if cone_inside is not None else np.zeros(nc, bool), np.bool_)
        n = nt + ns + nc
        pm = _i(prim_material if prim_material is not None else np.zeros(n), np.int32)
        if prim_source is None:
            prim_source = np.arange(n)
            source_kind = np.concatenate(
                [
                    np.full(nt, SOURCE_TRIANGLE),
                    np.full(ns, SOURCE_SPHERE),
                    np.full(nc, SOURCE_CONE),
                ]
            )
        ps = _i(prim_source, np.int64)
        sk = _i(source_kind if source_kind is not None else np.zeros(0), np.int8)
        if materials is None:
            materials = [[1.0, 1.0, 1.0, 0.8, 0.0, 1.0, 0.0, 1.0]]
        mats = _f64(materials, (8,))
        lts = _f64(lights if lights is not None else np.zeros((0, 6)), (6,))
        bg = np.ascontiguousarray(np.asarray(background, dtype=np.float64).reshape(3))
        pn = None if prim_node is None else _i(prim_node, np.int32)
        scene = cls(
            tv, tn, ts, sp, si, co, ci, pm, ps, sk, mats, lts, bg,
            camera, tuple(node_names), pn, name, int(dropped_degenerate),
        )
        scene.validate()
        return scene

    def validate(self) -> None:
        """Check the array invariants above; raise ValueError naming the first broken one."""
        nt, ns, nc = self.n_triangles, self.n_spheres, self.n_cones
        n = nt + ns + nc
        checks = [
            (self.tri_normals.shape == (nt, 3, 3), "tri_normals must be (nt, 3, 3)"),
            (self.tri_smooth.shape == (nt,), "tri_smooth must be (nt,)"),
            (self.sphere_inside.shape == (ns,), "sphere_inside must be (ns,)"),
            (self.cone_inside.shape == (nc,), "cone_inside must be (nc,)"),
            (self.prim_material.shape == (n,), "prim_material must have one entry per primitive"),
            (self.prim_source.shape == (n,), "prim_source must have one entry per primitive"),
            (len(self.materials) >= 1 or n == 0, "a scene with primitives needs a material"),
            (n == 0 or (self.prim_material.min() >= 0 and self.prim_material.max() < len(self.materials)),
             "prim_material indexes past the material table"),
            (n == 0 or (self.prim_source.min() >= 0 and self.prim_source.max() < len(self.source_kind)),
             "prim_source indexes past source_kind"),
            (ns == 0 or bool(np.all(self.spheres[:, 3] > 0)), "sphere radii must be > 0"),
            (self.prim_node is None or self.prim_node.shape == (n,), "prim_node must have one entry per primitive"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(f"invalid scene: {message}")
        for name in ("tri_vertices", "tri_normals", "spheres", "cones", "materials", "lights", "background"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"invalid scene: {name} holds NaN or Inf")
        for name in ("tri_vertices", "spheres", "cones", "lights"):
            a = getattr(self, name)
            if a.size and max(float(a.max()), -float(a.min())) > MAX_COORD:  # np.abs(a) was a copy
                raise AdagridError(f"invalid scene: {name} holds a number beyond +-{MAX_COORD:g}, where the "
                                   "tracer's products of coordinates overflow; scale the scene down")

    # -- sizes ---------------------------------------------------------------
    @property
    def n_triangles(self) -> int:
        return len(self.tri_vertices)

    @property
    def n_spheres(self) -> int:
        return len(self.spheres)

    @property
    def n_cones(self) -> int:
        return len(self.cones)

    @property
    def n_prims(self) -> int:
        return self.n_triangles + self.n_spheres + self.n_cones

    @property
    def n_source(self) -> int:
        return len(self.source_kind)

    def source_counts(self) -> dict[str, int]:
        """Source primitives by kind name."""
        counts = np.bincount(self.source_kind.astype(np.int64), minlength=len(SOURCE_KIND_NAMES))
        return {name: int(c) for name, c in zip(SOURCE_KIND_NAMES, counts)}

    # -- geometry ------------------------------------------------------------
    def prim_bounds(self) -> np.ndarray:
        """float64 (n, 6): lo x, y, z, hi x, y, z of every primitive, in global order.

        Cached on the scene (it is immutable)."""
        b = self._cache.get("prim_bounds")
        if b is None:
            parts = []
            if self.n_triangles:
                v = self.tri_vertices
                parts.append(np.concatenate([v.min(axis=1), v.max(axis=1)], axis=1))
            parts.append(self._curved_bounds())
            b = np.ascontiguousarray(np.concatenate(parts))
            b.setflags(write=False)
            self._cache["prim_bounds"] = b
        return b

    def _curved_bounds(self) -> np.ndarray:
        """float64 (ns + nc, 6): the spheres' and cones' rows of prim_bounds."""
        parts = [np.zeros((0, 6))]
        if self.n_spheres:
            c, r = self.spheres[:, :3], np.abs(self.spheres[:, 3:4])
            parts.append(np.concatenate([c - r, c + r], axis=1))
        if self.n_cones:
            parts.append(_cone_bounds(self.cones))
        return np.concatenate(parts)

    def bounds(self) -> np.ndarray:
        """float64 (6,): the scene's bounding box (zeros for an empty scene)."""
        b = self._cache.get("prim_bounds")
        if b is None:
            # The triangles' box from their vertices, without prim_bounds' (n, 6)
            # array, 2/3 the size of tri_vertices: an upload's summary needs only the box.
            b = self._curved_bounds()
            if self.n_triangles:
                v = self.tri_vertices.reshape(-1, 3)
                b = np.concatenate([b, np.concatenate([v.min(axis=0), v.max(axis=0)])[None]])
        if len(b) == 0:
            return np.zeros(6)
        return np.concatenate([b[:, :3].min(axis=0), b[:, 3:].max(axis=0)])

    # -- identity ------------------------------------------------------------
    def content_hash(self) -> str:
        """Canonical SHA-256 (hex) of everything a render or an accel build
        reads but the camera: geometry, materials, lights, background and the
        modeler hierarchy (the adaptive build starts from its groups).

        Independent of the file's formatting, its name, the group names and
        the camera; the accel cache is keyed by it.  A scene without
        groups hashes as it did before groups were part of the hash."""
        h = self._cache.get("hash")
        if h is None:
            sha = hashlib.sha256(b"adagrid-scene-v1")
            fields = [
                ("tri_vertices", self.tri_vertices), ("tri_normals", self.tri_normals),
                ("tri_smooth", self.tri_smooth), ("spheres", self.spheres),
                ("sphere_inside", self.sphere_inside), ("cones", self.cones),
                ("cone_inside", self.cone_inside), ("prim_material", self.prim_material),
                ("prim_source", self.prim_source), ("source_kind", self.source_kind),
                ("materials", self.materials), ("lights", self.lights), ("background", self.background),
            ]
            groups = self._canonical_groups()
            if groups is not None:
                fields.append(("prim_node", groups))
            for name, a in fields:
                a = np.ascontiguousarray(a)
                a = a.astype(a.dtype.newbyteorder("<"), copy=False)
                sha.update(name.encode() + str(a.shape).encode() + a.dtype.str.encode())
                flat = a.reshape(-1)
                for start in range(0, len(flat), _HASH_BLOCK):  # blocks: a whole copy of a large array was 2x it
                    block = flat[start:start + _HASH_BLOCK]
                    if a.dtype.kind == "f":
                        block = block + 0.0  # -0.0 and 0.0 are the same scene
                    sha.update(block.tobytes())
            h = sha.hexdigest()
            self._cache["hash"] = h
        return h

    def _canonical_groups(self) -> np.ndarray | None:
        """int64 (n,): the modeler groups renumbered by first use (-1: none),
        or None when no primitive is in a group (the build then ignores the
        hierarchy, and so does the hash)."""
        if self.prim_node is None or len(self.node_names) == 0:
            return None
        node = np.asarray(self.prim_node, dtype=np.int64)
        if not (node >= 0).any():
            return None
        used, first = np.unique(node[node >= 0], return_index=True)
        rank = np.empty(len(used), np.int64)
        rank[np.argsort(first, kind="stable")] = np.arange(len(used))
        out = np.full(len(node), -1, np.int64)
        out[node >= 0] = rank[np.searchsorted(used, node[node >= 0])]
        return out

    def with_camera(self, camera: Camera | None) -> "Scene":
        return replace(self, camera=camera, _cache={})


def _cone_bounds(cones: np.ndarray) -> np.ndarray:
    """Tight-enough boxes of open cones: each end disc bounded per axis by
    r * sqrt(1 - a_k^2) around its centre, a the unit axis."""
    base, rb = cones[:, 0:3], np.abs(cones[:, 3:4])
    apex, ra = cones[:, 4:7], np.abs(cones[:, 7:8])
    axis = apex - base
    length = np.linalg.norm(axis, axis=1, keepdims=True)
    a = axis / np.where(length > 0, length, 1.0)
    ext = np.sqrt(np.clip(1.0 - a * a, 0.0, 1.0))
    lo = np.minimum(base - rb * ext, apex - ra * ext)
    hi = np.maximum(base + rb * ext, apex + ra * ext)
    return np.concatenate([lo, hi], axis=1)
