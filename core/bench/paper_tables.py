"""Analogues of the tables of Klimaszewski & Sederberg (1997), measured here.

``python -m core.bench.paper_tables [--only 1,2,3,generated,scaling] [--size 128] [--repeats 3] [--json FILE]``

- Table 3: regular n^(1/3) grid against adaptive grids on the SPD files
  (balls.nff is the paper's Flake) and the generated stress scenes:
  preprocessing time, ray-tracing time (``render_image`` of the scene's own
  view, SPD shading, depth 5), nonuniformity of voxel occupancy, and gain
  factors (ray tracing alone and with preprocessing), all in one run.
  A second adaptive column uses max_levels=2 (two subvoxel levels), a third
  the paper's construction rules exactly (``PAPER_RULES``: Eq. 1 alone in
  merging, every primitive of a crowded voxel into its subvoxel grid), so the
  effect of core.accel.adaptive's two documented deviations is measured in
  the same run.  "eye gain" times the nearest hits of the eye rays alone
  (``eye_trace``: the accel's part of ray tracing, without shading).
- Table 1: heterogeneous (Eq. 5, per-axis voxel counts) against homogeneous
  (n^(1/3) on every axis) grids, and adaptive grids, on the flat patch
  (parallel to the image plane) and the teapot.
- Table 2: adaptive grids under max_objects x max_levels.
- Generated: every scene generator (core.scene.generators) at its default
  size, adaptive grids (paper defaults) against the regular n^(1/3) grid and
  the per-axis regular grid (Eq. 5 at density 1): render and eye-ray gains,
  so "faster than the regular grid on every generated scene" is measured.
- Scaling: adaptive build time and kept memory of the sphereflake and the
  teapot from about 1k to 1M primitives, with the fitted exponent of
  time ~ n^k (O(n log n) gives k a little above 1).

Every time is the median of ``repeats`` runs (core.bench.timing.median_time)
after an untimed warm-up that compiles the kernels (or loads them from
numba's cache), so compile time is excluded.  Ratios compare runs of the same process on the same machine.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from core.accel.accel_stats import accel_stats
from core.accel.factory import build_accel
from core.bench.timing import median_time
from core.render.options import RenderOptions
from core.render.tiles import render_image, scene_camera, warm_up
from core.scene.generators import generate

SPD_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "spd"
#: (label, SPD file or None, generator, size) of Table 3; a missing SPD file
#: falls back to its generator at the SPD size.
TABLE3_SCENES = (
    ("Flake (balls.nff)", "balls.nff", "sphereflake", 4),
    ("Teapot (teapot.nff)", "teapot.nff", "teapot", 12),
    ("Tetra (tetra.nff)", "tetra.nff", "tetra", 6),
    ("Teapot in a stadium", None, "stadium", None),
    ("Space", None, "space", None),
)


def load(spd: str | None, gen: str, size):
    if spd and (SPD_DIR / spd).exists():
        from core.scene.io import load_scene

        return load_scene(SPD_DIR / spd)
    return generate(gen, size)


def trace(scene, accel, size: int, repeats: int):
    camera = scene_camera(scene).with_size(size, size)
    opts = RenderOptions()
    render_image(scene, accel, camera.with_size(8, 8), opts)  # warm: this accel's first use
    return median_time(lambda: render_image(scene, accel, camera, opts)[1], repeats)


#: Adaptive-grid parameters of the paper's rules alone: no density form of
#: Eq. 1, no big primitives kept in crowded voxels (core.accel.adaptive.build).
PAPER_RULES = {"merge_by_density": False, "big_item": 0.0}


def eye_trace(scene, accel, size: int, repeats: int) -> float:
    """Median seconds of the nearest hits of the view's eye rays alone
    (``intersect_prims``: no shading, no secondary rays), so the accel's
    share of the ray-tracing time is seen apart from the renderer's."""
    from core.accel.query import intersect_prims
    from core.render.camera import eye_rays

    o, d, tmin = eye_rays(scene_camera(scene).with_size(size, size))
    intersect_prims(scene, accel, o[:64], d[:64], tmin[:64])  # warm
    return median_time(lambda: intersect_prims(scene, accel, o, d, tmin), repeats)[0]


