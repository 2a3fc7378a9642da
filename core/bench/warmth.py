"""How much of an eye ray's time is memory: the same work from warm and from cold caches.

    python -m core.bench.warmth SCENE [SCENE ...] [--accel adaptive] [--size 256] [--rays 65536] [--repeats 5]

The eye rays of each scene's own view that hit something (``size`` x
``size``, tile order: core.bench.compare.primary_rays) are traced on 1
thread in four batches of about ``rays`` rays:

- ``warm 64`` and ``warm 1024``: 64 or 1,024 distinct rays, drawn at random,
  repeated until the batch is full, so their data stays in the caches;
- ``image order``: every hitting ray once, in tile order, where neighbouring
  rays share what they read;
- ``random order``: the same rays shuffled, so nothing is shared.

Each row gives the time per ray (the fastest of ``repeats`` alternating
rounds, compile apart) and the counts per ray.  The two full rows trace the
same rays, so their counts are equal; the warm rows' come from their draws.
Where counts are alike and times are not, the difference is waiting on memory
(benchmarks/PAPER_TABLES.md, "Large scenes wait on memory").
"""

from __future__ import annotations

import sys

import numpy as np

#: Distinct rays of the warm batches.
WARM = (64, 1024)


def scene_rows(name: str, scene, accel_kind: str = "adaptive", size: int = 256, rays: int = 65536,
               repeats: int = 5, seed: int = 0) -> list[dict]:
    """The four rows (module doc) for ``scene``: {scene, batch, distinct, rays,
    ns, tests, steps, entries} (counts per ray)."""
    from core.accel.factory import build_accel
    from core.accel.layout import NSTATS, STAT_GRID_ENTRIES, STAT_STEPS, STAT_TESTS_CONE, STAT_TESTS_SPHERE, STAT_TESTS_TRI
    from core.accel.query import intersect_prims
    from core.bench.compare import primary_rays
    from core.bench.timing import fastest_alternating
    from core.render.tiles import num_threads, scene_camera

    o, d = primary_rays(scene_camera(scene).with_size(size, size))
    accel = build_accel(scene, accel_kind)
    with num_threads(1):
        _, p = intersect_prims(scene, accel, o, d)
        hit = np.flatnonzero(p >= 0)
        rng = np.random.default_rng(seed)
        batches = []
        for k in WARM:
            if k < len(hit):
                pick = rng.choice(hit, k, replace=False)
                batches.append((f"warm {k}", k, np.resize(pick, max(rays, k))))
        batches.append(("image order", len(hit), hit))
        batches.append(("random order", len(hit), rng.permutation(hit)))
        data = [(label, k, np.ascontiguousarray(o[ix]), np.ascontiguousarray(d[ix])) for label, k, ix in batches]
        best = fastest_alternating({j: (lambda bo=bo, bd=bd: intersect_prims(scene, accel, bo, bd))
                                    for j, (_, _, bo, bd) in enumerate(data)}, repeats)
        rows = []
        for j, (label, k, bo, bd) in enumerate(data):
            c = np.zeros(NSTATS, np.int64)
            intersect_prims(scene, accel, bo, bd, counters=c)
            n = max(len(bo), 1)
            rows.append({"scene": name, "batch": label, "distinct": int(k), "rays": int(len(bo)),
                         "ns": best[j] / n * 1e9,
                         "tests": float(c[STAT_TESTS_TRI] + c[STAT_TESTS_SPHERE] + c[STAT_TESTS_CONE]) / n,
                         "steps": float(c[STAT_STEPS]) / n, "entries": float(c[STAT_GRID_ENTRIES]) / n})
    return rows


def report(rows: list[dict]) -> str:
    out = ["| scene | batch | distinct rays | ns / ray | tests | voxel steps | grid entries |",
           "| --- | --- | --- | --- | --- | --- | --- |"]
    out += [f"| {r['scene']} | {r['batch']} | {r['distinct']:,} | {r['ns']:.0f} | {r['tests']:.2f} | "
            f"{r['steps']:.2f} | {r['entries']:.2f} |" for r in rows]
    return "\n".join(out)


def main(argv=None) -> int:
    from core.bench.primary import scenes_main

    return scenes_main(argv, "python -m core.bench.warmth", __doc__, scene_rows, report, size=256, repeats=5,
                       extra=[("--rays", int, 65536, "rays of a warm batch")])

if __name__ == "__main__":
    sys.exit(main())
