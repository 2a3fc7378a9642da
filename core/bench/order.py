"""How the order of a scene's triangles in memory changes query time.

    python -m core.bench.order SCENE [SCENE ...] [--accel adaptive] [--size 384] [--repeats 7]

A query reads a triangle's vertices by its index, so rays that cross the
same region read neighbouring rows of ``tri_vertices`` only when neighbouring
triangles have neighbouring indices.  For each scene this traces the same
eye rays (``size`` x ``size`` in 8 x 8 tile order) and shadow rays (from
their hits to every light) on 1 thread through three copies of the scene
that differ only in the order of their triangles (spheres and cones keep
theirs):

- ``given``: the order the file or generator gave;
- ``shuffled``: a random permutation (seed 1), as a mesh whose file lists its
  triangles in no spatial order;
- ``morton``: sorted by the Morton code (Z-order, 10 bits an axis) of their
  centroids over the scene's box, so triangles near in space are near in
  memory.

Each copy gets its own accel (``--accel``, default adaptive).  The hits'
t and the shadow rays' answers must be equal in all three, else it stops
(which triangle wins a tie at equal t follows the copy's own indices).
Rounds alternate the copies, the fastest of ``repeats`` kept, compile apart.
Each row gives the time per ray in each order and the speed-up of ``morton``
over each of the others.
"""

from __future__ import annotations

import sys
from functools import partial

import numpy as np

from core.errors import AdagridError

ORDERS = ("given", "shuffled", "morton")
MORTON_BITS = 10  #: bits an axis of the Morton code (30 in all)


def morton_codes(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """uint64 Morton codes of ``points`` (n, 3) quantised to MORTON_BITS bits
    an axis over the box [lo, hi] (x in the lowest bit of each triple)."""
    span = np.where(hi > lo, hi - lo, 1.0)
    top = (1 << MORTON_BITS) - 1
    q = np.clip(((points - lo) / span * top), 0, top).astype(np.uint64)
    code = np.zeros(len(points), np.uint64)
    for bit in range(MORTON_BITS):
        for axis in range(3):
            code |= ((q[:, axis] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(3 * bit + axis)
    return code


def triangle_orders(scene) -> dict:
    """{order name: permutation of the triangles} (ORDERS)."""
    n = scene.n_triangles
    centroids = scene.tri_vertices.mean(axis=1)
    box = scene.bounds()
    return {
        "given": np.arange(n),
        "shuffled": np.random.default_rng(1).permutation(n),
        "morton": np.argsort(morton_codes(centroids, box[:3], box[3:]), kind="stable"),
    }


def reordered(scene, perm: np.ndarray):
    """``scene`` with triangle ``perm[i]`` at index i (global primitive
    arrays permuted with it; spheres and cones keep their indices)."""
    from dataclasses import replace

    nt = scene.n_triangles
    full = np.concatenate([perm, np.arange(nt, scene.n_prims)])
    # (Indexing by an array copies: every field comes out C-contiguous.)
    return replace(scene, tri_vertices=scene.tri_vertices[perm], tri_normals=scene.tri_normals[perm],
                   tri_smooth=scene.tri_smooth[perm], prim_material=scene.prim_material[full],
                   prim_source=scene.prim_source[full],
                   prim_node=None if scene.prim_node is None else scene.prim_node[full], _cache={})


def _agreed(name: str, rays: str, answers: dict) -> np.ndarray:
    """The answer every order gave for the ``rays``; AdagridError if they differ."""
    if not all(np.array_equal(answers["given"], a) for a in answers.values()):
        raise AdagridError(f"core.bench.order: {name} {rays} rays: the orders' answers disagree")
    return answers["given"]


def scene_rows(name: str, scene, accel_kind: str = "adaptive", size: int = 384, repeats: int = 7) -> list[dict]:
    """Two rows, eye and shadow: {scene, rays, n, ns: {order: ns per ray},
    morton_over: {order: speed-up of morton over it}}."""
    from core.accel.factory import build_accel
    from core.accel.query import intersect_prims, occluded
    from core.bench.compare import primary_rays, shadow_rays
    from core.bench.timing import fastest_alternating
    from core.render.tiles import num_threads, scene_camera

    o, d = primary_rays(scene_camera(scene).with_size(size, size))
    copies = {k: reordered(scene, perm) for k, perm in triangle_orders(scene).items()}
    accels = {k: build_accel(s, accel_kind) for k, s in copies.items()}
    rows = []
    with num_threads(1):
        hits = _agreed(name, "eye", {k: intersect_prims(copies[k], accels[k], o, d)[0] for k in ORDERS})
        so, sd, smax = shadow_rays(scene, o, d, hits)
        _agreed(name, "shadow", {k: occluded(copies[k], accels[k], so, sd, 0.0, smax) for k in ORDERS})
        queries = {
            "eye": (len(o), lambda k: intersect_prims(copies[k], accels[k], o, d)),
            "shadow": (len(so), lambda k: occluded(copies[k], accels[k], so, sd, 0.0, smax)),
        }
        for kind, (n, query) in queries.items():
            if n == 0:
                continue
            best = fastest_alternating({k: partial(query, k) for k in ORDERS}, repeats)
            rows.append({"scene": name, "rays": kind, "n": int(n),
                         "ns": {k: best[k] / n * 1e9 for k in ORDERS},
                         "morton_over": {k: best[k] / best["morton"] for k in ORDERS if k != "morton"}})
    return rows


def report(rows: list[dict]) -> str:
    out = ["| scene | rays | count | ns / ray, given | ns / ray, shuffled | ns / ray, morton | "
           "morton over given | morton over shuffled |",
           "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    out += [f"| {r['scene']} | {r['rays']} | {r['n']:,} | {r['ns']['given']:.0f} | {r['ns']['shuffled']:.0f} | "
            f"{r['ns']['morton']:.0f} | {r['morton_over']['given']:.3f}x | {r['morton_over']['shuffled']:.3f}x |"
            for r in rows]
    return "\n".join(out)


def main(argv=None) -> int:
    from core.bench.primary import scenes_main

    return scenes_main(argv, "python -m core.bench.order", __doc__, scene_rows, report, size=384, repeats=7)


if __name__ == "__main__":
    sys.exit(main())
