"""Where an eye ray's time goes in the adaptive grids: a fitted cost model.

    python -m core.bench.costs [--dir ../shared/spd] [--scenes tetra,teapot,mount,gears] [--size 384] [--repeats 5]

For each SPD file, the eye rays through the pixel centres of its own view
(``size`` x ``size``, tile order: core.bench.compare.primary_rays) are traced
on 1 thread through adaptive grids built with each parameter set of
CONFIGS (the paper's, and variants that trade tests for voxel steps and
grid entries).  Each row gives the time per ray (the fastest of ``repeats``
alternating rounds, compile apart) and the counts per ray (tests, voxel
steps, grid entries, root included).  A least-squares fit over every row,

    ns per ray = a(scene) + b tests + c steps + d entries,

then says what one test, one voxel step and one grid entry cost, and what is
left per ray (a(scene): the query's set-up, the root box, the result), with
the fit's rms residual.  The counts are exact; the fit is only as good as
its residual says.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

#: Adaptive-grid parameter sets of the fit (core.accel.adaptive): the
#: paper's, then fewer or more primitives per leaf voxel, more levels, finer
#: and coarser grids.
CONFIGS = (
    {}, {"max_objects": 4}, {"max_objects": 2, "max_levels": 2}, {"density": 4},
    {"density": 8, "max_objects": 4}, {"max_objects": 24}, {"density": 0.25}, {"max_levels": 0},
)


def scene_rows(name: str, scene, size: int, repeats: int) -> list[dict]:
    """One row per CONFIGS entry for ``scene``'s eye rays."""
    from core.accel.factory import build_accel
    from core.accel.layout import NSTATS, STAT_GRID_ENTRIES, STAT_STEPS, STAT_TESTS_CONE, STAT_TESTS_SPHERE, STAT_TESTS_TRI
    from core.accel.query import intersect_prims
    from core.bench.compare import primary_rays
    from core.bench.timing import fastest_alternating
    from core.render.tiles import num_threads, scene_camera

    o, d = primary_rays(scene_camera(scene).with_size(size, size))
    accels = [build_accel(scene, "adaptive", **params) for params in CONFIGS]
    rows = []
    with num_threads(1):
        for accel in accels:
            intersect_prims(scene, accel, o[:64], d[:64])  # compile / load the kernel
        best = fastest_alternating({k: (lambda a=a: intersect_prims(scene, a, o, d)) for k, a in enumerate(accels)},
                                   repeats)
        for k, (params, accel) in enumerate(zip(CONFIGS, accels)):
            c = np.zeros(NSTATS, np.int64)
            intersect_prims(scene, accel, o, d, counters=c)
            n = len(o)
            rows.append({"scene": name, "params": params, "ns": best[k] / n * 1e9,
                         "tests": float(c[STAT_TESTS_TRI] + c[STAT_TESTS_SPHERE] + c[STAT_TESTS_CONE]) / n,
                         "steps": float(c[STAT_STEPS]) / n, "entries": float(c[STAT_GRID_ENTRIES]) / n})
    return rows


def fit(rows: list[dict]) -> dict:
    """The least-squares costs of ``rows``: {"per_scene": {scene: ns},
    "test", "step", "entry": ns each, "rms", "max": residuals in ns}."""
    scenes = sorted({r["scene"] for r in rows})
    x = np.array([[float(r["scene"] == s) for s in scenes] + [r["tests"], r["steps"], r["entries"]] for r in rows])
    y = np.array([r["ns"] for r in rows])
    coef, *_ = np.linalg.lstsq(x, y, rcond=None)
    resid = x @ coef - y
    k = len(scenes)
    return {"per_scene": dict(zip(scenes, (float(v) for v in coef[:k]))), "test": float(coef[k]),
            "step": float(coef[k + 1]), "entry": float(coef[k + 2]),
            "rms": float(np.sqrt(np.mean(resid ** 2))), "max": float(np.max(np.abs(resid)))}


def report(rows: list[dict], costs: dict) -> str:
    out = ["| scene | parameters | ns / ray | tests | voxel steps | grid entries |", "| --- | --- | --- | --- | --- | --- |"]
    out += [f"| {r['scene']} | {json.dumps(r['params']) if r['params'] else 'paper'} | {r['ns']:.0f} | {r['tests']:.1f} | "
            f"{r['steps']:.1f} | {r['entries']:.2f} |" for r in rows]
    per = ", ".join(f"{s} {v:.0f}" for s, v in costs["per_scene"].items())
    out += ["", f"Fit: {costs['test']:.1f} ns a test, {costs['step']:.1f} ns a voxel step, {costs['entry']:.1f} ns a grid "
            f"entry, and per ray {per} ns; residual rms {costs['rms']:.1f} ns, max {costs['max']:.1f} ns."]
    return "\n".join(out)


def main(argv=None) -> int:
    from core.bench.spd import add_scene_arguments, each_scene

    ap = argparse.ArgumentParser(prog="python -m core.bench.costs", description=__doc__.split("\n\n")[0])
    add_scene_arguments(ap)
    ap.add_argument("--size", type=int, default=384, help="eye rays per side (default 384)")
    ap.add_argument("--repeats", type=int, default=5, help="alternating rounds, the fastest kept (default 5)")
    args = ap.parse_args(argv)
    if args.scenes is None:
        args.scenes = "tetra,teapot,mount,gears"
    rows = []
    for name, scene, _ in each_scene(args):
        rows += scene_rows(name, scene, args.size, args.repeats)
    print(report(rows, fit(rows)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
