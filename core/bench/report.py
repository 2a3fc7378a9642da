"""The bench's report: ratios, target checks, and the tables as Markdown
(``bench.md``) and JSON (``bench.json``).

The JSON document (``SCHEMA_VERSION``)::

    {"schema": 1, "machine": {...}, "config": {...}, "compile_s": {kind: s},
     "tuned": {"params": {...}, "sweep": [...]} | null,
     "scenes": [{"scene", "source", "n_prims", "n_triangles", "primary_rays",
                 "shadow_rays", "image", "render_image",
                 "rows": [ROW...], "embree": EMBREE | {"skipped": why}}],
     "scaling": {...} | null, "targets": [{"target", "scene", "value", "need", "reached"}],
     "error_curves": {...} | null, "plots": [file names]}

A ROW: label, kind, params, build_s / render_s (timing: median, min, max
seconds), memory_bytes, primary_rays, primary_mrays_s / shadow_mrays_s (rate:
median, min, max Mrays/s), tests_per_ray, steps_per_ray, render_rays,
render_N_IT, render_N_TS, exact {rays, mismatches}, and from ``add_ratios``:
vs_regular, vs_best_regular, vs_embree (ratios of median primary Mrays/s;
None where the other figure is absent).  Rates in the JSON are for the
``config.threads`` numba threads the run used (1 unless asked); the Markdown
divides ours by that count (per thread), Embree's being single-threaded.
"""

from __future__ import annotations

from pathlib import Path

from core._json import dumps

SCHEMA_VERSION = 1
#: Row labels that count as "the regular grid" for vs_best_regular.
REGULAR_LABELS = ("regular_cubic", "regular_axis_1", "regular_axis_8")
EMBREE_TARGET = 0.3  #: primary throughput per thread, ours / Embree's, to reach on triangle scenes
EMBREE_BUILD_TARGET = 2.0  #: the adaptive build's time over Embree's (one thread each), at most


def _median(rate) -> float | None:
    return None if rate is None else rate["median"]


def add_ratios(table: dict, baseline: str = "regular_cubic", threads: int = 1) -> dict:
    """Set vs_regular (over ``baseline``), vs_best_regular (over the fastest
    REGULAR_LABELS row) and vs_embree on every row of one scene's table, from
    the median primary Mrays/s; vs_embree compares per thread (ours over
    ``threads`` threads, Embree's single-threaded).  Returns the table."""
    rows = table["rows"]
    by = {r["label"]: _median(r["primary_mrays_s"]) for r in rows}
    base = by.get(baseline)
    regular = [by[k] for k in REGULAR_LABELS if by.get(k)]
    best = max(regular) if regular else None
    emb = table.get("embree") or {}
    emb_rate = _median(emb.get("primary_mrays_s"))
    for r in rows:
        mine = by[r["label"]]
        r["vs_regular"] = mine / base if base else None
        r["vs_best_regular"] = mine / best if best else None
        r["vs_embree"] = mine / threads / emb_rate if emb_rate else None
    return table


