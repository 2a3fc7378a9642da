"""How every benchmark times its work: one clock, one repeat loop, one
summary, one compile step.

- ``seconds(fn)``: ``(seconds, result)`` of one call of ``fn()`` on
  ``time.perf_counter``: the clock of every figure a benchmark reports.
- ``run_times(fn, repeats)``: the seconds of ``repeats`` calls (at least one)
  and the last result; ``timed`` adds the summary (``summary``: median, min,
  max); ``median_time`` the median alone.
- ``best_of_alternating(runs, rounds, best_of)``: the paired measurements of
  the parallel-efficiency benches (core.bench.parallel, service.bench): in each
  round every side runs ``best_of`` times, the sides alternating, and keeps
  its fastest.
- ``compile_seconds(kinds)``: compile (or load from numba's cache) the kernels
  before any figure is timed, and say how long it took.

The benchmarks beside the service and the worker (service.bench,
worker.bench), which must import those packages, time with these too.
"""

from __future__ import annotations

import math
import statistics
import time

#: The accels whose builders ``compile_seconds`` warms by default.
COMPILE_KINDS = ("brute", "regular", "adaptive", "bvh")


def seconds(fn) -> tuple[float, object]:
    """``(seconds, result)`` of one call of ``fn()``."""
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def run_times(fn, repeats: int) -> tuple[list[float], object]:
    """The seconds of each of ``repeats`` calls of ``fn()`` (at least one),
    and the last call's result."""
    times, out = [], None
    for _ in range(max(1, int(repeats))):
        took, out = seconds(fn)
        times.append(took)
    return times, out


def summary(times) -> dict:
    """``{"median", "min", "max"}`` of a list of seconds."""
    return {"median": statistics.median(times), "min": min(times), "max": max(times)}


def timed(fn, repeats: int) -> tuple[dict, object]:
    """Run ``fn`` ``repeats`` times (at least once); returns ({"median",
    "min", "max"} seconds, the last result)."""
    times, out = run_times(fn, repeats)
    return summary(times), out


def median_time(fn, repeats: int) -> tuple[float, object]:
    """``(median seconds, last result)`` of ``repeats`` calls of ``fn()`` (at least one)."""
    times, out = run_times(fn, repeats)
    return statistics.median(times), out


def best_of_alternating(runs: dict, rounds: int, best_of: int) -> list[dict]:
    """``rounds`` rounds of ``runs`` (key -> a function that runs once and
    returns the seconds it took: ``seconds`` of the work, or a time the work
    measured itself): in each round every function is called ``best_of``
    times, one after the other in turn, and keeps its fastest.  A slow spell
    of a shared machine then spoils a round only if it lasts through all of
    its runs.  Returns one ``{key: fastest seconds}`` per round."""
    out = []
    for _ in range(rounds):
        took = dict.fromkeys(runs, math.inf)
        for _ in range(best_of):
            for key, run in runs.items():
                took[key] = min(took[key], run())
        out.append(took)
    return out


def fastest_alternating(work: dict, rounds: int) -> dict:
    """key -> the fastest seconds of ``work[key]()`` over ``rounds`` rounds
    that call every piece of work once each, in turn (``best_of_alternating``):
    the same work measured side by side."""
    runs = {key: (lambda fn=fn: seconds(fn)[0]) for key, fn in work.items()}
    took = best_of_alternating(runs, rounds, 1)
    return {key: min(r[key] for r in took) for key in runs}


def compile_seconds(kinds=COMPILE_KINDS) -> dict:
    """kind -> seconds to compile (or load from numba's cache) its builder,
    the render kernel and the query kernels, on a tiny scene; run before any
    timing so that no figure includes compilation."""
    from core.accel.query import intersect_prims, occluded
    from core.accel.factory import build_accel
    from core.render.camera import eye_rays
    from core.render.tiles import scene_camera, warm_up
    from core.scene.generators import generate

    tiny = generate("tetra", 2)
    o, d, tmin = eye_rays(scene_camera(tiny).with_size(4, 4))

    def warm(kind):
        warm_up(kind)
        s = build_accel(tiny, kind)
        intersect_prims(tiny, s, o, d, tmin)
        occluded(tiny, s, o, d, tmin, 1.0)

    return {kind: seconds(lambda: warm(kind))[0] for kind in kinds}
