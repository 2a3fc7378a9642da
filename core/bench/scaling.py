"""Scaling study (issue 6): build time, memory and primary-ray throughput of
the regular grid, adaptive grids and the BVH as scenes grow from about 1k to
1M primitives, and the fitted growth exponents.

Families (core.scene.generators): ``sphereflake`` levels 2..6 (91 to 597,871
spheres, plus the ground), ``teapot`` tessellations 4..125 (about 1.3k to 1M
triangles); ``huge`` adds the teapot at about 10M triangles (full runs only,
on request: it needs several GB).  Each point traces the scene camera's eye
rays of a ``size`` x ``size`` image.

A growth exponent k is the slope of the least-squares line through
(log n, log y): y ~ n^k, for y the build seconds and the seconds per ray.
"""

from __future__ import annotations

import numpy as np

from core.accel.query import intersect_prims
from core.accel.factory import build_accel
from core.bench.compare import PAPER, primary_rays
from core.bench.embree import rate
from core.bench.timing import timed
from core.render.tiles import scene_camera

#: family -> (generator name, sizes of the full run, sizes of --quick)
FAMILIES = {
    "sphereflake": ("sphereflake", (2, 3, 4, 5, 6), (2, 3, 4)),
    "teapot": ("teapot", (4, 8, 16, 32, 64, 125), (4, 8, 16)),
}
HUGE_TEAPOT = 395  #: teapot tessellation of about 10M triangles (64 * 395^2)
#: (label, kind, params) of the accels followed.  The regular grid is
#: Woo's per-axis resolution at density 1: the n^(1/3) cube is hopeless on
#: the sphereflake (see the comparators table), and its curve would say only that.
ACCELS = (
    ("regular_axis_1", "regular", {"resolution": "axis", "density": 1.0}),
    ("adaptive", "adaptive", dict(PAPER)),
    ("bvh", "bvh", {}),
)


def fit_exponent(n, y) -> float | None:
    """Slope k of the least-squares line through (log n, log y); None with
    fewer than two distinct n or any y <= 0."""
    n = np.asarray(n, np.float64)
    y = np.asarray(y, np.float64)
    if len(np.unique(n)) < 2 or np.any(y <= 0) or np.any(n <= 0):
        return None
    return float(np.polyfit(np.log(n), np.log(y), 1)[0])


def scaling_sizes(quick: bool, huge: bool = False) -> dict:
    """family -> sizes the run covers, each checked against its generator's
    range up front (an AdagridError now, not after the rest of the bench)."""
    from core.scene.generators import check_size

    out = {fam: (q if quick else full) for fam, (_, full, q) in FAMILIES.items()}
    if huge and not quick:
        out["teapot"] = tuple(out["teapot"]) + (HUGE_TEAPOT,)
    for fam, sizes in out.items():
        for size in sizes:
            check_size(FAMILIES[fam][0], size)
    return out


def run_scaling(sizes: dict, *, size: int = 128, repeats: int = 3, accels=ACCELS, progress=None) -> dict:
    """Measure every accel on every (family, size) of ``sizes``.

    Returns {"image": [size, size], "points": [{family, size, label, n_prims,
    build_s (timing), memory_bytes, rays, mrays_s (rate), us_per_ray}],
    "fits": [{family, label, build_exponent, ray_exponent, points}]}."""
    from core.scene.generators import generate

    points = []
    for family, levels in sizes.items():
        gen = FAMILIES[family][0]
        for level in levels:
            scene = generate(gen, level)
            po, pd = primary_rays(scene_camera(scene).with_size(size, size))
            for label, kind, params in accels:
                build_t, s = timed(lambda: build_accel(scene, kind, **params), repeats)
                intersect_prims(scene, s, po[:64], pd[:64])
                tm, _ = timed(lambda: intersect_prims(scene, s, po, pd), repeats)
                points.append({
                    "family": family, "size": level, "label": label, "n_prims": int(scene.n_prims),
                    "build_s": build_t, "memory_bytes": int(s.nbytes), "rays": int(len(po)),
                    "mrays_s": rate(len(po), tm), "us_per_ray": 1e6 * tm["median"] / len(po),
                })
                if progress is not None:
                    progress.step(f"scaling {family}-{level} ({scene.n_prims:,}) {label}: "
                                  f"build {build_t['median']:.3f} s, {points[-1]['mrays_s']['median']:.2f} Mrays/s")
            del scene
    return {"image": [size, size], "points": points, "fits": fits(points)}


def fits(points: list[dict]) -> list[dict]:
    """Growth exponents per (family, accel) of scaling points."""
    out = []
    keys = sorted({(p["family"], p["label"]) for p in points})
    for family, label in keys:
        ps = [p for p in points if p["family"] == family and p["label"] == label]
        n = [p["n_prims"] for p in ps]
        out.append({
            "family": family, "label": label, "points": len(ps),
            "build_exponent": fit_exponent(n, [p["build_s"]["median"] for p in ps]),
            "ray_exponent": fit_exponent(n, [p["us_per_ray"] for p in ps]),
        })
    return out
