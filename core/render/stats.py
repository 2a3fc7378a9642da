"""Ray statistics of a render: exact integer counts, summable over tiles.

A render's raw counts are one int64 vector (``NCOUNTS``,): the ray counts
``RAY_NAMES`` in slots ``[0, NRAYS)`` followed by the accel counters of
core.accel.layout (``STAT_*``) in slots ``[NRAYS, NRAYS + NSTATS)``.
``stats_dict`` turns it into the dict that the CLI writes and the service
returns::

    {"rays":  {"eye", "eye_hits", "shadow", "shadow_blocked", "reflected",
               "reflected_hits", "refracted", "refracted_hits", "total"},
     "tests": {"intersections", "triangle", "sphere", "cone",
               "traversal_steps", "empty_steps", "grid_entries"},
     "per_ray": {"N_IT", "N_TS", "N_BIT"}}

A sampled render (``samples`` > 1 or ``sampling="adaptive"``,
core.render.sampling) adds a ``sampling`` block: ``mode`` ("samples" or
"adaptive"), ``samples`` (per pixel, "samples" mode only) and the counts
``SAMPLING_COUNTS`` (lattice points the tile owns, points traced, primitive-id
queries), which ``merge_stats`` sums like the others.

``per_ray`` holds Havran's averages over all rays of the render (eye, shadow,
reflected, refracted): intersection tests, traversal steps and grids entered
per ray.  Every count is independent of the tiling; the ``rays`` counts are
also independent of the acceleration structure.
"""

from __future__ import annotations

import numpy as np

from core.accel.layout import (
    NSTATS, STAT_EMPTY, STAT_GRID_ENTRIES, STAT_STEPS, STAT_TESTS_CONE,
    STAT_TESTS_SPHERE, STAT_TESTS_TRI,
)

RAY_NAMES = (
    "eye", "eye_hits", "shadow", "shadow_blocked",
    "reflected", "reflected_hits", "refracted", "refracted_hits",
)
R_EYE, R_EYE_HITS, R_SHADOW, R_SHADOW_BLOCKED, R_REFL, R_REFL_HITS, R_REFR, R_REFR_HITS = range(8)
NRAYS = len(RAY_NAMES)
NCOUNTS = NRAYS + NSTATS
#: counters of the ``sampling`` stats block that add up over tiles
SAMPLING_COUNTS = ("lattice_points", "traced_points", "id_queries")

_TESTS = (
    ("triangle", STAT_TESTS_TRI), ("sphere", STAT_TESTS_SPHERE), ("cone", STAT_TESTS_CONE),
    ("traversal_steps", STAT_STEPS), ("empty_steps", STAT_EMPTY), ("grid_entries", STAT_GRID_ENTRIES),
)


def stats_dict(counts: np.ndarray) -> dict:
    """The stats dict of raw counts, int64 (NCOUNTS,)."""
    c = [int(v) for v in np.asarray(counts, dtype=np.int64).reshape(NCOUNTS)]
    rays = {name: c[k] for k, name in enumerate(RAY_NAMES)}
    rays["total"] = rays["eye"] + rays["shadow"] + rays["reflected"] + rays["refracted"]
    tests = {name: c[NRAYS + slot] for name, slot in _TESTS}
    tests = {"intersections": tests["triangle"] + tests["sphere"] + tests["cone"], **tests}
    return _with_averages({"rays": rays, "tests": tests})


def empty_stats() -> dict:
    """The stats of rendering nothing (the identity of ``merge_stats``)."""
    return stats_dict(np.zeros(NCOUNTS, np.int64))


def merge_stats(a: dict, b: dict) -> dict:
    """The stats of two disjoint renders (tiles) together: counts summed,
    per-ray averages recomputed, ``sampling`` blocks merged by
    ``merge_sampling`` (kept when only one side has one, as when merging into
    ``empty_stats()``).  Neither argument is modified."""
    out = {}
    for group in ("rays", "tests"):
        ga, gb = a[group], b[group]
        if set(ga) != set(gb):
            raise ValueError(f"merge_stats: the {group!r} groups have different keys")
        out[group] = {k: int(ga[k]) + int(gb[k]) for k in ga}
    out = _with_averages(out)
    sampling = merge_sampling(a.get("sampling"), b.get("sampling"))
    if sampling is not None:
        out["sampling"] = sampling
    return out


def merge_sampling(a: dict | None, b: dict | None) -> dict | None:
    """The ``sampling`` blocks of two tiles together: ``SAMPLING_COUNTS``
    summed, ``mode`` and ``samples`` kept (they must agree: tiles of one render
    share their options).  None stands for a tile without sampling."""
    if a is None or b is None:
        return None if a is None and b is None else dict(a if b is None else b)
    for k in ("mode", "samples"):
        if a.get(k) != b.get(k):
            raise ValueError(f"merge_stats: sampling blocks of different {k} ({a.get(k)!r}, {b.get(k)!r})")
    out = dict(a)
    for k in SAMPLING_COUNTS:
        out[k] = int(a.get(k, 0)) + int(b.get(k, 0))
    return out


def _with_averages(stats: dict) -> dict:
    n = stats["rays"]["total"]
    t = stats["tests"]

    def avg(x: int) -> float:
        return float(x) / n if n else 0.0

    stats["per_ray"] = {
        "N_IT": avg(t["intersections"]),
        "N_TS": avg(t["traversal_steps"]),
        "N_BIT": avg(t["grid_entries"]),
    }
    return stats