def row(scene, kind: str, params: dict, size: int, repeats: int) -> dict:
    build_accel(scene, kind, **params)  # warm-up
    pre, s = median_time(lambda: build_accel(scene, kind, **params), repeats)
    rt, rstats = trace(scene, s, size, repeats)
    eye = eye_trace(scene, s, size, repeats)
    st = accel_stats(s.arrays, scene.n_prims)
    per = rstats.get("per_ray", {})
    return {
        "kind": kind, "params": params, "prims": scene.n_prims, "pre_s": pre, "rt_s": rt, "eye_s": eye,
        "nonuniformity": st.get("occupancy", {}).get("nonuniformity"),
        "voxels": st.get("voxels"), "grids": st.get("grids"), "kept_bytes": st["kept_bytes"],
        "N_IT": per.get("N_IT"), "N_TS": per.get("N_TS"), "rays": rstats.get("rays", {}).get("total"),
    }


def table3(size: int, repeats: int) -> list[dict]:
    out = []
    for label, spd, gen, gsize in TABLE3_SCENES:
        scene = load(spd, gen, gsize)
        reg = row(scene, "regular", {"resolution": "cubic"}, size, repeats)
        ada = row(scene, "adaptive", {}, size, repeats)
        deep = row(scene, "adaptive", {"max_levels": 2}, size, repeats)
        paper = row(scene, "adaptive", PAPER_RULES, size, repeats)
        out.append({
            "scene": label, "prims": scene.n_prims, "regular": reg, "adaptive": ada, "adaptive_l2": deep,
            "adaptive_paper": paper, "rt_gain_paper": reg["rt_s"] / paper["rt_s"],
            "eye_gain": reg["eye_s"] / ada["eye_s"], "eye_gain_paper": reg["eye_s"] / paper["eye_s"],
            "rt_gain": reg["rt_s"] / ada["rt_s"],
            "total_gain": (reg["pre_s"] + reg["rt_s"]) / (ada["pre_s"] + ada["rt_s"]),
            "rt_gain_l2": reg["rt_s"] / deep["rt_s"],
            "total_gain_l2": (reg["pre_s"] + reg["rt_s"]) / (deep["pre_s"] + deep["rt_s"]),
        })
        print(f"  [table 3] {label}: rt gain {out[-1]['rt_gain']:.1f}x", file=sys.stderr, flush=True)
    return out


def table1(size: int, repeats: int) -> list[dict]:
    out = []
    for label, gen, gsize in (("Patch (flat, facing the camera)", "patch", 64), ("Teapot", "teapot", 12)):
        scene = generate(gen, gsize)
        for name, kind, params in (("homogeneous n^(1/3)", "regular", {"resolution": "cubic"}),
                                   ("heterogeneous Eq. 5", "regular", {"resolution": "axis"}),
                                   ("adaptive grids", "adaptive", {})):
            r = row(scene, kind, params, size, repeats)
            out.append({"scene": label, "grid": name, **r})
    return out


def table2(size: int, repeats: int) -> list[dict]:
    out = []
    for label, spd, gen, gsize in TABLE3_SCENES[:2]:
        scene = load(spd, gen, gsize)
        for levels in (0, 1, 2):
            for objects in (4, 12, 32):
                if levels == 0 and objects != 12:
                    continue  # max_objects only matters with subvoxel grids
                r = row(scene, "adaptive", {"max_objects": objects, "max_levels": levels}, size, repeats)
                out.append({"scene": label, "max_objects": objects, "max_levels": levels, **r})
    return out


