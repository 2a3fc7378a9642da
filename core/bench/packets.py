"""Packets against single rays: the same coherent rays both ways, side by side.

    python -m core.bench.packets SCENE [SCENE ...] [--accel adaptive] [--size 384] [--repeats 7]

For each scene, the eye rays of its view (``size`` x ``size`` in 8 x 8 tile
order, core.bench.compare.primary_rays) and the shadow rays from their hits
to every light (core.bench.compare.shadow_rays) are traced on 1 thread by
``intersect_prims`` / ``occluded`` with ``packets=True`` and with
``packets=False``, in alternating rounds (the fastest of ``repeats`` kept,
compile apart).  The answers must be equal, else it stops.  Each row gives
both times per ray, their ratio (rays over packets: above 1 the packets are
faster), and per ray the tests both ways and the voxels the packets visited
as packets (STAT_PACKET_STEPS per lane: 0 where every grid was too fine for
them and their lanes walked alone, core.accel._packet._too_fine).
"""

from __future__ import annotations

import sys

import numpy as np

from core.errors import AdagridError


def scene_rows(name: str, scene, accel_kind: str = "adaptive", size: int = 384, repeats: int = 7) -> list[dict]:
    """Two rows, eye and shadow: {scene, rays, kind, n, ray_ns, packet_ns,
    speedup, ray_tests, packet_tests, packet_voxels} (counts per ray)."""
    from core.accel.factory import build_accel
    from core.accel.layout import NSTATS, STAT_PACKET_STEPS, STAT_TESTS_CONE, STAT_TESTS_SPHERE, STAT_TESTS_TRI
    from core.accel.query import intersect_prims, occluded
    from core.bench.compare import primary_rays, shadow_rays
    from core.bench.timing import fastest_alternating
    from core.render.tiles import num_threads, scene_camera

    accel = build_accel(scene, accel_kind)
    o, d = primary_rays(scene_camera(scene).with_size(size, size))
    rows = []
    with num_threads(1):
        t, _ = intersect_prims(scene, accel, o, d)
        so, sd, smax = shadow_rays(scene, o, d, t)
        queries = {
            "eye": (len(o), lambda packets, c=None: intersect_prims(scene, accel, o, d, counters=c, packets=packets)),
            "shadow": (len(so), lambda packets, c=None: occluded(scene, accel, so, sd, 0.0, smax, counters=c,
                                                                packets=packets)),
        }
        for kind, (n, query) in queries.items():
            if n == 0:
                continue
            counts = {}
            answers = {}
            for packets in (False, True):
                c = np.zeros(NSTATS, np.int64)
                answers[packets] = query(packets, c)  # also compiles
                counts[packets] = c
            single, packed = answers[False], answers[True]
            if kind == "shadow":
                single, packed = (single,), (packed,)
            if not all(np.array_equal(a, b) for a, b in zip(single, packed)):
                raise AdagridError(f"core.bench.packets: {name} {kind} rays: packets and single rays disagree")
            best = fastest_alternating({packets: (lambda packets=packets: query(packets)) for packets in (False, True)},
                                       repeats)
            tests = {k: float(c[STAT_TESTS_TRI] + c[STAT_TESTS_SPHERE] + c[STAT_TESTS_CONE]) / n for k, c in counts.items()}
            rows.append({"scene": name, "rays": kind, "n": int(n),
                         "ray_ns": best[False] / n * 1e9, "packet_ns": best[True] / n * 1e9,
                         "speedup": best[False] / best[True],
                         "ray_tests": tests[False], "packet_tests": tests[True],
                         "packet_voxels": float(counts[True][STAT_PACKET_STEPS]) / n})
    return rows


def report(rows: list[dict]) -> str:
    out = ["| scene | rays | count | ns / ray, single | ns / ray, packets | packets' speed-up | tests, single | "
           "tests, packets | packet voxels / ray |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    out += [f"| {r['scene']} | {r['rays']} | {r['n']:,} | {r['ray_ns']:.0f} | {r['packet_ns']:.0f} | "
            f"{r['speedup']:.3f}x | {r['ray_tests']:.2f} | {r['packet_tests']:.2f} | {r['packet_voxels']:.2f} |"
            for r in rows]
    return "\n".join(out)


def main(argv=None) -> int:
    from core.bench.primary import scenes_main

    return scenes_main(argv, "python -m core.bench.packets", __doc__, scene_rows, report, size=384, repeats=7)

if __name__ == "__main__":
    sys.exit(main())
