"""Array layouts that the kernels read: the scene's geometry and every
acceleration structure, as named tuples of plain contiguous arrays.

The same tuples are what the accel cache stores as bytes and what tests
inspect.  Changing an encoding here means bumping ``FORMAT_VERSION``.

Geometry (from ``geometry_of(scene)``), global primitive order triangles,
spheres, cones (see core.scene.model):

- ``tri``          float64 (nt, 3, 3) vertices
- ``tri_n``        float64 (nt, 3, 3) per-vertex shading normals (zeros unless smooth)
- ``tri_smooth``   uint8 (nt,) 1 = interpolate ``tri_n`` for shading
- ``sph``          float64 (ns, 4) centre, radius
- ``sph_inside``   uint8 (ns,) 1 = only the inside is visible (NFF negative radius)
- ``cone``         float64 (nc, 8) base xyz, base r, apex xyz, apex r
- ``cone_inside``  uint8 (nc,)

AccelArrays (one tuple type for every kind, so every kernel compiles once; fields a
kind does not use are empty arrays):

- ``kind``        int64 (1,): KIND_BRUTE, KIND_GRID or KIND_BVH.
- Grid hierarchy (regular grid = a hierarchy of one grid; adaptive grids):
  - ``grid_box``    float64 (G, 6): lo xyz, hi xyz of grid g; grid 0 is the root.
  - ``grid_res``    int64 (G, 3): voxels per axis, each >= 1.
  - ``grid_cell0``  int64 (G,): index of grid g's first voxel in ``cell_start``;
    voxel (ix, iy, iz) of g is ``grid_cell0[g] + (iz * ry + iy) * rx + ix``.
  - ``grid_cell``   float64 (G, 6): voxel edge lengths (hi - lo) / res per
    axis, then their reciprocals (0 for a zero edge), derived from grid_box
    and grid_res by ``make_accel``, so the traversal never divides.
  - ``grid_level``  int64 (G,): 0 for a local grid (a merged box), k >= 1 for
    a subvoxel grid k levels below its local grid (statistics only).
  - ``cell_start``  int32 (C + 1,): voxel c lists ``items[cell_start[c]:cell_start[c+1]]``.
  - ``cell_bits``   int64 ((C + 63) // 64,): bit c % 64 of word c // 64 is set
    when voxel c lists any item, derived from cell_start by ``make_accel``.
    An empty voxel is stepped over on this bit alone: C / 8 bytes, where
    cell_start is 4 C, so a ray crossing a large grid's empty space touches
    a table 32 times smaller (on a 1.6M-triangle teapot 20 of an eye ray's
    24 voxels are empty, and cell_start is 24 MB).
  - ``items``       int32 (M,): item >= 0 is the primitive in slot ``item``
    (below); item < 0 is child grid ``-(item + 1)``.  A child grid is listed
    in every parent voxel its box overlaps; a primitive inside a child is
    listed only in that child.  ``scene_items`` gives the items with scene
    indices.
  - ``slot_prim``   int32 (n_prims,) or (0,): the grid hierarchy's own order
    of the primitives (core.accel._order): slot s holds scene primitive
    ``slot_prim[s]``.  Triangles take slots 0..nt-1 in Morton order; spheres
    and cones keep their indices.  Empty: every slot is its scene index (a build
    that keeps the scene's order, ``order="scene"`` or "auto", and scenes
    without triangles).
  - ``prim_slot``   int32: the inverse of slot_prim (empty with it), derived
    by ``make_accel``.
  - ``slot_tri``    float64 (nt, 3, 3) or (0, 3, 3): the triangles' vertices
    in slot order, what the traversal tests (empty with slot_prim: it then
    reads the scene's).  Mailboxes are indexed by slot, and a tie at an
    exactly equal t goes to the smaller scene index, as in every accel.
  - ``cell_start`` and ``items`` are the grids' two big tables, so they are
    32-bit (Lagae & Dutre's compact grids: one 32-bit index per voxel and
    one per reference).  Half the bytes a ray pulls from memory on a large
    scene; ``make_accel`` rejects an accel whose references or indices do not
    fit.  Every other index stays int64.
- BVH (flattened, depth-first; node 0 is the root):
  - ``node_box``    float64 (N, 6)
  - ``node_info``   int64 (N, 3): for an inner node (-1, right child index,
    split axis), its left child is the next node; for a leaf (first, count, 0)
    over ``node_prims[first:first+count]``.
  - ``node_prims``  int64 (P,)

Scratch (one per thread-chunk of rays, from ``new_scratch``; kernels allocate
nothing per ray):

- ``mailbox``   int32 (n_prims + G,): ray stamp that last tested each
  primitive (by its slot, in a grid hierarchy) / screened each child grid.
- ``child_t``   float64 (G, 2): the ray interval [t0, t1] of each child grid
  the ray has screened but not yet entered (valid where ``mailbox`` holds
  the ray's stamp); t0 inf once it is entered or known missed.
- ``ray_id``    int64 (1,): the stamp counter, advanced by every query and by every
  lane a packet hands a grid to (core.accel._packet._walk_lanes).
- ``istack``    int64 (STACK, 8) and ``fstack`` float64 (STACK, 8): traversal frames.
- ``counters``  int64 (NSTATS,): the STAT_* counts below, summed over the
  chunk's queries.

Packet (one per thread, from ``core.accel._packet.new_packet``): up to
LANES rays, lane l in column l of each array, filled by the caller (``o``,
``d``, ``tmin``, ``tmax``) and answered in ``t`` and ``prim``:

- ``o``, ``d``     float64 (3, LANES): origins and directions, axis-major.
- ``tmin``, ``tmax`` float64 (LANES,).
- ``t``, ``prim``  float64 / int64 (LANES,) out: nearest (or any) hit, inf / -1 on a miss.
- ``tt``          float64 (LANES,): the lanes' t of the last vectorised test.
- ``inv``         float64 (3, LANES): 1 / d; ``hi`` float64 (LANES,): each
  lane's inclusive test bound; ``wk`` int64 (3, LANES) and ``wf`` float64
  (6, LANES): the lanes' watertight-test constants (core.accel._prims.woop_setup).
- ``lane``        float64 (STACK, 2, LANES): per hierarchy depth, each lane's
  interval in the grid (t in, t out).
- ``span``        int32 (STACK, 4, LANES): per hierarchy depth, each lane's
  voxel range in the current slice (u lo, u hi, v lo, v hi; lo > hi when
  the lane is not in the slice).
- ``umask``, ``vmask`` int64 (STACK, LANES): per depth, the lanes in each
  voxel column and row of the current slice (from its first voxel).
- ``stamp``, ``seen`` int64 (n_prims + G,): the packet that last met each
  primitive / grid, and the mask of its lanes that have tested / tried it.
- ``pid``         int64 (1,): the packet stamp counter.
- ``frames``      int64 (STACK, 16): traversal frames.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from core.errors import LimitError

FORMAT_VERSION = 5  #: 2: grid_cell; 3: cell_bits; 4: 32-bit cell_start and items; 5: slots

KIND_BRUTE = 0
KIND_GRID = 1
KIND_BVH = 2

STACK = 64  #: traversal frames per scratch; deeper hierarchies are rejected at build

# Counter slots.
STAT_TESTS_TRI = 0  #: ray/triangle intersection tests
STAT_TESTS_SPHERE = 1
STAT_TESTS_CONE = 2
STAT_STEPS = 3  #: voxels (or BVH nodes) visited: Havran's N_TS
STAT_EMPTY = 4  #: empty voxels visited
STAT_GRID_ENTRIES = 5  #: grids entered, root included: Havran's N_BIT
STAT_QUERIES = 6  #: rays traced through the accel
STAT_PACKETS = 7  #: packets traced (core.accel._packet); their lanes count as rays above
STAT_PACKET_STEPS = 8  #: voxels visited by packets (each once per packet, whatever its lanes)
NSTATS = 9
STAT_NAMES = (
    "tests_triangle", "tests_sphere", "tests_cone", "traversal_steps",
    "empty_steps", "grid_entries", "queries", "packets", "packet_steps",
)
LANES = 64  #: rays per packet (core.accel._packet): the bits of an int64 lane mask


class Geometry(NamedTuple):
    tri: np.ndarray
    tri_n: np.ndarray
    tri_smooth: np.ndarray
    sph: np.ndarray
    sph_inside: np.ndarray
    cone: np.ndarray
    cone_inside: np.ndarray


class AccelArrays(NamedTuple):
    kind: np.ndarray
    grid_box: np.ndarray
    grid_res: np.ndarray
    grid_cell0: np.ndarray
    grid_cell: np.ndarray
    grid_level: np.ndarray
    cell_start: np.ndarray
    cell_bits: np.ndarray
    items: np.ndarray
    slot_prim: np.ndarray
    prim_slot: np.ndarray
    slot_tri: np.ndarray
    node_box: np.ndarray
    node_info: np.ndarray
    node_prims: np.ndarray


class Packet(NamedTuple):
    o: np.ndarray
    d: np.ndarray
    tmin: np.ndarray
    tmax: np.ndarray
    t: np.ndarray
    prim: np.ndarray
    tt: np.ndarray
    inv: np.ndarray
    hi: np.ndarray
    wk: np.ndarray
    wf: np.ndarray
    lane: np.ndarray
    span: np.ndarray
    umask: np.ndarray
    vmask: np.ndarray
    stamp: np.ndarray
    seen: np.ndarray
    pid: np.ndarray
    frames: np.ndarray


class Scratch(NamedTuple):
    mailbox: np.ndarray
    child_t: np.ndarray
    ray_id: np.ndarray
    istack: np.ndarray
    fstack: np.ndarray
    counters: np.ndarray


def geometry_of(scene) -> Geometry:
    """The kernels' view of a scene (cached on the scene)."""
    g = scene._cache.get("geometry")
    if g is None:
        g = Geometry(
            np.ascontiguousarray(scene.tri_vertices, dtype=np.float64),
            np.ascontiguousarray(scene.tri_normals, dtype=np.float64),
            np.ascontiguousarray(scene.tri_smooth, dtype=np.uint8),
            np.ascontiguousarray(scene.spheres, dtype=np.float64),
            np.ascontiguousarray(scene.sphere_inside, dtype=np.uint8),
            np.ascontiguousarray(scene.cones, dtype=np.float64),
            np.ascontiguousarray(scene.cone_inside, dtype=np.uint8),
        )
        scene._cache["geometry"] = g
    return g


