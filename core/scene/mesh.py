"""Triangle meshes: OBJ, PLY, STL, OFF, glTF/GLB.

PLY, STL, OFF and glTF go through trimesh (``process=False``, so vertices and
faces stay as the file has them).  OBJ is read here: trimesh's OBJ loader
reorders faces by material and, when asked to keep their order, drops the
``vn`` normals, so neither the ``g``/``o`` groups nor smooth shading could be
assigned reliably.  The OBJ subset read is ``v``, ``vn``, ``f`` (``v``,
``v/vt``, ``v//vn``, ``v/vt/vn``, negative indices), ``g`` and ``o``; other
statements (materials, texture coordinates, smoothing groups, lines) are
ignored.  OBJ faces with more than 3 vertices are ear-clipped like NFF polygons.

Every face is a source primitive: SOURCE_TRIANGLE, SOURCE_POLYGON, or
SOURCE_PATCH when it has vertex normals (as NFF ``pp``, so an exported mesh
reads back as the same scene).  Meshes carry no camera or lights: the reader
adds a camera that sees the whole bounding box and one white light.
"""

from __future__ import annotations

import io
import math
import os
import warnings
from array import array
from pathlib import Path

import numpy as np

from core.errors import LimitError, SceneError
from core.scene.model import SOURCE_PATCH, SOURCE_POLYGON, SOURCE_TRIANGLE, Camera, Scene
from core.scene.nff import ReadLimits, _byte_lines, _check_size
from core.scene.triangulate import triangle_is_degenerate, triangulate_many

#: Formats read through trimesh (file_type names trimesh understands).
TRIMESH_FORMATS = ("ply", "stl", "off", "glb", "gltf")
MESH_FORMATS = ("obj",) + TRIMESH_FORMATS

#: Direction from the mesh towards the default camera (front, right, above for
#: the Y-up convention of OBJ and glTF), and the default view angle.
VIEW_DIRECTION = (0.55, 0.45, 1.0)
VIEW_ANGLE = 45.0


def default_camera(bounds: np.ndarray, width: int = 512, height: int = 512) -> Camera:
    """A camera that sees the whole box ``bounds`` float64 (6,) (lo xyz, hi xyz):
    the bounding sphere fits the view angle, looking from VIEW_DIRECTION."""
    lo, hi = np.asarray(bounds[:3], float), np.asarray(bounds[3:], float)
    centre = (lo + hi) / 2.0
    radius = max(float(np.linalg.norm(hi - lo)) / 2.0, 1e-9)
    d = np.asarray(VIEW_DIRECTION) / np.linalg.norm(VIEW_DIRECTION)
    dist = 1.05 * radius / math.sin(math.radians(VIEW_ANGLE / 2.0))
    eye = centre + d * dist
    return Camera(
        eye=tuple(float(x) for x in eye), at=tuple(float(x) for x in centre), up=(0.0, 1.0, 0.0),
        angle=VIEW_ANGLE, hither=dist * 1e-3, width=width, height=height,
    )


def default_light(camera: Camera) -> np.ndarray:
    """float64 (1, 6): one white light above and behind the camera's shoulder."""
    eye, at = np.asarray(camera.eye), np.asarray(camera.at)
    dist = np.linalg.norm(eye - at)
    pos = eye + np.array([-0.3, 0.6, 0.2]) * dist
    return np.array([[*pos, 1.0, 1.0, 1.0]])


def read_mesh(path_or_bytes, *, format: str | None = None, name: str | None = None,
              limits: ReadLimits = ReadLimits(), filename: str | None = None) -> Scene:
    """Read a mesh file into a Scene.

    ``path_or_bytes``: a path, or the file's ``bytes`` (then ``filename``
    labels errors and gives the format when ``format`` is None).  ``format``:
    one of MESH_FORMATS.  Raises SceneError naming the file for corrupt or
    empty meshes, LimitError past ``limits``.
    """
    if isinstance(path_or_bytes, (bytes, bytearray, memoryview)):
        data = bytes(path_or_bytes)
        label = filename or "<bytes>"
        _check_size(len(data), label, limits)
    else:
        path = Path(os.fspath(path_or_bytes))
        label = str(path)
        if not path.is_file():
            raise SceneError("no such file" if not path.exists() else "not a file", path=label)
        _check_size(path.stat().st_size, label, limits)
        data = None
    fmt = (format or Path(label).suffix.lstrip(".")).lower()
    if fmt not in MESH_FORMATS:
        raise SceneError(f"unknown mesh format {fmt!r}; choose one of {', '.join(MESH_FORMATS)}", path=label)
    if name is None:
        name = Path(label).stem if label != "<bytes>" else ""

    if fmt == "obj":
        raw = data if data is not None else Path(label).read_bytes()
        parts = _read_obj(raw, label, limits)
    else:
        parts = _read_trimesh(data if data is not None else label, fmt, label, limits)
    return _assemble(*parts, label=label, name=name)