def generated(size: int, repeats: int) -> list[dict]:
    from core.scene.generators import GENERATORS

    out = []
    for name in GENERATORS:
        scene = generate(name)
        reg = row(scene, "regular", {"resolution": "cubic"}, size, repeats)
        axis = row(scene, "regular", {"resolution": "axis"}, size, repeats)
        ada = row(scene, "adaptive", {}, size, repeats)
        out.append({"scene": name, "prims": scene.n_prims, "regular": reg, "regular_axis": axis, "adaptive": ada,
                    "rt_gain": reg["rt_s"] / ada["rt_s"], "eye_gain": reg["eye_s"] / ada["eye_s"],
                    "rt_gain_axis": axis["rt_s"] / ada["rt_s"], "eye_gain_axis": axis["eye_s"] / ada["eye_s"]})
        print(f"  [generated] {name}: rt gain {out[-1]['rt_gain']:.1f}x", file=sys.stderr, flush=True)
    return out


def scaling(repeats: int) -> dict:
    out = {}
    for gen, sizes in (("sphereflake", (2, 3, 4, 5, 6)), ("teapot", (4, 12, 36, 70, 125))):
        rows = []
        for size in sizes:
            scene = generate(gen, size)
            build_accel(scene, "adaptive")
            t, s = median_time(lambda: build_accel(scene, "adaptive"), repeats if scene.n_prims < 200_000 else 1)
            rows.append({"size": size, "prims": scene.n_prims, "build_s": t,
                         "kept_bytes": s.nbytes, "peak_build_bytes": s.stats.get("peak_build_bytes")})
            print(f"  [scaling] {gen} {size}: {scene.n_prims} prims {t:.3f} s", file=sys.stderr, flush=True)
        n = np.array([r["prims"] for r in rows], float)
        t = np.array([r["build_s"] for r in rows], float)
        big = n >= 5000  # below, fixed per-build costs dominate
        k = float(np.polyfit(np.log(n[big]), np.log(t[big]), 1)[0]) if big.sum() >= 2 else float("nan")
        km = float(np.polyfit(np.log(n[big]), np.log([r["kept_bytes"] for r, b in zip(rows, big) if b]), 1)[0])
        out[gen] = {"rows": rows, "time_exponent": k, "memory_exponent": km}
    return out