def grid_cells(grid_box: np.ndarray, grid_res: np.ndarray) -> np.ndarray:
    """``grid_cell`` of the given grids: (G, 6) voxel edges, then reciprocals."""
    cs = (grid_box[:, 3:] - grid_box[:, :3]) / grid_res
    inv = np.divide(1.0, cs, out=np.zeros_like(cs), where=cs > 0.0)
    return np.ascontiguousarray(np.concatenate([cs, inv], axis=1), dtype=np.float64)


def cell_bits(cell_start: np.ndarray) -> np.ndarray:
    """``cell_bits`` of the voxels of ``cell_start``: a bit per voxel, set
    when it lists any item."""
    packed = np.packbits(np.diff(cell_start) > 0, bitorder="little")  # voxel c: bit c % 8 of byte c // 8
    packed = np.concatenate([packed, np.zeros(-len(packed) % 8, np.uint8)])
    return np.ascontiguousarray(packed.view("<i8"), dtype=np.int64)  # bytes 8w..8w+7 are word w, low byte first


#: The dtype of every AccelArrays field: float64 boxes, voxel edges and
#: vertices, int32 for the grids' big tables and slot maps (module doc), int64
#: for the rest.
FIELD_DTYPES = {name: np.dtype(np.float64 if name in ("grid_box", "grid_cell", "slot_tri", "node_box")
                               else np.int32 if name in ("cell_start", "items", "slot_prim", "prim_slot") else np.int64)
                for name in AccelArrays._fields}