def _assemble(verts, normals, offsets, smooth, groups, node_names, *, label, name) -> Scene:
    """Faces (polygons back to back, as triangulate_many takes them) -> Scene."""
    idx = triangulate_many(verts, offsets)
    per_face = np.diff(offsets) - 2
    k = np.diff(offsets)
    tri = verts[idx]
    smooth_t = np.repeat(smooth, per_face)
    tri_n = np.where(smooth_t[:, None, None], normals[idx], 0.0)
    src = np.repeat(np.arange(len(k)), per_face)
    node = np.repeat(groups, per_face)
    kind = np.where(smooth, SOURCE_PATCH, np.where(k == 3, SOURCE_TRIANGLE, SOURCE_POLYGON))

    bad = triangle_is_degenerate(tri)
    dropped = int(bad.sum())
    if dropped:
        keep = ~bad
        tri, tri_n, smooth_t, src, node = tri[keep], tri_n[keep], smooth_t[keep], src[keep], node[keep]
        used = np.zeros(len(kind), bool)
        used[src] = True
        src = (np.cumsum(used) - 1)[src]
        kind = kind[used]
        warnings.warn(f"{label}: dropped {dropped} degenerate (zero-area) triangle(s)", stacklevel=3)
    if len(tri) == 0:
        raise SceneError("the mesh has no faces of nonzero area", path=label)
    lo, hi = tri.reshape(-1, 3).min(axis=0), tri.reshape(-1, 3).max(axis=0)
    camera = default_camera(np.concatenate([lo, hi]))
    return Scene.from_arrays(
        tri_vertices=tri, tri_normals=tri_n, tri_smooth=smooth_t, prim_source=src, source_kind=kind,
        prim_material=np.zeros(len(tri), np.int32), lights=default_light(camera), camera=camera,
        node_names=tuple(node_names), prim_node=node if node_names else None, name=name,
        dropped_degenerate=dropped,
    )


def _read_trimesh(source, fmt: str, label: str, limits: ReadLimits):
    """PLY, STL, OFF, glTF through trimesh.  A file that trimesh returns as a
    scene (glTF always) is walked node by node, each node's transform applied
    here: trimesh's own flattening forgets the file's vertex normals.  Named
    scene nodes become Scene nodes."""
    import trimesh  # imported here: loading it costs ~0.3 s, and NFF users never need it

    try:
        file_obj = io.BytesIO(source) if isinstance(source, bytes) else source
        loaded = trimesh.load(file_obj, file_type=fmt, process=False)
    except UnicodeDecodeError as err:
        raise SceneError(f"cannot read it as {fmt.upper()}: its text is not UTF-8 (byte {err.object[err.start]:#04x} "
                         f"at offset {err.start}); save it as UTF-8 or ASCII",
                         path=label) from None
    except ImportError as err:  # trimesh imports some readers' helpers lazily (charset_normalizer, for non-UTF-8 text)
        raise SceneError(f"cannot read it as {fmt.upper()}: this installation lacks the module {err.name!r} that "
                         "trimesh needs for it; install adagrid with its dependencies (pip install adagrid), "
                         "or save the file as UTF-8 or ASCII", path=label) from None
    except Exception as err:  # trimesh raises many kinds on corrupt input
        raise SceneError(f"cannot read it as {fmt.upper()}: {type(err).__name__}: {err}".replace("\n", " "),
                         path=label) from None
    if isinstance(loaded, trimesh.Scene):
        pieces = []
        for node in loaded.graph.nodes_geometry:
            transform, geom_name = loaded.graph[node]
            geom = loaded.geometry.get(geom_name)
            if isinstance(geom, trimesh.Trimesh):
                pieces.append((str(node), geom, np.asarray(transform, dtype=np.float64)))
    elif isinstance(loaded, trimesh.Trimesh):
        pieces = [("", loaded, np.eye(4))]
    else:
        pieces = []

    flat_v, flat_n, smooth, groups, node_names = [], [], [], [], []
    total = 0
    for node, geom, transform in pieces:
        faces = np.asarray(geom.faces, dtype=np.int64).reshape(-1, 3)
        verts = np.asarray(geom.vertices, dtype=np.float64).reshape(-1, 3)
        if len(faces) == 0:
            continue
        total += len(faces)
        if total > limits.max_prims:
            raise LimitError(f"{label}: more than max_prims={limits.max_prims:,} triangles; "
                             "raise ReadLimits(max_prims=...) to read it", limit="max_prims")
        if faces.min() < 0 or faces.max() >= len(verts):
            raise SceneError("a face indexes past the vertex list", path=label)
        # Normals only when the file had them: asking trimesh computes them otherwise.
        has_normals = "vertex_normals" in geom._cache
        normals = np.asarray(geom.vertex_normals, dtype=np.float64) if has_normals else None
        if normals is None or normals.shape != verts.shape:
            has_normals, normals = False, np.zeros_like(verts)
        if not np.array_equal(transform, np.eye(4)):
            verts = verts @ transform[:3, :3].T + transform[:3, 3]
            if has_normals:
                normals = normals @ np.linalg.inv(transform[:3, :3])  # inverse transpose, row vectors
                normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
        flat_v.append(verts[faces].reshape(-1, 3))
        flat_n.append(normals[faces].reshape(-1, 3))
        smooth.append(np.full(len(faces), has_normals))
        g = -1
        if node and len(pieces) > 1:
            g = len(node_names)
            node_names.append(node)
        groups.append(np.full(len(faces), g, np.int32))
    if total == 0:
        raise SceneError(f"the {fmt.upper()} file holds no triangles", path=label)
    verts = np.concatenate(flat_v)
    if not np.all(np.isfinite(verts)):
        raise SceneError("vertex coordinates hold NaN or Inf", path=label)
    normals = np.concatenate(flat_n)
    normals[~np.isfinite(normals)] = 0.0
    offsets = np.arange(0, len(verts) + 1, 3, dtype=np.int64)
    return verts, normals, offsets, np.concatenate(smooth), np.concatenate(groups), tuple(node_names)