def targets(scenes: list[dict], spd=("balls", "teapot", "tetra"), triangle_scenes=("teapot", "tetra"),
            threads: int = 1) -> list[dict]:
    """The issue's targets, one entry per (target, scene), from tables that
    already carry ratios:

    - adaptive >= bvh: the better adaptive row (paper or tuned) over the BVH;
    - adaptive > best regular: the better adaptive row over the fastest regular row;
    - ours >= 0.3 Embree: the best of our rows over Embree, on triangle scenes;
    - adaptive build <= 2x Embree's: the paper-default adaptive row's build
      time over Embree's, on every scene with an Embree row (issue 15 asks it
      of the 1.6M-triangle teapot, ``teapot:160``).
    """
    out = []
    for t in scenes:
        ada_build = next((_median(r.get("build_s")) for r in t["rows"] if r["label"] == "adaptive"), None)
        emb_build = _median((t.get("embree") or {}).get("build_s"))
        if ada_build and emb_build:
            v = ada_build / emb_build
            out.append({"target": f"adaptive build <= {EMBREE_BUILD_TARGET:g}x Embree's", "scene": t["scene"],
                        "value": v, "need": f"<= {EMBREE_BUILD_TARGET:g}", "reached": v <= EMBREE_BUILD_TARGET})
        if t["scene"] not in spd:
            continue
        by = {r["label"]: _median(r["primary_mrays_s"]) for r in t["rows"]}
        ada = max((by[k] for k in ("adaptive", "adaptive_tuned") if by.get(k)), default=None)
        if ada and by.get("bvh"):
            v = ada / by["bvh"]
            out.append({"target": "adaptive >= bvh", "scene": t["scene"], "value": v, "need": ">= 1", "reached": v >= 1.0})
        reg = [by[k] for k in REGULAR_LABELS if by.get(k)]
        if ada and reg:
            v = ada / max(reg)
            out.append({"target": "adaptive > best regular", "scene": t["scene"], "value": v, "need": "> 1", "reached": v > 1.0})
        emb = _median((t.get("embree") or {}).get("primary_mrays_s"))
        if emb and t["scene"] in triangle_scenes:
            best_label = max(by, key=lambda k: by[k] or 0.0)
            v = by[best_label] / threads / emb
            out.append({"target": f"ours ({best_label}) >= {EMBREE_TARGET} Embree", "scene": t["scene"], "value": v,
                        "need": f">= {EMBREE_TARGET}", "reached": v >= EMBREE_TARGET})
    return out


# -- Markdown ---------------------------------------------------------------------


def _t(timing, digits=3) -> str:
    if not timing:
        return "n/a"
    return f"{timing['median']:.{digits}f} ({timing['min']:.{digits}f}-{timing['max']:.{digits}f})"


def _r(ratio) -> str:
    return "n/a" if ratio is None else f"{ratio:.2f}"


def _params(params: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in params.items()) or "defaults"


