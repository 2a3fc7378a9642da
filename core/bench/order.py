"""How the order of a scene's triangles in memory changes query time, and
what the grid accel's own Morton order (core.accel._order) wins back.

    python -m core.bench.order SCENE [SCENE ...] [--accel adaptive] [--size 384] [--repeats 7]

A query reads a triangle's vertices by its index, so rays that cross the
same region read neighbouring rows of memory only when neighbouring triangles
have neighbouring indices.  For each scene this traces the same eye rays
(``size`` x ``size`` in 8 x 8 tile order) and shadow rays (from their hits
to every light) on 1 thread through two copies of the scene that differ only
in the order of their triangles (spheres and cones keep theirs):

- ``given``: the order the file or generator gave;
- ``shuffled``: a random permutation (seed 1), as a mesh whose file lists its
  triangles in no spatial order.

Each copy gets an accel (``--accel``, default adaptive) built with each of
the kind's triangle orders (its ``order`` parameter, ORDERS: the accel's
choice, its Morton order, the scene's own); a kind without that parameter
(the BVH) is built once.  The hits' t and the shadow rays' answers must be equal in every
case, else it stops (which triangle wins a tie at equal t follows the copy's
own indices).  Rounds alternate the cases, the fastest of ``repeats`` kept,
compile apart.  Each row gives the time per ray of every case, the order
"auto" took on each copy, and per copy the speed-up of the accel's Morton
order over the scene's order.
"""

from __future__ import annotations

import sys
from functools import partial

import numpy as np

from core.accel._order import ORDERS
from core.errors import AdagridError

COPIES = ("given", "shuffled")


def triangle_orders(scene) -> dict:
    """{copy name: permutation of the triangles} (COPIES)."""
    n = scene.n_triangles
    return {"given": np.arange(n), "shuffled": np.random.default_rng(1).permutation(n)}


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
    """The answer every case gave for the ``rays``; AdagridError if they differ."""
    first = next(iter(answers.values()))
    if not all(np.array_equal(first, a) for a in answers.values()):
        raise AdagridError(f"core.bench.order: {name} {rays} rays: the cases' answers disagree")
    return first


def cases(accel_kind: str) -> list:
    """(copy, accel order or None) of every case timed for ``accel_kind``:
    each copy under each of its triangle orders, or once for a kind without
    an ``order`` parameter."""
    from core.accel.factory import accel_params

    orders = ORDERS if "order" in accel_params(accel_kind) else (None,)
    return [(copy, o) for copy in COPIES for o in orders]


def _label(case) -> str:
    copy, o = case
    return copy if o is None else f"{copy}/{o}"


def scene_rows(name: str, scene, accel_kind: str = "adaptive", size: int = 384, repeats: int = 7) -> list[dict]:
    """Two rows, eye and shadow: {scene, rays, n, ns: {case label: ns per ray},
    morton_over_scene: {copy: speed-up of the accel's Morton order over the
    scene's order}, auto_took: {copy: the order "auto" took} (both empty for
    a kind without the parameter)}."""
    from core.accel.factory import build_accel
    from core.accel.query import intersect_prims, occluded
    from core.bench.compare import primary_rays, shadow_rays
    from core.bench.timing import fastest_alternating
    from core.render.tiles import num_threads, scene_camera

    o, d = primary_rays(scene_camera(scene).with_size(size, size))
    copies = {k: reordered(scene, perm) for k, perm in triangle_orders(scene).items()}
    runs = {_label(c): (copies[c[0]], build_accel(copies[c[0]], accel_kind, **({} if c[1] is None else {"order": c[1]})))
            for c in cases(accel_kind)}
    rows = []
    with num_threads(1):
        hits = _agreed(name, "eye", {k: intersect_prims(s, a, o, d)[0] for k, (s, a) in runs.items()})
        so, sd, smax = shadow_rays(scene, o, d, hits)
        _agreed(name, "shadow", {k: occluded(s, a, so, sd, 0.0, smax) for k, (s, a) in runs.items()})
        queries = {
            "eye": (len(o), lambda k: intersect_prims(*runs[k], o, d)),
            "shadow": (len(so), lambda k: occluded(*runs[k], so, sd, 0.0, smax)),
        }
        for kind, (n, query) in queries.items():
            if n == 0:
                continue
            best = fastest_alternating({k: partial(query, k) for k in runs}, repeats)
            rows.append({"scene": name, "rays": kind, "n": int(n),
                         "ns": {k: best[k] / n * 1e9 for k in runs},
                         "morton_over_scene": {c: best[f"{c}/scene"] / best[f"{c}/morton"]
                                               for c in COPIES if f"{c}/morton" in best},
                         "auto_took": {c: runs[f"{c}/auto"][1].stats["order"] for c in COPIES if f"{c}/auto" in runs}})
    return rows


def report(rows: list[dict]) -> str:
    labels = list(rows[0]["ns"]) if rows else []
    gains = list(rows[0]["morton_over_scene"]) if rows else []
    took = list(rows[0]["auto_took"]) if rows else []
    out = ["| scene | rays | count | " + " | ".join(f"ns / ray, {k}" for k in labels)
           + "".join(f" | Morton over scene order, {c}" for c in gains)
           + "".join(f" | auto took, {c}" for c in took) + " |",
           "| --- " * (3 + len(labels) + len(gains) + len(took)) + "|"]
    out += [f"| {r['scene']} | {r['rays']} | {r['n']:,} | " + " | ".join(f"{r['ns'][k]:.0f}" for k in labels)
            + "".join(f" | {r['morton_over_scene'][c]:.3f}x" for c in gains)
            + "".join(f" | {r['auto_took'][c]}" for c in took) + " |"
            for r in rows]
    return "\n".join(out)


def main(argv=None) -> int:
    from core.bench.primary import scenes_main

    return scenes_main(argv, "python -m core.bench.order", __doc__, scene_rows, report, size=384, repeats=7)


if __name__ == "__main__":
    sys.exit(main())