def _fmt(x, spec=".3f"):
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def report(results: dict, size: int) -> str:
    lines = []
    if "table3" in results:
        lines += [f"Table 3: regular n^(1/3) grid vs adaptive grids (render {size}x{size}, SPD shading)",
                  f"{'scene':26} {'prims':>7} | {'reg pre':>8} {'reg rt':>8} {'reg nu':>7} | "
                  f"{'ada pre':>8} {'ada rt':>8} {'ada nu':>7} | {'rt gain':>8} {'total':>7} | "
                  f"{'gain l=2':>8} | {'gain paper rules':>16} | {'eye gain':>8} {'paper':>7} | {'N_IT reg':>9} {'ada':>6} {'paper':>7}"]
        for r in results["table3"]:
            g, a = r["regular"], r["adaptive"]
            pr = r.get("adaptive_paper") or {}
            lines.append(f"{r['scene']:26} {r['prims']:>7} | {g['pre_s']:>8.3f} {g['rt_s']:>8.3f} {_fmt(g['nonuniformity'], '.2f'):>7} | "
                         f"{a['pre_s']:>8.3f} {a['rt_s']:>8.3f} {_fmt(a['nonuniformity'], '.2f'):>7} | "
                         f"{r['rt_gain']:>7.1f}x {r['total_gain']:>6.1f}x | {r['rt_gain_l2']:>7.1f}x | "
                         f"{_fmt(r.get('rt_gain_paper'), '.1f'):>15}x | {_fmt(r.get('eye_gain'), '.1f'):>7}x "
                         f"{_fmt(r.get('eye_gain_paper'), '.1f'):>6}x | {_fmt(g['N_IT'], '.1f'):>9} "
                         f"{_fmt(a['N_IT'], '.2f'):>6} {_fmt(pr.get('N_IT'), '.2f'):>7}")
    for key, title, cols in (("table1", "Table 1: heterogeneous vs homogeneous grids", ("grid",)),
                             ("table2", "Table 2: max_objects and max_levels (adaptive)", ("max_objects", "max_levels"))):
        if key not in results:
            continue
        lines += ["", title,
                  f"{'scene':32} " + " ".join(f"{c:>20}" for c in cols)
                  + f" {'pre s':>7} {'rt s':>7} {'N_IT':>7} {'N_TS':>7} {'nu':>6} {'voxels':>8} {'MB':>6}"]
        for r in results[key]:
            lines.append(f"{r['scene']:32} " + " ".join(f"{str(r[c]):>20}" for c in cols)
                         + f" {r['pre_s']:>7.3f} {r['rt_s']:>7.3f} {_fmt(r['N_IT'], '.2f'):>7} {_fmt(r['N_TS'], '.2f'):>7}"
                         f" {_fmt(r['nonuniformity'], '.2f'):>6} {r['voxels']:>8} {r['kept_bytes'] / 1e6:>6.1f}")
    if "generated" in results:
        lines += ["", f"Generated scenes (default sizes): adaptive grids vs regular grids (render {size}x{size})",
                  f"{'scene':14} {'prims':>7} | {'reg rt':>8} {'axis rt':>8} {'ada rt':>8} | {'rt gain':>8} {'vs axis':>8} | "
                  f"{'eye gain':>8} {'vs axis':>8} | {'N_IT reg':>9} {'axis':>7} {'ada':>6}"]
        for r in results["generated"]:
            g, x, a = r["regular"], r["regular_axis"], r["adaptive"]
            lines.append(f"{r['scene']:14} {r['prims']:>7} | {g['rt_s']:>8.3f} {x['rt_s']:>8.3f} {a['rt_s']:>8.3f} | "
                         f"{r['rt_gain']:>7.1f}x {r['rt_gain_axis']:>7.1f}x | {r['eye_gain']:>7.1f}x {r['eye_gain_axis']:>7.1f}x | "
                         f"{_fmt(g['N_IT'], '.1f'):>9} {_fmt(x['N_IT'], '.1f'):>7} {_fmt(a['N_IT'], '.2f'):>6}")
    if "scaling" in results:
        lines += ["", "Scaling: adaptive build time and kept memory"]
        for gen, d in results["scaling"].items():
            lines.append(f"{gen}: time ~ n^{d['time_exponent']:.2f}, memory ~ n^{d['memory_exponent']:.2f}")
            for r in d["rows"]:
                lines.append(f"  {r['prims']:>9} prims  {r['build_s']:>8.3f} s  {r['kept_bytes'] / 1e6:>8.1f} MB kept"
                             f"  {(r['peak_build_bytes'] or 0) / 1e6:>8.1f} MB peak (est.)")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m core.bench.paper_tables", description=__doc__.split("\n\n")[0])
    p.add_argument("--only", default="3,1,2,generated,scaling", help="comma list of tables: 1, 2, 3, generated, scaling")
    p.add_argument("--size", type=int, default=128, help="render width = height in pixels (default 128)")
    p.add_argument("--repeats", type=int, default=3, help="timed runs per figure; the median is reported")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the raw results as JSON")
    args = p.parse_args(argv)
    warm_up("regular")
    warm_up("adaptive")
    want = [w.strip() for w in args.only.split(",") if w.strip()]
    results = {}
    for w in want:
        if w == "3":
            results["table3"] = table3(args.size, args.repeats)
        elif w == "1":
            results["table1"] = table1(args.size, args.repeats)
        elif w == "2":
            results["table2"] = table2(args.size, args.repeats)
        elif w == "generated":
            results["generated"] = generated(args.size, args.repeats)
        elif w == "scaling":
            results["scaling"] = scaling(args.repeats)
        else:
            p.error(f"--only: unknown table {w!r}; choose from 1, 2, 3, generated, scaling")
    print(report(results, args.size))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
