"""Eric Haines' Neutral File Format: reader and writer.

Entities (one keyword line each, some followed by data lines)::

    v                         viewpoint block: the lines from, at, up, angle,
    from x y z                hither, resolution follow (any order; hither
    at x y z                  optional)
    up x y z
    angle degrees
    hither distance
    resolution width height
    b r g b                   background colour
    l x y z [r g b]           point light, white unless coloured
    f r g b Kd Ks Shine T ior material of what follows
    c                         cone / cylinder, then two lines:
    bx by bz base_radius        base centre and radius
    ax ay az apex_radius        apex centre and radius (negative radii: inside visible)
    c bx by bz br ax ay az ar   the same on one line, as the SPD programs write it
                                (the base alone on the c line, apex next, reads too)
    s x y z radius            sphere (negative radius: inside visible)
    p k                       polygon, then k lines "x y z"
    pp k                      polygonal patch, then k lines "x y z nx ny nz"
    # ...                     comment (also after the numbers of a line)

Materials enter the scene's table when a primitive first uses them, and equal
materials share a row, so formatting choices (repeating ``f`` lines, unused
ones) do not change the scene or its hash.  The writer emits that canonical
form, so read -> write -> read keeps ``content_hash``.
"""

from __future__ import annotations

import io
import math
import os
import sys
import warnings
from array import array
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.errors import AdagridError, LimitError, SceneError
from core.scene.model import (
    MAX_COORD, SOURCE_CONE, SOURCE_PATCH, SOURCE_POLYGON, SOURCE_SPHERE, SOURCE_TRIANGLE, Camera, Scene,
)
from core.scene.triangulate import triangle_is_degenerate, triangulate_many


@dataclass(frozen=True)
class ReadLimits:
    """Input limits, enforced while reading so a huge file fails fast."""

    max_prims: int = 20_000_000  #: primitives after triangulation (triangles + spheres + cones)
    max_bytes: int = 2 << 30  #: size of the file (or text) to read
    #: vertices of one polygon: ear clipping a non-convex k-gon takes time ~k^2
    #: (4,096: ~0.3 s; 20,000 took 6 s); the SPD's largest, a gear face, has 144
    max_polygon_vertices: int = 4096

    def check_polygon(self, k: int, where: str) -> None:
        """LimitError for a polygon of more than max_polygon_vertices vertices."""
        if k > self.max_polygon_vertices:
            raise LimitError(
                f"{where}: a polygon of {k:,} vertices is over max_polygon_vertices={self.max_polygon_vertices:,} "
                "(triangulating it takes time ~k^2); split it into smaller polygons or raise "
                "ReadLimits(max_polygon_vertices=...)",
                limit="max_polygon_vertices",
            )


#: Limits for reading again a scene whose upload already passed its limits (the
#: service's executor and workers): none, so a limit raised for uploads holds.
ACCEPTED = ReadLimits(max_prims=sys.maxsize, max_bytes=sys.maxsize, max_polygon_vertices=sys.maxsize)

#: Used for primitives before the first ``f`` line: the model's default grey.
DEFAULT_MATERIAL = (1.0, 1.0, 1.0, 0.8, 0.0, 1.0, 0.0, 1.0)

_ENTITY = {
    "v": "v (viewpoint)", "b": "b (background)", "l": "l (light)", "f": "f (material)",
    "c": "c (cone)", "s": "s (sphere)", "p": "p (polygon)", "pp": "pp (patch)",
}
_VIEW_KEYS = ("from", "at", "up", "angle", "hither", "resolution")
_VIEW_COUNT = {"from": 3, "at": 3, "up": 3, "angle": 1, "hither": 1, "resolution": 2}
_KEYWORDS = "v, from/at/up/angle/hither/resolution, b, l, f, c, s, p, pp and # comments"
# First bytes of a data line (numbers; n/i for nan/inf, which get their own error).
_NUMERIC_START = frozenset(b"+-.0123456789nNiI")


def _show(token: bytes) -> str:
    text = token.decode("utf-8", "replace")
    return repr(text if len(text) <= 24 else text[:21] + "...")