def scene_markdown(table: dict, threads: int = 1) -> str:
    """One scene's table as Markdown."""
    head = (f"### {table['scene']} ({table['n_prims']:,} primitives; {table['primary_rays']:,} primary rays "
            f"{table['image'][0]}x{table['image'][1]}, {table['shadow_rays']:,} shadow rays; {table['source']})\n\n")
    cols = ["accel", "build s", "memory MB", "primary Mrays/s/thread", "shadow Mrays/s/thread",
            "render s", "tests/ray", "steps/ray", "render N_IT", "render N_TS", "exact (mismatch/rays)",
            "vs regular", "vs best regular", "vs Embree"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in table["rows"]:
        ex = r.get("exact")
        lines.append("| " + " | ".join([
            r["label"], _t(r["build_s"], 4), f"{r['memory_bytes'] / 1e6:.2f}",
            _scaled(r["primary_mrays_s"], threads), _scaled(r.get("shadow_mrays_s"), threads),
            _t(r.get("render_s"), 3), f"{r['tests_per_ray']:.2f}", f"{r['steps_per_ray']:.2f}",
            f"{r['render_N_IT']:.2f}" if "render_N_IT" in r else "n/a",
            f"{r['render_N_TS']:.2f}" if "render_N_TS" in r else "n/a",
            f"{ex['mismatches']}/{ex['rays']}" if ex else "n/a",
            _r(r.get("vs_regular")), _r(r.get("vs_best_regular")), _r(r.get("vs_embree")),
        ]) + " |")
    e = table.get("embree") or {"skipped": "not run"}
    if "skipped" in e:
        lines.append("| embree | " + " | ".join(["n/a"] * (len(cols) - 1)) + " |")
        tail = f"\nEmbree: {e['skipped']}\n"
    else:
        a, s = e["agreement"], e["shadow_agreement"]
        lines.append("| embree | " + " | ".join([
            _t(e["build_s"], 4), "n/a", _scaled(e["primary_mrays_s"], 1), _scaled(e["shadow_mrays_s"], 1),
            "n/a", "n/a", "n/a", "n/a", "n/a", "n/a", "n/a", "n/a", "1.00"]) + " |")
        tail = (f"\nEmbree agreement: primary t within 1e-6 relative on {a['fraction']:.4%} of {a['rays']:,} rays "
                f"(within 1e-4: {a['fraction_loose']:.4%}; hit/miss differs on {a['hit_mismatch']}); "
                f"shadow occlusion equal on {s['fraction']:.4%} of {s['rays']:,} rays.\n")
    return head + "\n".join(lines) + "\n" + tail


def _scaled(rate, threads) -> str:
    if not rate:
        return "n/a"
    k = 1.0 / max(threads, 1)
    return f"{rate['median'] * k:.3f} ({rate['min'] * k:.3f}-{rate['max'] * k:.3f})"


def targets_markdown(items: list[dict]) -> str:
    if not items:
        return "No target could be checked (an accel or Embree was missing).\n"
    lines = ["| target | scene | value | need | reached |", "|---|---|---|---|---|"]
    for t in items:
        lines.append(f"| {t['target']} | {t['scene']} | {t['value']:.2f} | {t['need']} | {'yes' if t['reached'] else 'NO'} |")
    return "\n".join(lines) + "\n"


def scaling_markdown(scaling: dict) -> str:
    lines = ["| family | accel | primitives | build s | memory MB | primary Mrays/s | us per ray |",
             "|---|---|---|---|---|---|---|"]
    for p in scaling["points"]:
        lines.append(f"| {p['family']} | {p['label']} | {p['n_prims']:,} | {_t(p['build_s'], 4)} | "
                     f"{p['memory_bytes'] / 1e6:.2f} | {p['mrays_s']['median']:.3f} | {p['us_per_ray']:.3f} |")
    lines += ["", "Fitted growth exponents (least squares on log-log; y ~ n^k):", "",
              "| family | accel | build time k | time per ray k | points |", "|---|---|---|---|---|"]
    for f in scaling["fits"]:
        lines.append(f"| {f['family']} | {f['label']} | {_r(f['build_exponent'])} | {_r(f['ray_exponent'])} | {f['points']} |")
    return "\n".join(lines) + "\n"


def markdown(result: dict) -> str:
    """The whole report as Markdown."""
    m, cfg = result["machine"], result["config"]
    out = [f"# adagrid bench{' --quick' if cfg.get('quick') else ''}\n",
           f"Machine: {m['cpu']}, {m['cpus']} CPUs; load average {m.get('load', 'n/a')}; python {m['python']}, "
           f"numba {m['numba']}.  Threads: {cfg['threads']} (Mrays/s are per thread).  "
           f"Repeats: {cfg['repeats']} (median, min-max).\n",
           "Kernel compile / cache load, excluded from every figure: "
           + ", ".join(f"{k} {v:.2f} s" for k, v in result["compile_s"].items()) + ".\n"]
    if cfg.get("embree_note"):
        out.append(cfg["embree_note"] + ".\n")
    tuned = result.get("tuned")
    if tuned:
        out.append(f"adaptive_tuned: {_params(tuned['params'])} ({tuned['how']}).\n")
    out.append("## Comparators\n")
    for t in result["scenes"]:
        out.append(scene_markdown(t, cfg["threads"]))
    out.append("## Targets\n")
    out.append(targets_markdown(result.get("targets", [])))
    if result.get("parallel"):
        from core.bench.parallel import speedup_table as parallel_markdown

        out.append("## Parallel efficiency\n")
        par = result["parallel"]
        out.append((f"Skipped: {par['skipped']}" if "skipped" in par else parallel_markdown(par["rows"])) + "\n")
    if result.get("scaling"):
        out.append("## Scaling\n")
        out.append(scaling_markdown(result["scaling"]))
    if result.get("error_curves"):
        out.append("## Error against run time\n")
        ec = result["error_curves"]
        out.append((f"Skipped: {ec['skipped']}" if "skipped" in ec else ec.get("markdown", "See bench.json.")) + "\n")
    if result.get("plots"):
        out.append("## Plots\n")
        out.extend(f"- {p}" for p in result["plots"])
        out.append("")
    return "\n".join(out) + "\n"


def _jsonable(x):
    import numpy as np

    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return x


def write_report(result: dict, out_dir) -> dict:
    """Write bench.md and bench.json under ``out_dir`` (made if missing);
    returns {"markdown": path, "json": path}."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    doc = _jsonable({"schema": SCHEMA_VERSION, **result})
    md, js = out / "bench.md", out / "bench.json"
    md.write_text(markdown(doc))
    js.write_text(dumps(doc, indent=2) + "\n")
    return {"markdown": md, "json": js}
