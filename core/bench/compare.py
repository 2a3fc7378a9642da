"""The comparators table (issue 6): every accel, and Embree where it
applies, measured in one run on the same rays of each scene.

Per scene the rays are fixed once:

- primary: the camera's eye rays through the pixel centres of a ``size`` x
  ``size`` image in 8 x 8 tiles (``tile_order``), each origin moved to its ray's tmin (the hither plane) so
  that every tracer, Embree included, traces from tnear 0;
- shadow: from each primary hit point (found by an exact accel) towards
  each light, origin pushed ``SHADOW_EPS`` of the way along (no self hits),
  tmax the rest of the way to the light; light by light, each in the
  primary rays' order.

Every accel (``COMPARATORS``; the tuned adaptive settings from a small
sweep, ``sweep_tuned``) is built ``repeats`` times and traces the primary
and shadow rays ``repeats`` times, in rounds that trace every accel once
(``measure_accels``); each figure is the median with min and max.  The whole Whitted render (SPD shading, depth 5) of a ``render_size``
image is timed the same way (core.bench.timing).  Kernel compile time is
measured apart, first (``core.bench.timing.compile_seconds``), and never
enters a figure.  Exactness: a sample of the primary and shadow rays is
traced by brute force and every accel must give the same (t,
primitive) and the same occlusion, bit for bit; the count of rays that
differ is in the table (it must be 0).
"""

from __future__ import annotations

import math

import numpy as np

from core.accel.layout import NSTATS, STAT_STEPS, STAT_TESTS_CONE, STAT_TESTS_SPHERE, STAT_TESTS_TRI
from core.accel.query import intersect_prims, occluded
from core.accel.factory import build_accel
from core.bench.embree import embree_row, embree_status, is_triangle_scene, rate
from core.bench.timing import seconds, summary, timed
from core.render.camera import eye_rays
from core.render.options import RenderOptions
from core.render.tiles import render_image, scene_camera

#: Accel label of the baseline of the ``vs_regular`` ratio.
BASELINE = "regular_cubic"
#: The paper's adaptive-grid settings (Klimaszewski & Sederberg 1997).
PAPER = {"f": 2.0, "m": 0.1, "max_objects": 12, "max_levels": 1}
#: Tuned adaptive settings used when no sweep runs (``--no-sweep``): the
#: winner of ``sweep_tuned`` on the SPD scenes (see benchmarks/RESULTS.md).
TUNED = {"f": 2.0, "m": 0.1, "max_objects": 12, "max_levels": 2, "density": 4.0}
#: The sweep for the tuned settings: f x max_levels x density over PAPER.
SWEEP = tuple(
    {**PAPER, "f": f, "max_levels": lv, "density": dens}
    for f in (1.5, 2.0) for lv in (1, 2, 3) for dens in (1.0, 2.0, 4.0)
)
SHADOW_EPS = 1e-4  #: shadow ray origins start this fraction of the way to the light
EXACT_SAMPLE = 1024  #: primary and shadow rays each that brute force checks per scene
PACKET_BLOCK = 8  #: tile side of the primary rays' order: 8 x 8 = LANES rays, one packet


def comparators(tuned: dict | None = None) -> tuple:
    """(label, kind, params, packets) of every accel in the table; rows with
    ``packets`` trace the same rays as packets (core.accel._packet)."""
    return (
        ("regular_cubic", "regular", {"resolution": "cubic"}, False),
        ("regular_axis_1", "regular", {"resolution": "axis", "density": 1.0}, False),
        ("regular_axis_8", "regular", {"resolution": "axis", "density": 8.0}, False),
        ("regular_axis_1_packets", "regular", {"resolution": "axis", "density": 1.0}, True),
        ("adaptive", "adaptive", dict(PAPER), False),
        ("adaptive_packets", "adaptive", dict(PAPER), True),
        ("adaptive_tuned", "adaptive", dict(tuned or TUNED), False),
        ("adaptive_tuned_packets", "adaptive", dict(tuned or TUNED), True),
        ("bvh", "bvh", {}, False),
    )


