"""Parallel efficiency: how much faster a render or a ray batch runs on N
threads than on one, on this machine.

``python -m core.bench.parallel [--dir ../shared/spd] [--threads N] [--repeats 5] [--rays 1000000] [--json FILE]``

For every SPD file found (its own 512 x 512 view, ``center`` and ``corners``
sampling, depth 5) the whole render (``render_image``, what ``adagrid render``
times as ``trace_s``) is timed on 1 thread and on N (default: every CPU numba
has) after a warm-up that compiles, in ``repeats`` pairs.  A pair runs 1 and
N threads alternately ``BEST_OF`` times each and takes each side's fastest
run: a virtual machine's slow spells (one vCPU lost for a moment, which halves
a 2-thread run or doubles a 1-thread one) then spoil a pair only if they last
through all of its runs.  The speedup of a pair is t(1) / t(N); the table
gives the median over pairs, with efficiency = speedup / N, and every pair.  ``intersect`` and ``occluded`` are timed the same
way on ``--rays`` eye rays of the teapot's view.  Accel builds are
outside every timing.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from pathlib import Path

SAMPLINGS = ("center", "corners")


#: Runs of each side of a pair, alternating; a side's time is its fastest.
BEST_OF = 3


def paired_speedups(run, threads: int, repeats: int) -> list[tuple[float, float]]:
    """(t(1), t(threads)) of ``run()`` for ``repeats`` pairs (module doc)."""
    from core.bench.timing import best_of_alternating, seconds
    from core.render.tiles import num_threads

    def on(n):
        def once():
            with num_threads(n):
                return seconds(run)[0]
        return once

    rounds = best_of_alternating({n: on(n) for n in (1, threads)}, repeats, BEST_OF)
    return [(took[1], took[threads]) for took in rounds]


def speedup_row(what: str, pairs: list[tuple[float, float]], threads: int) -> dict:
    """A table row from (t(1), t(N)) pairs: the median speedup, and "best",
    the fastest 1-thread run over the fastest N-thread run of all pairs (what
    the machine can do when nothing takes a core away)."""
    ratios = [a / b for a, b in pairs]
    median = statistics.median(ratios)
    best = min(a for a, _ in pairs) / min(b for _, b in pairs)
    return {"what": what, "threads": threads, "speedup": median, "efficiency": median / threads,
            "best": best, "pairs": [round(r, 3) for r in ratios]}


#: ``--sampled`` rows: (label, RenderOptions fields) of the sampled renders,
#: which trace tile by tile (core.render.tiles._sampled_tiles).
SAMPLED = (("4 samples", {"sampling": "corners", "samples": 4}), ("adaptive", {"sampling": "adaptive"}))


def render_rows(name: str, scene, accel, threads: int, repeats: int, sampled: bool = False) -> list[dict]:
    """One row per sampling: the whole render of the scene's own view (and,
    with ``sampled``, one per SAMPLED mode)."""
    from core.render.options import RenderOptions
    from core.render.tiles import render_image, scene_camera

    rows = []
    camera = scene_camera(scene)
    modes = [(sampling, {"sampling": sampling}) for sampling in SAMPLINGS] + (list(SAMPLED) if sampled else [])
    for label, fields in modes:
        opts = RenderOptions(**fields)
        render_image(scene, accel, camera.with_size(16, 16), opts)  # compile / load the kernels
        ratios = paired_speedups(lambda: render_image(scene, accel, camera, opts), threads, repeats)
        rows.append(speedup_row(f"render {name} {camera.width}x{camera.height} {label}", ratios, threads))
    return rows


def query_rows(scene, accel, n_rays: int, threads: int, repeats: int) -> list[dict]:
    """intersect and occluded on n_rays eye rays of the scene's view (a square
    lattice of about n_rays points)."""
    from core.accel.query import intersect, occluded
    from core.render.camera import eye_rays
    from core.render.tiles import scene_camera

    side = max(2, int(math.isqrt(n_rays)))
    o, d, tmin = eye_rays(scene_camera(scene).with_size(side, side), "center")
    intersect(scene, accel, o[:64], d[:64], tmin[:64])
    occluded(scene, accel, o[:64], d[:64], tmin[:64])
    return [
        speedup_row(f"intersect {len(o):,} rays", paired_speedups(lambda: intersect(scene, accel, o, d, tmin), threads, repeats), threads),
        speedup_row(f"occluded {len(o):,} rays", paired_speedups(lambda: occluded(scene, accel, o, d, tmin), threads, repeats), threads),
    ]


def bench_section(loaded: dict, size: int, repeats: int) -> dict:
    """``adagrid bench``'s parallel-efficiency rows: each bench scene's corners
    render at ``size`` pixels, 1 thread against all of numba's; ``{"rows"}``,
    or ``{"skipped": why}`` on a machine that gives numba one thread."""
    import numba

    from core.render.options import RenderOptions
    from core.render.tiles import render_image, scene_camera

    threads = numba.config.NUMBA_NUM_THREADS
    if threads < 2:
        return {"skipped": "numba has one thread on this machine"}
    rows = []
    opts = RenderOptions(sampling="corners")
    for name, (scene, accel) in loaded.items():
        camera = scene_camera(scene).with_size(size, size)
        render_image(scene, accel, camera.with_size(16, 16), opts)
        ratios = paired_speedups(lambda: render_image(scene, accel, camera, opts), threads, repeats)
        rows.append(speedup_row(f"render {name} {size}x{size} corners", ratios, threads))
    return {"rows": rows}


def speedup_table(rows: list[dict]) -> str:
    out = ["| work | threads | speedup (median) | efficiency | best | pairs |", "| --- | --- | --- | --- | --- | --- |"]
    out += [f"| {r['what']} | {r['threads']} | {r['speedup']:.2f}x | {r['efficiency']:.2f} | {r['best']:.2f}x | "
            + ", ".join(f"{p:.2f}" for p in r["pairs"]) + " |" for r in rows]
    return "\n".join(out)


def main(argv=None) -> int:
    import numba

    from core.bench.spd import add_scene_arguments, each_scene

    ap = argparse.ArgumentParser(prog="python -m core.bench.parallel", description=__doc__.split("\n\n")[0])
    add_scene_arguments(ap)
    ap.add_argument("--threads", type=int, default=numba.config.NUMBA_NUM_THREADS,
                    help="threads to compare with one (default: every CPU numba has)")
    ap.add_argument("--repeats", type=int, default=5, help="alternating 1-thread / N-thread pairs (default 5)")
    ap.add_argument("--rays", type=int, default=1_000_000, help="rays of the intersect/occluded batches (default 1e6)")
    ap.add_argument("--json", default=None, metavar="FILE", help="also write the rows as JSON")
    ap.add_argument("--sampled", action="store_true", help="also the sampled renders (4 samples, adaptive)")
    args = ap.parse_args(argv)
    if args.threads < 2:
        print("parallel: this machine gives numba one thread; nothing to compare", file=sys.stderr)
        return 2
    rows, queried = [], False
    for name, scene, accel in each_scene(args):
        rows += render_rows(name, scene, accel, args.threads, args.repeats, args.sampled)
        if name == "teapot":  # the batch queries on the teapot's view
            rows += query_rows(scene, accel, args.rays, args.threads, args.repeats)
            queried = True
    if not queried:
        print("parallel: no teapot.nff, so no intersect/occluded rows", file=sys.stderr)
    print(speedup_table(rows))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
