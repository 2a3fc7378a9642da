"""The bench's error-against-run-time section, from core.bench.error: per
scene the error curves of the approximate renders (samples per pixel,
adaptive area sampling), the adaptive-sampling target, and the image-level
exactness of the exact accels against brute force.

``QUICK`` and ``FULL`` are the sweeps of ``adagrid bench --quick`` and of
the full run; ``curves_for_plot`` turns a curve into the lines of
core.bench.plots.plot_error_time (one per method: samples per pixel, and
adaptive sampling at each lattice spacing; RMSE against the ``spp`` area
mean, the one reference every method estimates).
"""

from __future__ import annotations

#: error_curve keyword settings and the image side, per run kind.  The full
#: run renders at 512 x 512, the SPD scenes' own resolution, where the
#: adaptive-sampling target is defined (at 256 the same lattice spacing spans
#: twice the scene, so fewer squares are smooth).
QUICK = {"size": 48, "samples": (1, 2, 4), "thresholds": (0.01, 0.05), "spacings": (2, 4),
         "reference_samples": 8, "repeats": 2, "exact_size": 24}
FULL = {"size": 512, "samples": (1, 2, 4, 8), "thresholds": (0.005, 0.01, 0.02, 0.05, 0.1), "spacings": (2, 4, 8),
        "reference_samples": 16, "repeats": 3, "exact_size": 64}


def error_section(loaded: dict, settings: dict, *, kind: str = "adaptive", params: dict | None = None,
                  progress=None) -> dict:
    """Run the curves, targets and exactness for every scene of ``loaded``
    (name -> (scene, source)).  Returns {"settings", "kind", "params",
    "scenes": {name: {"curve", "target", "exactness"}}, "curves": {name:
    plot lines}, "markdown"}; {"skipped": why} when core.bench.error is
    missing."""
    try:
        from core.bench import error as err
    except ImportError as e:
        return {"skipped": f"core.bench.error is not available ({e})"}
    from core.accel.factory import build_accel
    from core.render.tiles import scene_camera

    s = dict(settings)
    out = {"settings": s, "kind": kind, "params": dict(params or {}), "scenes": {}, "curves": {}}
    for name, (scene, _) in loaded.items():
        accel = build_accel(scene, kind, **(params or {}))
        camera = scene_camera(scene).with_size(s["size"], s["size"])
        curve = err.error_curve(scene, accel, camera, err.METHODS, samples=s["samples"],
                                thresholds=s["thresholds"], spacings=s["spacings"],
                                reference_samples=s["reference_samples"], repeats=s["repeats"])
        exact = err.exactness(scene, size=s["exact_size"])
        out["scenes"][name] = {"curve": curve, "target": err.adaptive_target(curve), "exactness": exact}
        out["curves"][name] = curves_for_plot(curve)
        if progress is not None:
            progress.step(f"{name} error curves: {len(curve['points'])} points")
    out["markdown"] = markdown(out)
    return out


def curves_for_plot(curve: dict) -> dict:
    """line name -> [{"seconds", "rmse", "rays"}] (RMSE against ``spp``)."""
    lines: dict[str, list] = {}
    for p in curve["points"]:
        if p["method"] == "samples":
            key = "samples per pixel"
        else:
            key = f"adaptive, spacing {p['options'].get('spacing')}"
        lines.setdefault(key, []).append({"seconds": p["seconds"], "rmse": p["error"]["spp"]["rmse"], "rays": p["rays"]})
    return lines


def _db(x: float) -> str:
    return "inf" if x == float("inf") else f"{x:.2f}"


def markdown(section: dict) -> str:
    s = section["settings"]
    out = [f"Accel: {section['kind']} {section['params'] or ''}; {s['size']}x{s['size']} images, "
           f"`spp` reference {s['reference_samples']} samples per pixel, `corners` reference one ray per pixel corner; "
           f"seconds are medians of {s['repeats']} renders.\n"]
    for name, r in section["scenes"].items():
        c = r["curve"]
        out.append(f"### {name}\n")
        out.append("| method | setting | seconds | rays | eye rays/pixel | PSNR vs corners dB | PSNR vs spp dB | "
                   "RMSE vs spp | max abs vs spp | pixels > 1/255 vs spp |")
        out.append("|---|---|---|---|---|---|---|---|---|---|")
        for p in c["points"]:
            e, q = p["error"]["corners"], p["error"]["spp"]
            out.append(f"| {p['method']} | {p['label']} | {p['seconds']:.4f} | {p['rays']:,} | "
                       f"{p['eye_rays_per_pixel']:.3f} | {_db(e['psnr_db'])} | {_db(q['psnr_db'])} | {q['rmse']:.5f} | "
                       f"{q['max_abs']:.4f} | {q['frac_over_1_255']:.4f} |")
        t = r["target"]
        if t["best"] is None:
            out.append(f"\nAdaptive-sampling target: no adaptive point reaches {t['psnr_db']} dB against corners: NOT met.")
        else:
            out.append(f"\nAdaptive-sampling target: {t['best']['label']} at "
                       f"{_db(t['best']['error'][t['reference']]['psnr_db'])} dB against {t['reference']}: "
                       f"{t['ratio_eye']:.2f}x fewer eye rays than one per pixel (need 2x): "
                       f"{'met' if t['met'] else 'NOT met'}.")
        ex = r["exactness"]
        cells = []
        for row in ex["rows"]:
            if "skipped" in row:
                cells.append(f"{row['kind']} skipped ({row['skipped']})")
            else:
                cells.append(f"{row['kind']} max |diff| {row['max_abs_vs_brute']:g}, "
                             f"{'identical' if row['identical'] else 'DIFFERENT'}, "
                             f"ray counts {'equal' if row['same_rays'] else 'DIFFER'}")
        out.append(f"\nExact accels against brute force ({ex['width']}x{ex['height']} render): " + "; ".join(cells) + ".\n")
    return "\n".join(out)