# -- rays ---------------------------------------------------------------------------


def tile_order(width: int, height: int, block: int = PACKET_BLOCK) -> np.ndarray:
    """The row-major pixels of a width x height image reordered into
    ``block`` x ``block`` tiles, tiles row-major, pixels row-major in each:
    the order that makes each run of LANES rays one packet."""
    x, y = np.meshgrid(np.arange(width), np.arange(height))
    return np.lexsort(((x % block).ravel(), (y % block).ravel(), (x // block).ravel(), (y // block).ravel()))


def primary_rays(camera):
    """(origins, directions) float64 (n, 3) of the eye rays through the pixel
    centres in tile order (``tile_order``), origins moved to the hither
    plane (tmin 0 from there)."""
    o, d, tmin = eye_rays(camera, "center")
    order = tile_order(camera.width, camera.height)
    return np.ascontiguousarray((o + tmin[:, None] * d)[order]), np.ascontiguousarray(d[order])


def shadow_rays(scene, o, d, t):
    """(origins, directions, tmax) of the shadow rays from the finite hits
    ``o + t d`` to every light: directions are light - point (not unit),
    origins pushed SHADOW_EPS along them, tmax = 1 - SHADOW_EPS; light by
    light, the points in their order (so runs of rays share a light)."""
    hit = np.isfinite(t)
    p = o[hit] + t[hit, None] * d[hit]
    lights = np.asarray(scene.lights, np.float64).reshape(-1, 6)[:, :3]
    if not len(p) or not len(lights):
        z = np.zeros((0, 3))
        return z, z.copy(), np.zeros(0)
    dirs = (lights[:, None, :] - p[None, :, :]).reshape(-1, 3)
    pts = np.tile(p, (len(lights), 1))
    keep = np.any(dirs != 0.0, axis=1)
    dirs, pts = dirs[keep], pts[keep]
    so = np.ascontiguousarray(pts + SHADOW_EPS * dirs)
    return so, np.ascontiguousarray(dirs), np.full(len(so), 1.0 - SHADOW_EPS)


def _sample(n: int, k: int) -> np.ndarray:
    if n <= k:
        return np.arange(n)
    return np.sort(np.random.default_rng(0).choice(n, k, replace=False))


# -- one accel ---------------------------------------------------------------------


def _prepare(scene, label, kind, params, packets, rays, repeats, render_camera, reference):
    """One accel's row without its trace timings, and the calls to time."""
    build_t, accel = timed(lambda: build_accel(scene, kind, **params), repeats)
    po, pd = rays["primary"]
    so, sd, stmax = rays["shadow"]
    counters = np.zeros(NSTATS, np.int64)
    t, p = intersect_prims(scene, accel, po, pd, 0.0, np.inf, counters=counters, packets=packets)
    occ = occluded(scene, accel, so, sd, 0.0, stmax, packets=packets)
    n = max(len(po), 1)
    row = {
        "label": label, "kind": kind, "params": dict(params), "packets": bool(packets),
        "build_s": build_t,
        "memory_bytes": int(accel.nbytes),
        "primary_rays": int(len(po)),
        "shadow_rays": int(len(so)),
        "tests_per_ray": float(counters[[STAT_TESTS_TRI, STAT_TESTS_SPHERE, STAT_TESTS_CONE]].sum() / n),
        "steps_per_ray": float(counters[STAT_STEPS] / n),
        "hits": int((p >= 0).sum()),
    }
    calls = {
        "primary": lambda: intersect_prims(scene, accel, po, pd, packets=packets),
        "shadow": lambda: occluded(scene, accel, so, sd, 0.0, stmax, packets=packets),
    }
    if render_camera is not None and not packets:  # the renderer traces ray by ray
        _, stats = render_image(scene, accel, render_camera, RenderOptions())
        row.update(render_rays=int(stats["rays"]["total"]),
                   render_N_IT=float(stats["per_ray"]["N_IT"]), render_N_TS=float(stats["per_ray"]["N_TS"]))
        calls["render"] = lambda: render_image(scene, accel, render_camera, RenderOptions())
    if reference is not None:
        ip, ish = reference["primary_index"], reference["shadow_index"]
        bad = int(np.sum((t[ip] != reference["t"]) | (p[ip] != reference["p"])))
        bad += int(np.sum(occ[ish] != reference["occluded"]))
        row["exact"] = {"rays": int(len(ip) + len(ish)), "mismatches": bad}
    row["_primary_t"] = t
    row["_shadow"] = occ
    return row, calls


def measure_accels(scene, comps, rays: dict, *, repeats: int, render_camera=None, reference=None) -> list:
    """Figures of each accel of ``comps`` ((label, kind, params, packets), ...) on
    one scene's ``rays`` (``scene_rays``), a row each: build_s (timing),
    memory_bytes, primary_mrays_s / shadow_mrays_s (rate dicts), tests and
    steps per primary ray, render_s (timing) with the render's N_IT / N_TS
    per ray when ``render_camera`` is given, and ``exact`` (rays checked
    against ``reference``, the brute-force results, and how many differ).

    The trace timings are interleaved: round r traces every accel once,
    so a slow spell of a shared machine falls on every row alike, not on the
    accel it happened to meet (seen here: the same BVH at 2.8 and 4.8
    Mrays/s in two runs minutes apart, each run's spread within 2 %)."""
    prepared = [_prepare(scene, label, kind, params, packets, rays, repeats, render_camera, reference)
                for label, kind, params, packets in comps]
    runs = [{key: [] for key in calls} for _, calls in prepared]
    for _ in range(max(1, int(repeats))):
        for (_, calls), rec in zip(prepared, runs):
            for key, fn in calls.items():
                rec[key].append(seconds(fn)[0])
    rows = []
    for (row, _), rec in zip(prepared, runs):
        row["primary_mrays_s"] = rate(row["primary_rays"], summary(rec["primary"]))
        row["shadow_mrays_s"] = rate(row["shadow_rays"], summary(rec["shadow"])) if row["shadow_rays"] else None
        if "render" in rec:
            row["render_s"] = summary(rec["render"])
        rows.append(row)
    return rows


def measure_accel(scene, label: str, kind: str, params: dict, rays: dict, *, repeats: int,
                      render_camera=None, reference=None, packets: bool = False) -> dict:
    """``measure_accels`` for one accel."""
    return measure_accels(scene, [(label, kind, params, packets)], rays, repeats=repeats,
                              render_camera=render_camera, reference=reference)[0]


def scene_rays(scene, camera) -> dict:
    """The rays every tracer of the scene traces: {"primary": (o, d),
    "shadow": (o, d, tmax)}.  Shadow rays start at the hits found by an
    adaptive grid (every exact accel finds the same ones)."""
    po, pd = primary_rays(camera)
    t, _ = intersect_prims(scene, build_accel(scene, "adaptive"), po, pd)
    return {"primary": (po, pd), "shadow": shadow_rays(scene, po, pd, t)}


def brute_reference(scene, rays: dict) -> dict:
    """Brute-force results on a fixed sample of the rays (EXACT_SAMPLE each)."""
    brute = build_accel(scene, "brute")
    po, pd = rays["primary"]
    so, sd, stmax = rays["shadow"]
    ip, ish = _sample(len(po), EXACT_SAMPLE), _sample(len(so), EXACT_SAMPLE)
    t, p = intersect_prims(scene, brute, po[ip], pd[ip])
    occ = occluded(scene, brute, so[ish], sd[ish], 0.0, stmax[ish])
    return {"primary_index": ip, "shadow_index": ish, "t": t, "p": p, "occluded": occ}


# -- the tuned adaptive settings -----------------------------------------------------------


def sweep_tuned(scenes: dict, *, settings=None, repeats: int = 3, progress=None) -> tuple[dict, list]:
    """Pick the tuned adaptive settings: each of ``settings`` (None: SWEEP) builds over
    every scene of ``scenes`` (name -> (scene, primary rays (o, d))) and
    traces its primary rays; the winner has the highest geometric mean of
    primary Mrays/s over the scenes.  Returns (winner params, rows: params,
    per-scene Mrays/s, geomean)."""
    rows = []
    for params in SWEEP if settings is None else settings:
        rates = {}
        for name, (scene, (po, pd)) in scenes.items():
            s = build_accel(scene, "adaptive", **params)
            intersect_prims(scene, s, po[:64], pd[:64])
            tm, _ = timed(lambda: intersect_prims(scene, s, po, pd), repeats)
            rates[name] = len(po) / tm["median"] / 1e6
        geo = math.exp(sum(math.log(r) for r in rates.values()) / max(len(rates), 1))
        rows.append({"params": dict(params), "mrays_s": rates, "geomean": geo})
        if progress is not None:
            progress.step(f"sweep {_short(params)}: {geo:.2f} Mrays/s geomean")
    best = max(rows, key=lambda r: r["geomean"])
    return dict(best["params"]), rows


def _short(params: dict) -> str:
    return ",".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in params.items()
                    if k not in ("m", "max_objects"))


# -- one scene, every comparator -------------------------------------------------------


def compare_scene(name: str, scene, source: str, *, size: int, render_size: int, repeats: int,
                  tuned: dict | None = None, embree: bool = True, tracer_factory=None,
                  progress=None) -> dict:
    """The comparators table of one scene: {"scene", "source", "n_prims",
    "n_triangles", "primary_rays", "shadow_rays", "rows": [...], "embree":
    row, or {"skipped": why}}.  Ratios are added by core.bench.report."""
    camera = scene_camera(scene)
    rays = scene_rays(scene, camera.with_size(size, size))
    reference = brute_reference(scene, rays)
    render_camera = camera.with_size(render_size, render_size) if render_size else None
    rows = measure_accels(scene, comparators(tuned), rays, repeats=repeats,
                              render_camera=render_camera, reference=reference)
    if progress is not None:
        for row in rows:
            progress.step(f"{name} {row['label']}: {row['primary_mrays_s']['median']:.2f} Mrays/s")
    ours = next(r for r in rows if r["label"] == "adaptive")
    table = {
        "scene": name, "source": source, "n_prims": int(scene.n_prims),
        "n_triangles": int(scene.n_triangles), "primary_rays": ours["primary_rays"],
        "shadow_rays": ours["shadow_rays"], "image": [size, size],
        "render_image": [render_size, render_size] if render_size else None,
    }
    if not embree:
        table["embree"] = {"skipped": "not requested (--no-embree)"}
    elif not is_triangle_scene(scene):
        table["embree"] = {"skipped": "n/a: the scene has spheres or cones (Embree rows are for triangle scenes)"}
    else:
        ok, why = (True, "fake tracer") if tracer_factory is not None else embree_status()
        if not ok:
            table["embree"] = {"skipped": why}
        else:
            kwargs = {"tracer_factory": tracer_factory} if tracer_factory is not None else {}
            table["embree"] = embree_row(
                scene, rays["primary"], rays["shadow"],
                {"primary_t": ours["_primary_t"], "shadow": ours["_shadow"]}, timed, repeats, **kwargs)
    if progress is not None:
        e = table["embree"]
        progress.step(f"{name} embree: " + (e["skipped"] if "skipped" in e else
                                            f"{e['primary_mrays_s']['median']:.2f} Mrays/s"))
    for r in rows:
        r.pop("_primary_t")
        r.pop("_shadow")
    table["rows"] = rows
    return table
