"""Error against run time: image metrics, error-vs-time sweeps of the
approximate renders, and the check that the exact accels are exact.

- ``image_error`` (core.render.error): RMSE, max abs error, PSNR and the
  fraction of pixels off by more than 1/255, the measure of every point.
- ``error_curve(scene, accel, camera, methods)``: one point per setting
  of each approximation (samples per pixel, adaptive area sampling over
  thresholds and lattice spacings), each with its run time (median of
  ``repeats`` renders after a warm-up), rays traced and error against the
  references.  Every render uses the ``corners`` field of view (SPD span),
  so every image registers with every reference; the ``center`` lattice is
  one step narrower (0.2 % at 512 pixels), half a pixel off at the border.
- ``exactness(scene, kinds, camera)``: the same render with each exact
  accel, compared with brute force (max abs difference, expect 0).

References (``REFERENCES``):

- ``spp``: ``reference_samples`` (default 64) stratified rays per pixel: the
  pixel-area mean that every method estimates.
- ``corners``: one ray per pixel corner, the limit of adaptive sampling as
  the threshold goes to 0 (1-pixel squares), so its error against
  ``corners`` is the interpolation error alone.  The issue's 40 dB target is
  measured against it: a ~1 ray-per-pixel render is itself ~30 dB from the
  area mean at silhouettes, so against ``spp`` no ~1-ray method reaches 40 dB.

``python -m core.bench.error [SCENE.nff ...] [--size 512]`` prints the
adaptive-sampling target table (rays against ``corners`` at PSNR >= 40 dB).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from core._json import dumps
from core.bench.timing import seconds, timed
from core.errors import AdagridError
from core.render.error import image_error

SAMPLES = (1, 2, 4, 8, 16)  #: samples per pixel swept (1 = ``corners``: 4 corner rays shared, ~1 per pixel)
THRESHOLDS = (0.005, 0.01, 0.02, 0.05, 0.1)  #: adaptive colour thresholds swept (linear RGB)
SPACINGS = (2, 4, 8, 16)  #: adaptive coarse-lattice spacings swept (pixels)
REFERENCE_SAMPLES = 64  #: samples per pixel of the ``spp`` reference
METHODS = ("samples", "adaptive")
REFERENCES = ("spp", "corners")
TARGET_PSNR_DB = 40.0  #: issue 6: adaptive sampling's quality bar against ``corners``
EXACT_KINDS = ("regular", "adaptive", "bvh")  #: accels that must equal brute force


# --- timed renders --------------------------------------------------------------


def warm_sampling(kind: str = "brute") -> float:
    """Compile (or load) the render, sampling and ``kind`` kernels on a tiny
    scene; returns the seconds it took."""
    from core.accel.factory import build_accel
    from core.render.options import RenderOptions
    from core.render.tiles import render_tile, warm_up
    from core.scene.model import Camera, Scene

    def warm():
        warm_up(kind)
        scene = Scene.from_arrays(spheres=[[0, 0, 0, 0.5], [0.6, 0, 0, 0.3]], lights=[[3, 3, 3, 1, 1, 1]])
        cam = Camera(eye=(0, -4, 0), at=(0, 0, 0), up=(0, 0, 1), angle=30, hither=0.01, width=8, height=8)
        accel = build_accel(scene, kind)
        render_tile(scene, accel, cam, 0, 0, 8, 8, RenderOptions(sampling="adaptive", threshold=0.5, spacing=4))
        render_tile(scene, accel, cam, 0, 0, 8, 8, RenderOptions(sampling="corners", samples=2))

    return seconds(warm)[0]


def timed_render(scene, accel, camera, options, *, repeats: int = 3, tile: int = 64, threads=None):
    """Render ``repeats`` times after one untimed run.  Returns ``(rgb, stats,
    {"seconds": median, "seconds_min", "seconds_max"})``."""
    from core.render.tiles import render_image

    if repeats < 1:
        raise AdagridError(f"repeats={repeats}: give at least 1 timed run")

    def render():
        return render_image(scene, accel, camera, options, tile=tile, threads=threads)

    render()
    took, (rgb, stats) = timed(render, repeats)
    return rgb, stats, {"seconds": took["median"], "seconds_min": took["min"], "seconds_max": took["max"]}


def _point(method, label, options, rgb, stats, timing, refs, pixels):
    rays = stats["rays"]
    samp = stats.get("sampling", {})
    return {
        "method": method, "label": label, "options": options.to_dict(), **timing,
        "rays": rays["total"], "eye_rays": rays["eye"],
        "traced_points": samp.get("traced_points", rays["eye"]), "id_queries": samp.get("id_queries", 0),
        "eye_rays_per_pixel": rays["eye"] / pixels,
        "error": {name: image_error(rgb, ref) for name, ref in refs.items()},
    }


def error_curve(scene, accel, camera=None, methods=METHODS, *, samples=SAMPLES, thresholds=THRESHOLDS,
                spacings=SPACINGS, reference_samples: int = REFERENCE_SAMPLES, max_depth: int = 5,
                repeats: int = 3, tile: int = 128, threads=None, report=None) -> dict:
    """Error against run time of the approximate renders of ``camera``'s view
    (default: the scene's camera), all on the ``corners`` field of view.

    ``methods``: any of ``"samples"`` (one point per count in ``samples``;
    1 is ``corners`` sampling itself) and ``"adaptive"`` (one point per
    (spacing, threshold) pair).  Each point: method, label, options, seconds
    (median of ``repeats`` after a warm-up run), seconds_min, seconds_max,
    rays (all rays), eye_rays (incl. adaptive id queries), traced_points,
    id_queries, eye_rays_per_pixel, and ``error``: ``image_error`` against
    each reference (``REFERENCES``).  ``report(point)`` is called as each
    point finishes.  ``tile``: 128 by default, as adaptive tiles trace one
    batch per subdivision level and small batches pay the thread-pool launch.  Returns ``{"width", "height", "kind", "compile_s",
    "references": {name: {"options", "seconds", "rays"}}, "points": [...]}``.
    """
    from core.render.options import RenderOptions
    from core.render.tiles import scene_camera

    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise AdagridError(f"error_curve: unknown method(s) {unknown}; choose from {', '.join(METHODS)}")
    camera = scene_camera(scene, camera)
    pixels = camera.width * camera.height
    compile_s = warm_sampling(accel.kind)

    def render(options, reps):
        return timed_render(scene, accel, camera, options, repeats=reps, tile=tile, threads=threads)

    # -- references (timed once: they are not points of the curve) ---------------
    refs, ref_info, points = {}, {}, []
    for name, options in (("spp", RenderOptions(sampling="corners", samples=int(reference_samples), max_depth=max_depth)),
                          ("corners", RenderOptions(sampling="corners", max_depth=max_depth))):
        rgb, stats, timing = render(options, 1)
        refs[name] = rgb
        ref_info[name] = {"options": options.to_dict(), "seconds": timing["seconds"], "rays": stats["rays"]["total"]}

    def add(method, label, options):
        rgb, stats, timing = render(options, repeats)
        p = _point(method, label, options, rgb, stats, timing, refs, pixels)
        points.append(p)
        if report is not None:
            report(p)

    if "samples" in methods:
        for n in samples:
            add("samples", f"{n} spp", RenderOptions(sampling="corners", samples=int(n), max_depth=max_depth))
    if "adaptive" in methods:
        for s in spacings:
            for t in thresholds:
                add("adaptive", f"S={s} t={t:g}",
                    RenderOptions(sampling="adaptive", spacing=int(s), threshold=float(t), max_depth=max_depth))
    return {"width": camera.width, "height": camera.height, "kind": accel.kind, "compile_s": compile_s,
            "references": ref_info, "points": points}


def adaptive_target(curve: dict, psnr_db: float = TARGET_PSNR_DB, reference: str = "corners") -> dict:
    """Issue 6's adaptive-sampling target from an ``error_curve`` result: the
    adaptive point with the fewest rays at PSNR >= ``psnr_db`` against
    ``reference``, and its ray ratio to one ray per pixel.

    Returns ``{"psnr_db", "reference", "best": point or None, "ratio_eye":
    W*H / eye rays, "ratio_total": corners' total rays / its total rays,
    "met": ratio_eye >= 2}``; eye rays include the id queries."""
    pixels = curve["width"] * curve["height"]
    ok = [p for p in curve["points"] if p["method"] == "adaptive" and p["error"][reference]["psnr_db"] >= psnr_db]
    best = min(ok, key=lambda p: p["eye_rays"], default=None)
    out = {"psnr_db": psnr_db, "reference": reference, "best": best, "ratio_eye": None, "ratio_total": None, "met": False}
    if best is not None:
        out["ratio_eye"] = pixels / best["eye_rays"]
        out["ratio_total"] = curve["references"]["corners"]["rays"] / best["rays"]
        out["met"] = out["ratio_eye"] >= 2.0
    return out


# --- exact accels -------------------------------------------------------------


def exactness(scene, kinds=EXACT_KINDS, camera=None, *, size: int = 64, options=None, full_size: bool = False) -> dict:
    """Render the same view with brute force and with each of ``kinds`` at
    ``size`` x ``size`` pixels (``options`` default: ``corners`` sampling) and
    compare: the exact accels must give the same image and ray counts.

    Returns ``{"width", "height", "options", "rows": [{"kind", "max_abs_vs_brute",
    "identical", "same_rays"}]}``; a kind that does not build has
    ``"skipped"`` instead.  ``full_size``: also compare the accels with
    each other at the camera's own size (brute force being too slow there),
    as ``max_abs_vs_<first kind>`` at that size."""
    from core.accel.factory import build_accel
    from core.render.options import RenderOptions
    from core.render.tiles import render_image, scene_camera

    options = options or RenderOptions(sampling="corners")
    camera = scene_camera(scene, camera)
    small = camera.with_size(size, size)
    brute_rgb, brute_stats = render_image(scene, build_accel(scene, "brute"), small, options)
    rows, full = [], {}
    for kind in kinds:
        try:
            accel = build_accel(scene, kind)
        except (ImportError, ValueError) as err:
            rows.append({"kind": kind, "skipped": f"{type(err).__name__}: {err}"})
            continue
        rgb, stats = render_image(scene, accel, small, options)
        row = {"kind": kind, "max_abs_vs_brute": float(np.max(np.abs(rgb.astype(np.float64) - brute_rgb))),
               "identical": bool(np.array_equal(rgb, brute_rgb)), "same_rays": stats["rays"] == brute_stats["rays"]}
        if full_size:
            full[kind] = render_image(scene, accel, camera, options)[0]
            first = next(iter(full))
            row[f"max_abs_vs_{first}_full"] = float(np.max(np.abs(full[kind].astype(np.float64) - full[first])))
        rows.append(row)
    return {"width": size, "height": size, "options": options.to_dict(), "rows": rows}


# --- the target table ---------------------------------------------------------------


def main(argv=None) -> int:
    import argparse

    from core.accel.factory import DEFAULT_KIND, build_accel
    from core.bench.primary import spd_dir
    from core.render.tiles import scene_camera
    from core.scene.io import load_scene

    ap = argparse.ArgumentParser(prog="python -m core.bench.error", description=__doc__.split("\n\n")[0])
    ap.add_argument("scenes", nargs="*", help="scene files (default: the SPD scenes)")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--accel", default=DEFAULT_KIND)
    ap.add_argument("--methods", nargs="+", default=["adaptive"], choices=METHODS)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--reference-samples", type=int, default=16)
    ap.add_argument("--json", help="write the curves as JSON")
    args = ap.parse_args(argv)
    paths = args.scenes or [spd_dir() / f"{n}.nff" for n in ("balls", "teapot", "tetra")]
    out = {}
    for path in paths:
        scene = load_scene(path)
        accel = build_accel(scene, args.accel)
        camera = scene_camera(scene).with_size(args.size, args.size)

        def show(p):
            e, c = p["error"]["corners"], p["error"]["spp"]
            print(f"  {p['label']:<14} {p['seconds']:7.3f} s  eye {p['eye_rays']:>9,} "
                  f"({p['id_queries']:>7,} id)  all {p['rays']:>10,}  PSNR corners {e['psnr_db']:6.2f} "
                  f"spp {c['psnr_db']:6.2f} dB  >1/255 {e['frac_over_1_255']:.4f}", flush=True)

        print(f"{path}: {args.size}x{args.size}, {args.accel}")
        curve = error_curve(scene, accel, camera, args.methods, repeats=args.repeats,
                            reference_samples=args.reference_samples, report=show)
        target = adaptive_target(curve)
        for name, r in curve["references"].items():
            print(f"  reference {name}: {r['rays']:,} rays {r['seconds']:.3f} s")
        if target["best"] is None:
            print(f"  target: no adaptive point reaches {TARGET_PSNR_DB} dB against corners")
        else:
            print(f"  target: {target['best']['label']} at {target['best']['error']['corners']['psnr_db']:.2f} dB: "
                  f"{target['ratio_eye']:.2f}x fewer eye rays than 1 per pixel, "
                  f"{target['ratio_total']:.2f}x fewer rays in all than corners -> {'met' if target['met'] else 'NOT met'}")
        out[str(path)] = {"curve": curve, "target": target}
    if args.json:
        Path(args.json).write_text(dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