def _read_obj(data: bytes, label: str, limits: ReadLimits):
    """The OBJ subset of the module docstring -> faces back to back."""
    v = array("d")
    vn = array("d")
    fv = array("d")  # face vertex positions, back to back
    fn = array("d")
    offsets = array("q", [0])
    smooth = array("b")
    groups = array("i")
    node_names: list[str] = []
    node_of: dict[str, int] = {}
    node = -1
    n_prims = 0

    def err(line, message, entity="f (face)"):
        return SceneError(message, path=label, line=line, entity=entity)

    for lineno, raw in enumerate(_byte_lines(data), 1):
        if b"#" in raw:
            raw = raw[: raw.index(b"#")]
        toks = raw.split()
        if not toks:
            continue
        kw = toks[0]
        if kw == b"v" or kw == b"vn":
            ent = "v (vertex)" if kw == b"v" else "vn (normal)"
            if len(toks) < 4:
                raise err(lineno, f"missing numbers: expected x y z, found {len(toks) - 1}", ent)
            try:
                x, y, z = float(toks[1]), float(toks[2]), float(toks[3])
            except ValueError:
                raise err(lineno, "x y z must be numbers", ent) from None
            if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
                raise err(lineno, "coordinates hold NaN or Inf", ent)
            (v if kw == b"v" else vn).extend((x, y, z))
        elif kw == b"f":
            k = len(toks) - 1
            if k < 3:
                raise err(lineno, f"a face needs at least 3 vertices, this one has {k}")
            limits.check_polygon(k, f"{label}:{lineno}")
            n_prims += k - 2
            if n_prims > limits.max_prims:
                raise LimitError(f"{label}:{lineno}: more than max_prims={limits.max_prims:,} triangles; "
                                 "raise ReadLimits(max_prims=...) to read it", limit="max_prims")
            nv, nn = len(v) // 3, len(vn) // 3
            with_normals = True
            pos, nor = [], []
            for t in toks[1:]:
                parts = t.split(b"/")
                try:
                    i = int(parts[0])
                    j = int(parts[2]) if len(parts) >= 3 and parts[2] else None
                except ValueError:
                    raise err(lineno, f"{t.decode(errors='replace')!r} is not a vertex reference v, v/vt, v//vn or v/vt/vn") from None
                i = i - 1 if i > 0 else nv + i
                if not 0 <= i < nv:
                    raise err(lineno, f"vertex {t.decode(errors='replace')!r} refers past the {nv} vertices defined so far")
                pos.append(i)
                if j is None:
                    with_normals = False
                else:
                    j = j - 1 if j > 0 else nn + j
                    if not 0 <= j < nn:
                        raise err(lineno, f"normal in {t.decode(errors='replace')!r} refers past the {nn} normals defined so far")
                    nor.append(j)
            for i in pos:
                fv.extend(v[3 * i:3 * i + 3])
            if with_normals:
                for j in nor:
                    fn.extend(vn[3 * j:3 * j + 3])
            else:
                fn.frombytes(bytes(24 * k))
            offsets.append(len(fv) // 3)
            smooth.append(with_normals)
            groups.append(node)
        elif kw == b"g" or kw == b"o":
            label_ = b" ".join(toks[1:]).decode("utf-8", "replace")
            if not label_:
                node = -1
            else:
                node = node_of.get(label_, -1)
                if node < 0:
                    node = node_of[label_] = len(node_names)
                    node_names.append(label_)
    if len(smooth) == 0:
        raise SceneError("the OBJ file holds no faces ('f' lines)", path=label)
    verts = np.frombuffer(fv, dtype=np.float64).reshape(-1, 3)
    normals = np.frombuffer(fn, dtype=np.float64).reshape(-1, 3)
    return (verts, normals, np.frombuffer(offsets, dtype=np.int64),
            np.frombuffer(smooth, dtype=np.int8).astype(bool), np.frombuffer(groups, dtype=np.int32),
            tuple(node_names))