_INT32_MAX = np.iinfo(np.int32).max


def make_accel(kind: int, **arrays) -> AccelArrays:
    """An AccelArrays with the given fields and empty arrays for the rest
    (``grid_cell``, ``cell_bits`` and ``prim_slot`` are always derived, never
    given)."""
    empty = dict(
        grid_box=np.zeros((0, 6)),
        grid_res=np.zeros((0, 3), np.int64),
        grid_cell0=np.zeros(0, np.int64),
        grid_level=np.zeros(0, np.int64),
        cell_start=np.zeros(1, np.int64),
        items=np.zeros(0, np.int64),
        slot_prim=np.zeros(0, np.int64),
        slot_tri=np.zeros((0, 3, 3)),
        node_box=np.zeros((0, 6)),
        node_info=np.zeros((0, 3), np.int64),
        node_prims=np.zeros(0, np.int64),
    )
    unknown = set(arrays) - set(empty)
    if unknown:
        raise TypeError(f"make_accel: unknown fields {sorted(unknown)}")
    empty.update(arrays)
    refs = len(empty["items"])
    if refs > _INT32_MAX or len(empty["cell_start"]) > _INT32_MAX or (
            refs and max(int(np.max(empty["items"])), -int(np.min(empty["items"]))) > _INT32_MAX):
        raise LimitError(f"make_accel: {refs:,} references over {len(empty['cell_start']) - 1:,} voxels do not fit "
                         f"32-bit indices (at most {_INT32_MAX:,}); build a coarser accel (a smaller max_cells or density)",
                         limit="max_cells")
    fields = {"kind": np.array([kind], np.int64)}
    for name, a in empty.items():
        fields[name] = np.ascontiguousarray(a, dtype=FIELD_DTYPES[name])
    fields["grid_cell"] = grid_cells(fields["grid_box"], fields["grid_res"]) if len(fields["grid_res"]) else np.zeros((0, 6))
    fields["cell_bits"] = cell_bits(fields["cell_start"])
    fields["prim_slot"] = inverse(fields["slot_prim"])
    return AccelArrays(**fields)


def inverse(slot_prim: np.ndarray) -> np.ndarray:
    """``prim_slot`` of ``slot_prim`` (a permutation, or empty)."""
    out = np.empty(len(slot_prim), FIELD_DTYPES["prim_slot"])
    out[slot_prim] = np.arange(len(slot_prim), dtype=out.dtype)
    return out


def scene_items(accel: AccelArrays) -> np.ndarray:
    """int64 ``items`` of a grid accel with each slot as its scene index
    (``slot_prim``), child grids as they are."""
    items = accel.items.astype(np.int64)
    if len(accel.slot_prim):
        prims = items >= 0
        items[prims] = accel.slot_prim[items[prims]]
    return items