class _Reader:
    """One pass over the lines: entities go into growing typed buffers (flat
    float64 / int arrays), never into per-primitive Python objects."""

    def __init__(self, path: str, limits: ReadLimits):
        self.path = path
        self.limits = limits
        self.n_prims = 0
        # polygons and patches, all k: vertices back to back, split by offsets
        self.pv = array("d")
        # patch normals, row-aligned with pv from the first patch on (empty until
        # then: flat polygons need none, and zeros for them cost as much as pv)
        self.pn = array("d")
        self.poff = array("q", [0])
        self.p_smooth = array("b")
        self.p_src = array("q")
        self.p_mat = array("i")
        self.sph = array("d")
        self.sph_in = array("b")
        self.sph_src = array("q")
        self.sph_mat = array("i")
        self.cone = array("d")
        self.cone_in = array("b")
        self.cone_src = array("q")
        self.cone_mat = array("i")
        self.source_kind = array("b")
        self.lights = array("d")
        self.background = (0.0, 0.0, 0.0)
        self.materials: list[tuple[float, ...]] = []
        self.material_row: dict[tuple[float, ...], int] = {}
        self.current_material = DEFAULT_MATERIAL
        self.camera: Camera | None = None

    # -- helpers --------------------------------------------------------------
    def error(self, line: int, entity: str | None, message: str) -> SceneError:
        return SceneError(message, path=self.path, line=line, entity=entity)

    def floats(self, toks, lineno: int, entity: str, want, what: str = "") -> list[float]:
        """Parse the numeric tokens of one line; ``want`` is a count or a tuple of allowed counts."""
        try:
            vals = [float(t) for t in toks]
        except ValueError:
            for t in toks:
                try:
                    float(t)
                except ValueError:
                    raise self.error(lineno, entity, f"{_show(t)} is not a number{what}") from None
            raise
        counts = want if isinstance(want, tuple) else (want,)
        if len(vals) not in counts:
            expect = " or ".join(str(c) for c in counts)
            kind = "missing numbers" if len(vals) < min(counts) else "extra numbers"
            raise self.error(lineno, entity, f"{kind}{what}: expected {expect}, found {len(vals)}")
        # One C-level pass for the usual line: the sum is inf or nan when any
        # value is, and past MAX_COORD when any value might be.
        if not sum(map(abs, vals)) <= MAX_COORD:
            for x in vals:
                if not math.isfinite(x):
                    raise self.error(lineno, entity, f"{x!r} is not a finite number{what}")
                if abs(x) > MAX_COORD:
                    raise self.error(lineno, entity, f"{x!r} is beyond +-{MAX_COORD:g}{what}, where the tracer's "
                                                     "products of coordinates overflow; scale the scene down")
        return vals

    def material(self) -> int:
        row = self.material_row.get(self.current_material)
        if row is None:
            row = self.material_row[self.current_material] = len(self.materials)
            self.materials.append(self.current_material)
        return row

    def add_prims(self, count: int, lineno: int) -> None:
        self.n_prims += count
        if self.n_prims > self.limits.max_prims:
            raise LimitError(
                f"{self.path}:{lineno}: the scene has more than max_prims={self.limits.max_prims:,} "
                "primitives; raise ReadLimits(max_prims=...) to read it",
                limit="max_prims",
            )

    # -- the pass -----------------------------------------------------------------
    def run(self, lines) -> None:
        it = enumerate(lines, 1)
        view: dict[str, tuple[int, list]] | None = None  # open v block
        view_line = 0
        for lineno, raw in it:
            if b"#" in raw:
                raw = raw[: raw.index(b"#")]
            toks = raw.split()
            if not toks:
                continue
            kw = toks[0].decode("ascii", "replace")
            if view is not None:
                if kw in _VIEW_COUNT:
                    if kw in view:
                        raise self.error(lineno, "v (viewpoint)", f"second {kw!r} line in the v block of line {view_line}")
                    view[kw] = (lineno, toks[1:])
                    continue
                self.close_view(view, view_line)
                view = None
            if kw == "s":
                self.sphere(toks, lineno)
            elif kw == "p" or kw == "pp":
                self.polygon(toks, lineno, it, kw == "pp")
            elif kw == "f":
                self.set_material(toks, lineno)
            elif kw == "c":
                self.cone_entity(toks, lineno, it)
            elif kw == "l":
                vals = self.floats(toks[1:], lineno, _ENTITY["l"], (3, 6))
                self.lights.extend(vals if len(vals) == 6 else vals + [1.0, 1.0, 1.0])
            elif kw == "b":
                self.background = tuple(self.floats(toks[1:], lineno, _ENTITY["b"], 3))
            elif kw == "v":
                if len(toks) > 1:
                    raise self.error(lineno, _ENTITY["v"], "extra numbers: 'v' stands alone; from, at, up, angle, hither, resolution follow on their own lines")
                view, view_line = {}, lineno
            elif kw in _VIEW_COUNT:
                raise self.error(lineno, f"{kw!r}", "outside a v block; put it after a 'v' line")
            else:
                raise self.error(lineno, None, f"unknown keyword {_show(toks[0])}; NFF has {_KEYWORDS}")
        if view is not None:
            self.close_view(view, view_line)

    def close_view(self, view: dict, vline: int) -> None:
        ent = _ENTITY["v"]
        missing = [k for k in _VIEW_KEYS if k != "hither" and k not in view]
        if missing:
            raise self.error(vline, ent, f"the v block lacks {', '.join(missing)}; it needs from, at, up, angle, resolution (and optionally hither)")
        got = {}
        for key, (lineno, toks) in view.items():
            if key == "resolution":
                if len(toks) != 2:
                    raise self.error(lineno, ent, f"resolution needs 2 positive integers, found {len(toks)} numbers")
                try:
                    w, h = int(toks[0]), int(toks[1])
                except ValueError:
                    w = h = 0
                if w <= 0 or h <= 0:
                    raise self.error(lineno, ent, f"resolution {toks[0].decode(errors='replace')} {toks[1].decode(errors='replace')} must be 2 positive integers")
                got[key] = (w, h)
            else:
                vals = self.floats(toks, lineno, ent, _VIEW_COUNT[key], f" in {key!r}")
                got[key] = tuple(vals) if len(vals) == 3 else vals[0]
        if got["from"] == got["at"]:
            raise self.error(view["at"][0], ent, "'at' equals 'from': the camera needs a viewing direction")
        if not 0.0 < got["angle"] < 180.0:
            raise self.error(view["angle"][0], ent, f"angle {got['angle']:g} must be between 0 and 180 degrees")
        if not any(got["up"]):
            raise self.error(view["up"][0], ent, "'up' is the zero vector")
        hither = got.get("hither", Camera.hither)
        if hither < 0.0:
            raise self.error(view["hither"][0], ent, f"hither {hither:g} must be >= 0")
        w, h = got["resolution"]
        self.camera = Camera(eye=got["from"], at=got["at"], up=got["up"], angle=got["angle"],
                             hither=hither, width=w, height=h)

    def set_material(self, toks, lineno: int) -> None:
        ent = _ENTITY["f"]
        vals = self.floats(toks[1:], lineno, ent, 8)
        t, ior = vals[6], vals[7]
        # SPD files write ior 0 for opaque materials, so 0 is fine where nothing refracts.
        if ior < 0.0 or (ior == 0.0 and t > 0.0):
            raise self.error(lineno, ent, f"index of refraction {ior:g} must be > 0 for a transparent material (T = {t:g})")
        self.current_material = tuple(v + 0.0 for v in vals)

    def sphere(self, toks, lineno: int) -> None:
        ent = _ENTITY["s"]
        x, y, z, r = self.floats(toks[1:], lineno, ent, 4)
        if r == 0.0:
            raise self.error(lineno, ent, "radius is 0; give a nonzero radius (negative: only the inside is visible)")
        self.add_prims(1, lineno)
        self.sph.extend((x, y, z, abs(r)))
        self.sph_in.append(r < 0.0)
        self.sph_src.append(len(self.source_kind))
        self.sph_mat.append(self.material())
        self.source_kind.append(SOURCE_SPHERE)

    def cone_entity(self, toks, lineno: int, it) -> None:
        """A cone in any layout the SPD programs write: ``c`` alone with the base
        and apex lines after it (the NFF document, older SPD releases), all
        eight numbers on the ``c`` line (``lib_output_cylcone`` of SPD 3.x), or
        the base on the ``c`` line and the apex on the next."""
        ent = _ENTITY["c"]
        ends = []
        if len(toks) > 1:
            vals = self.floats(toks[1:], lineno, ent, (4, 8),
                               " on the 'c' line (base 'x y z radius', then the apex's 4)")
            ends = [vals[:4]] if len(vals) == 4 else [vals[:4], vals[4:]]
        for which in ("base", "apex")[len(ends):]:
            nxt = next(it, None)
            if nxt is None:
                raise self.error(lineno, ent, f"the file ends before the cone's {which} line")
            elno, raw = nxt
            if b"#" in raw:
                raw = raw[: raw.index(b"#")]
            etoks = raw.split()
            if not etoks or etoks[0][0] not in _NUMERIC_START:
                found = "a blank line" if not etoks else f"{_show(etoks[0])}"
                raise self.error(elno, ent, f"expected the cone's {which} line 'x y z radius', found {found}")
            ends.append(self.floats(etoks, elno, ent, 4, f" in the cone's {which} line"))
        (bx, by, bz, rb), (ax, ay, az, ra) = ends
        if (bx, by, bz) == (ax, ay, az):
            raise self.error(lineno, ent, "base and apex coincide; a cone needs an axis of nonzero length")
        if rb == 0.0 and ra == 0.0:
            raise self.error(lineno, ent, "both radii are 0; give at least one nonzero radius")
        if rb * ra < 0.0:
            raise self.error(lineno, ent, f"radii {rb:g} and {ra:g} differ in sign; make both negative for an inside-visible cone")
        self.add_prims(1, lineno)
        self.cone.extend((bx, by, bz, abs(rb), ax, ay, az, abs(ra)))
        self.cone_in.append(rb < 0.0 or ra < 0.0)
        self.cone_src.append(len(self.source_kind))
        self.cone_mat.append(self.material())
        self.source_kind.append(SOURCE_CONE)

    def polygon(self, toks, lineno: int, it, patch: bool) -> None:
        ent = _ENTITY["pp" if patch else "p"]
        if len(toks) != 2:
            raise self.error(lineno, ent, f"{'missing' if len(toks) < 2 else 'extra'} numbers: the line is '{'pp' if patch else 'p'} COUNT' with the vertex count")
        try:
            k = int(toks[1])
        except ValueError:
            raise self.error(lineno, ent, f"vertex count {_show(toks[1])} is not a positive integer") from None
        if k <= 0:
            raise self.error(lineno, ent, f"vertex count {k} is not a positive integer")
        if k < 3:
            raise self.error(lineno, ent, f"a polygon needs at least 3 vertices, this one has {k}")
        self.limits.check_polygon(k, f"{self.path}:{lineno}")
        self.add_prims(k - 2, lineno)
        per = 6 if patch else 3
        layout = " 'x y z nx ny nz'" if patch else " 'x y z'"
        pv, pn = self.pv, self.pn
        if patch and len(pn) < len(pv):
            pn.frombytes(bytes(8 * (len(pv) - len(pn))))  # the first patch: zeros for the polygons before it
        for j in range(k):
            nxt = next(it, None)
            if nxt is None:
                raise self.error(lineno, ent, f"the file ends after {j} of its {k} vertices")
            vno, raw = nxt
            if b"#" in raw:
                raw = raw[: raw.index(b"#")]
            vt = raw.split()
            if not vt or vt[0][0] not in _NUMERIC_START:
                found = "a blank line" if not vt else _show(vt[0])
                raise self.error(lineno, ent, f"expected {k} vertices, found {j} before {found} on line {vno}")
            vals = self.floats(vt, vno, ent, per, f" in vertex {j + 1} of {k} (wants{layout})")
            if patch:
                pv.extend(vals[:3])
                pn.extend(vals[3:])
            else:
                pv.extend(vals)
        self.poff.append(len(pv) // 3)
        self.p_smooth.append(patch)
        self.p_src.append(len(self.source_kind))
        self.p_mat.append(self.material())
        if patch:
            self.source_kind.append(SOURCE_PATCH)
        else:
            self.source_kind.append(SOURCE_TRIANGLE if k == 3 else SOURCE_POLYGON)
        if not patch and len(pn):
            pn.frombytes(bytes(24 * k))  # zero normals keep pn row-aligned with pv

    # -- assembly -----------------------------------------------------------------
    def scene(self, name: str) -> Scene:
        """The scene read; the reader's vertex buffers go with it."""
        verts = np.frombuffer(self.pv, dtype=np.float64).reshape(-1, 3)
        off = np.frombuffer(self.poff, dtype=np.int64)
        idx = triangulate_many(verts, off)
        per_poly = np.diff(off) - 2
        tri = verts[idx]
        tri_n = np.frombuffer(self.pn, dtype=np.float64).reshape(-1, 3)[idx] if len(self.pn) else None  # None: no patch
        # The buffers are a second copy of every vertex: freed before the
        # degenerate check's temporaries, the peak of a large scene's read.
        del verts, idx
        self.pv = self.pn = None
        smooth = np.repeat(np.frombuffer(self.p_smooth, dtype=np.int8).astype(bool), per_poly)
        tri_src = np.repeat(np.frombuffer(self.p_src, dtype=np.int64), per_poly)
        tri_mat = np.repeat(np.frombuffer(self.p_mat, dtype=np.int32), per_poly)

        bad = triangle_is_degenerate(tri) if len(tri) else np.zeros(0, bool)
        dropped = int(bad.sum())
        if dropped:
            keep = ~bad
            tri, smooth, tri_src, tri_mat = tri[keep], smooth[keep], tri_src[keep], tri_mat[keep]
            tri_n = None if tri_n is None else tri_n[keep]
            warnings.warn(f"{self.path}: dropped {dropped} degenerate (zero-area) triangle(s)", stacklevel=3)

        sph_src = np.frombuffer(self.sph_src, dtype=np.int64)
        cone_src = np.frombuffer(self.cone_src, dtype=np.int64)
        prim_source = np.concatenate([tri_src, sph_src, cone_src])
        source_kind = np.frombuffer(self.source_kind, dtype=np.int8)
        if dropped:
            # A source left without triangles is no source primitive any more.
            used = np.zeros(len(source_kind), bool)
            used[prim_source] = True
            if not used.all():
                renumber = np.cumsum(used) - 1
                prim_source = renumber[prim_source]
                source_kind = source_kind[used]
        prim_material = np.concatenate([
            tri_mat, np.frombuffer(self.sph_mat, dtype=np.int32), np.frombuffer(self.cone_mat, dtype=np.int32)
        ])
        materials = self.materials or [DEFAULT_MATERIAL]
        if dropped and len(prim_material):
            # materials used only by dropped triangles leave the table too
            used_m = np.unique(prim_material)
            if len(used_m) < len(materials):
                remap = np.full(len(materials), -1, np.int64)
                order = np.sort(used_m)
                remap[order] = np.arange(len(order))
                prim_material = remap[prim_material]
                materials = [materials[i] for i in order]
        return Scene.from_arrays(
            tri_vertices=tri, tri_smooth=smooth,
            tri_normals=np.zeros(tri.shape) if tri_n is None else np.where(smooth[:, None, None], tri_n, 0.0),
            spheres=np.frombuffer(self.sph, dtype=np.float64).reshape(-1, 4),
            sphere_inside=np.frombuffer(self.sph_in, dtype=np.int8).astype(bool),
            cones=np.frombuffer(self.cone, dtype=np.float64).reshape(-1, 8),
            cone_inside=np.frombuffer(self.cone_in, dtype=np.int8).astype(bool),
            prim_material=prim_material, prim_source=prim_source, source_kind=source_kind,
            materials=materials, lights=np.frombuffer(self.lights, dtype=np.float64).reshape(-1, 6),
            background=self.background, camera=self.camera, name=name, dropped_degenerate=dropped,
        )


#: Bytes of a file split into lines at once: a list of lines costs ~2.4x the
#: text (a 33-byte object header and a pointer each), so a whole file's list
#: was the largest copy of an upload.
_LINE_CHUNK = 1 << 20


def _chunked_lines(f, hint: int = _LINE_CHUNK):
    """Lines of a binary file, read ~1 MiB at a time (bounded memory)."""
    while True:
        block = f.readlines(hint)
        if not block:
            return
        yield from block


def _byte_lines(data: bytes, chunk: int = _LINE_CHUNK):
    """``data.splitlines()``, one ~1 MiB piece at a time (bounded memory).

    Pieces end just after an LF, which ends a line whether it stands alone or
    closes a CR LF, so the lines are exactly ``data.splitlines()``'s (a file
    with no LF after ``chunk`` bytes is one piece)."""
    start, n = 0, len(data)
    while start < n:
        end = data.find(b"\n", start + chunk) + 1 or n
        yield from data[start:end].splitlines()
        start = end


def read_nff(path_or_text, *, name: str | None = None, limits: ReadLimits = ReadLimits(),
             source: str | None = None) -> Scene:
    """Read an NFF scene.

    ``path_or_text``: a path (``str`` without a newline, or ``os.PathLike``),
    NFF text (``str`` with a newline) or ``bytes``.  ``name`` defaults to the
    file's stem.  ``source`` labels error messages for text input (default
    ``name`` or ``"<text>"``).  Raises SceneError ("FILE:LINE: ENTITY: what")
    for malformed input and LimitError past ``limits``; warns once with the
    count of dropped zero-area triangles.
    """
    if isinstance(path_or_text, (bytes, bytearray, memoryview)) or (
        isinstance(path_or_text, str) and "\n" in path_or_text
    ):
        data = path_or_text.encode() if isinstance(path_or_text, str) else bytes(path_or_text)
        label = source or name or "<text>"
        _check_size(len(data), label, limits)
        reader = _Reader(label, limits)
        reader.run(_byte_lines(data))
        return reader.scene(name or "")
    path = Path(os.fspath(path_or_text))
    if not path.is_file():
        raise SceneError("no such file" if not path.exists() else "not a file", path=str(path))
    _check_size(path.stat().st_size, str(path), limits)
    reader = _Reader(str(path), limits)
    with open(path, "rb") as f:
        reader.run(_chunked_lines(f))
    return reader.scene(name if name is not None else path.stem)


def _check_size(size: int, label: str, limits: ReadLimits) -> None:
    if size > limits.max_bytes:
        raise LimitError(
            f"{label}: the file is {size:,} bytes, over max_bytes={limits.max_bytes:,}; "
            "raise ReadLimits(max_bytes=...) to read it",
            limit="max_bytes",
        )


# ------------------------------------------------------------------------------ writer


def _fmt(values) -> str:
    """Shortest text that reads back to the same float64 (repr), -0 as 0."""
    if isinstance(values, np.ndarray):
        values = values.tolist()
    return " ".join([repr(float(v) + 0.0) for v in values])


def _loop_of(tris: np.ndarray, normals: np.ndarray):
    """The outline of a triangulated polygon: the directed edges used once, chained.

    ``tris`` float64 (m, 3, 3) in the polygon's orientation.  Returns
    ((k, 3) vertices, (k, 3) normals) or None when the edges do not form one loop.
    """
    keys = {}
    pts = []
    tri_ids = np.empty((len(tris), 3), dtype=np.int64)
    for t in range(len(tris)):
        for c in range(3):
            key = tris[t, c].tobytes() + normals[t, c].tobytes()
            j = keys.get(key)
            if j is None:
                j = keys[key] = len(pts)
                pts.append((tris[t, c], normals[t, c]))
            tri_ids[t, c] = j
    edges = set()
    for a, b, c in tri_ids.tolist():
        edges.update(((a, b), (b, c), (c, a)))
    nxt = {}
    for a, b in edges:
        if (b, a) not in edges:
            if a in nxt:
                return None
            nxt[a] = b
    if len(nxt) != len(tris) + 2:
        return None
    start = min(nxt)
    order = [start]
    while len(order) <= len(nxt):
        j = nxt.get(order[-1])
        if j is None:
            return None
        if j == start:
            break
        order.append(j)
    if len(order) != len(nxt):
        return None
    return np.array([pts[j][0] for j in order]), np.array([pts[j][1] for j in order])


#: Layouts of a cone that write_nff can write: "spd", one line
#: ``c bx by bz br ax ay az ar`` as the SPD programs print it; "nff", the NFF
#: document's ``c`` line followed by the base and apex lines.
CONE_FORMS = ("spd", "nff")


def write_nff(scene: Scene, path_or_file, *, cone_form: str = "spd") -> None:
    """Write ``scene`` as NFF to a path or a text file object.

    ``cone_form`` is one of CONE_FORMS; both read back to the same scene.

    Sources are written in order: a polygon source whose triangles are exactly
    what the reader makes of their outline is written as that outline (``p k``
    or ``pp k``), so that reading it back gives the same ``content_hash``.  A
    source that cannot be expressed so (a non-canonical triangulation from a
    generator, say) is written as one ``p 3`` / ``pp 3`` per triangle, and a
    warning says how many.
    """
    if cone_form not in CONE_FORMS:
        raise AdagridError(f"cone_form {cone_form!r}: choose one of {', '.join(CONE_FORMS)}")
    if hasattr(path_or_file, "write"):
        _write(scene, path_or_file, cone_form)
    else:
        with open(path_or_file, "w", encoding="ascii", newline="\n") as f:
            _write(scene, f, cone_form)


def _write(scene: Scene, out, cone_form: str) -> None:
    buf = io.StringIO()
    w = buf.write
    sep = " " if cone_form == "spd" else "\n"  # between the c, base and apex parts
    w(f"# {scene.name or 'scene'}: written by adagrid\n")
    cam = scene.camera
    if cam is not None:
        w(f"v\nfrom {_fmt(cam.eye)}\nat {_fmt(cam.at)}\nup {_fmt(cam.up)}\n"
          f"angle {_fmt([cam.angle])}\nhither {_fmt([cam.hither])}\nresolution {cam.width} {cam.height}\n")
    w(f"b {_fmt(scene.background)}\n")
    for light in scene.lights:
        w(f"l {_fmt(light)}\n")

    nt, ns = scene.n_triangles, scene.n_spheres
    order = np.argsort(scene.prim_source, kind="stable")
    starts = np.searchsorted(scene.prim_source[order], np.arange(scene.n_source + 1))
    mat = None
    split = 0
    for src in range(scene.n_source):
        prims = order[starts[src]:starts[src + 1]]
        if len(prims) == 0:
            continue
        m = int(scene.prim_material[prims[0]])
        if np.any(scene.prim_material[prims] != m):
            m = None  # mixed materials: write triangle by triangle below
        if m is not None and m != mat:
            w(f"f {_fmt(scene.materials[m])}\n")
            mat = m
        first = int(prims[0])
        if first >= nt + ns:
            c = scene.cones[first - nt - ns]
            sign = -1.0 if scene.cone_inside[first - nt - ns] else 1.0
            w(f"c{sep}{_fmt(c[:3])} {_fmt([sign * c[3]])}{sep}{_fmt(c[4:7])} {_fmt([sign * c[7]])}\n")
            continue
        if first >= nt:
            s = scene.spheres[first - nt]
            sign = -1.0 if scene.sphere_inside[first - nt] else 1.0
            w(f"s {_fmt(s[:3])} {_fmt([sign * s[3]])}\n")
            continue
        if len(prims) > 1 and (prims.max() >= nt):
            m = None
        tri_ids = prims
        smooth = bool(scene.tri_smooth[tri_ids].any())
        if m is not None and _write_polygon(scene, tri_ids, smooth, w, int(scene.source_kind[src])):
            continue
        split += 1
        for t in tri_ids:
            tm = int(scene.prim_material[t])
            if tm != mat:
                w(f"f {_fmt(scene.materials[tm])}\n")
                mat = tm
            _write_loop(w, scene.tri_vertices[t], scene.tri_normals[t], bool(scene.tri_smooth[t]))
    if split:
        warnings.warn(f"write_nff: {split} source primitive(s) are not what the reader makes of "
                      "their outline and were written as separate triangles; the file reads back "
                      "as a different scene (content hash)", stacklevel=3)
    out.write(buf.getvalue())


def _write_loop(w, verts, normals, smooth: bool) -> None:
    if smooth:
        w(f"pp {len(verts)}\n")
        for v, n in zip(verts, normals):
            w(f"{_fmt(v)} {_fmt(n)}\n")
    else:
        w(f"p {len(verts)}\n")
        for v in verts:
            w(f"{_fmt(v)}\n")


def _write_polygon(scene: Scene, tri_ids: np.ndarray, smooth: bool, w, kind: int) -> bool:
    """Write one source's triangles as their outline when that reads back the same."""
    tris = scene.tri_vertices[tri_ids]
    norms = scene.tri_normals[tri_ids] if smooth else np.zeros_like(tris)
    if smooth != bool(scene.tri_smooth[tri_ids].all()):
        return False
    if len(tri_ids) == 1:
        loop_v, loop_n = tris[0], norms[0]
    else:
        found = _loop_of(tris, norms)
        if found is None:
            return False
        loop_v, loop_n = found
        idx = triangulate_many(loop_v, np.array([0, len(loop_v)]))
        if not (np.array_equal(loop_v[idx], tris) and np.array_equal(loop_n[idx], norms)):
            return False
    # the kind the reader will give it must be the kind the scene has
    expect = SOURCE_PATCH if smooth else (SOURCE_TRIANGLE if len(loop_v) == 3 else SOURCE_POLYGON)
    if expect != kind:
        return False
    _write_loop(w, loop_v, loop_n, smooth)
    return True
