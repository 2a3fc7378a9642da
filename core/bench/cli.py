"""``adagrid bench``: the comparators table, the tuned-settings sweep, the
scaling study and the plots, written under --out; ``--stress`` runs the
numerical stress suite instead."""

from __future__ import annotations

import os
import sys
import time

#: The settings of ``--quick`` (under 5 minutes on 2 cores) and of the full run.
QUICK = {"size": 96, "render_size": 64, "repeats": 3, "sweep_size": 64, "sweep_repeats": 2, "scaling_size": 64}
FULL = {"size": 512, "render_size": 512, "repeats": 3, "sweep_size": 192, "sweep_repeats": 3, "scaling_size": 128}


def register(subparsers) -> None:
    from core.bench.primary import SPD_SCENES

    p = subparsers.add_parser(
        "bench", help="benchmark the accels (and Embree) on the SPD scenes; tables, scaling, plots",
        description="Every accel (regular n^(1/3) and per-axis at density 1 and 8, adaptive grids with the "
                    "paper's and tuned settings, BVH) and Embree (triangle scenes, when embreex is installed) "
                    "on the same rays of each scene: build s, memory, primary and shadow Mrays/s per thread, "
                    "render s, tests and steps per ray, ratios; a scaling study with fitted exponents; PNG plots. "
                    "Writes bench.md, bench.json and the plots under --out.  Kernel compile time is reported apart; "
                    "every timing is the median of --repeats runs, with min and max.",
    )
    p.add_argument("--quick", action="store_true",
                   help=f"small images ({QUICK['size']}px primary, {QUICK['render_size']}px render), small scaling "
                        "range: under 5 minutes on 2 cores")
    p.add_argument("--out", default="bench-out", metavar="DIR", help="output folder (default ./bench-out)")
    p.add_argument("--scenes", nargs="+", default=list(SPD_SCENES), metavar="NAME",
                   help=f"SPD scene names, scene files, generator names, or generator:size such as teapot:160 (default: {' '.join(SPD_SCENES)})")
    p.add_argument("--repeats", type=int, help="timed runs per figure (default 3)")
    p.add_argument("--size", type=int, help=f"primary image side (default {FULL['size']}, quick {QUICK['size']})")
    p.add_argument("--render-size", type=int,
                   help=f"whole-render image side, 0 for none (default {FULL['render_size']}, quick {QUICK['render_size']})")
    p.add_argument("--threads", type=int, default=1, help="numba threads (default 1: per-thread figures)")
    p.add_argument("--no-sweep", action="store_true", help="skip the tuning sweep; use the stored tuned settings")
    p.add_argument("--no-embree", action="store_true", help="leave Embree out")
    p.add_argument("--no-scaling", action="store_true", help="leave the scaling study out")
    p.add_argument("--huge", action="store_true", help="scaling: add the ~10M-triangle teapot (full run only; GBs)")
    p.add_argument("--no-errors", action="store_true", help="leave the error-against-run-time curves out")
    p.add_argument("--no-plots", action="store_true", help="write no PNGs")
    p.add_argument("--stress", action="store_true", help="run the numerical stress suite (core.bench.stress) instead")
    p.add_argument("--stress-rays", type=int, default=256, help="--stress: rays per random family (default 256)")
    p.set_defaults(func=run)


def settings(args) -> dict:
    """The run's settings: QUICK or FULL with the command line's overrides."""
    s = dict(QUICK if args.quick else FULL)
    for key in ("size", "render_size", "repeats"):
        v = getattr(args, key)
        if v is not None:
            s[key] = v
    from core.errors import AdagridError

    if s["size"] < 1 or s["render_size"] < 0 or s["repeats"] < 1:
        raise AdagridError("bench: give --size >= 1, --render-size >= 0 and --repeats >= 1")
    return s


def run(args) -> int:
    if args.stress:
        return run_stress_rows(args.stress_rays)
    return run_bench_all(args)


def run_stress_rows(rays: int) -> int:
    from core.bench.stress import run_stress

    print(f"{'case':20s} {'accel':14s} {'rays':>7s} {'mismatch':>8s} {'ms':>9s}", flush=True)
    rows = run_stress(rays=rays, repeat=1)
    for r in rows:
        print(f"{r.case:20s} {r.accel:14s} {r.rays:7d} {r.mismatches:8d} {1e3 * r.seconds:9.3f}")
    bad = sum(r.mismatches for r in rows)
    print(f"{len(rows)} rows, {bad} mismatches")
    return 1 if bad else 0


def run_bench_all(args, *, tracer_factory=None, quiet: bool = False, scaling_sizes=None) -> int:
    """The whole bench as the CLI runs it.  ``tracer_factory`` (a fake Embree
    tracer), ``quiet`` and ``scaling_sizes`` ({family: sizes}) are for tests."""
    from core.bench import accuracy, compare, report
    from core.bench import scaling as sc
    from core.bench.embree import THREADS_NOTE, embree_status
    from core.bench.plots import make_plots, plots_status
    from core.bench.primary import load_bench_scene, machine
    from core.bench.progress import Progress
    from core.bench.timing import compile_seconds
    from core.render.tiles import num_threads

    cfg = settings(args)
    t_start = time.perf_counter()
    say = (lambda *a: None) if quiet else (lambda *a: print(*a, flush=True))
    sizes = {} if args.no_scaling else (scaling_sizes or sc.scaling_sizes(args.quick, args.huge))
    n_steps = (0 if args.no_sweep else len(compare.SWEEP)) + len(args.scenes) * (len(compare.comparators()) + 1) \
        + sum(len(v) for v in sizes.values()) * len(sc.ACCELS) + (0 if args.no_errors else len(args.scenes))
    progress = Progress(n_steps, "bench", quiet=quiet)
    with num_threads(args.threads):
        m = machine()
        m["load"] = " ".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
        say(f"machine: {m['cpu']}, {m['cpus']} CPUs, load {m['load']}; {m['threads']} numba thread(s)")
        emb_ok, emb_msg = (True, "fake tracer") if tracer_factory else embree_status()
        say(f"embree: {emb_msg}" if emb_ok or args.no_embree else f"embree: skipped: {emb_msg}")
        plots_ok, plots_msg = plots_status()
        if not plots_ok and not args.no_plots:
            say(f"plots: skipped: {plots_msg}")
        compile_s = compile_seconds()
        say("compile / cache load (excluded): " + ", ".join(f"{k} {v:.2f} s" for k, v in compile_s.items()))

        loaded = {}
        for name in args.scenes:
            scene, source = load_bench_scene(name)
            loaded[name] = (scene, source)

        tuned = None
        if args.no_sweep:
            tuned = {"params": dict(compare.TUNED), "how": "stored settings, --no-sweep", "sweep": []}
        else:
            sweep_scenes = {
                name: (scene, compare.primary_rays(compare.scene_camera(scene).with_size(cfg["sweep_size"], cfg["sweep_size"])))
                for name, (scene, _) in loaded.items()}
            best, rows = compare.sweep_tuned(sweep_scenes, repeats=cfg["sweep_repeats"], progress=progress)
            tuned = {"params": best, "sweep": rows,
                     "how": f"best geometric mean of primary Mrays/s over {', '.join(loaded)} among "
                            f"{len(rows)} settings (f x max_levels x density), {cfg['sweep_size']}px"}
            progress.note(f"adaptive_tuned: {best}")

        tables = []
        for name, (scene, source) in loaded.items():
            t = compare.compare_scene(name, scene, source, size=cfg["size"], render_size=cfg["render_size"],
                                      repeats=cfg["repeats"], tuned=tuned["params"], embree=not args.no_embree,
                                      tracer_factory=tracer_factory, progress=progress)
            report.add_ratios(t, compare.BASELINE, threads=args.threads)
            tables.append(t)

        errors = None
        if not args.no_errors:
            errors = accuracy.error_section(loaded, accuracy.QUICK if args.quick else accuracy.FULL,
                                            kind="adaptive", params=compare.PAPER, progress=progress)
            if "skipped" in errors:
                progress.note(f"error curves: skipped: {errors['skipped']}")

        from core.accel.factory import build_accel
        from core.bench import parallel

        parallel_rows = {"skipped": "--render-size 0"} if not cfg["render_size"] else parallel.bench_section(
            {name: (scene, build_accel(scene, "adaptive")) for name, (scene, _) in loaded.items()},
            cfg["render_size"], cfg["repeats"])

        scaling = None
        if sizes:
            scaling = sc.run_scaling(sizes, size=cfg["scaling_size"], repeats=cfg["repeats"], progress=progress)
    progress.close()

    result = {
        "machine": m,
        "config": {**cfg, "quick": bool(args.quick), "threads": args.threads, "scenes": list(args.scenes),
                   "embree": emb_msg, "embree_note": THREADS_NOTE if emb_ok and not args.no_embree else "",
                   "command": "adagrid bench " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["bench"] else None},
        "compile_s": compile_s,
        "tuned": tuned,
        "scenes": tables,
        "scaling": scaling,
        "parallel": parallel_rows,
        "targets": report.targets(tables, threads=args.threads),
        "error_curves": errors,
        "plots": [],
    }
    if not args.no_plots:
        result["plots"] = make_plots(result, args.out)
    result["config"]["wall_s"] = time.perf_counter() - t_start
    paths = report.write_report(result, args.out)
    if not quiet:
        print()
        for t in tables:
            print(report.scene_markdown(t, args.threads))
        print(report.targets_markdown(result["targets"]))
        if "rows" in parallel_rows:
            print(parallel.speedup_table(parallel_rows["rows"]))
        if scaling:
            print(report.scaling_markdown(scaling))
        print(f"wrote {paths['markdown']}, {paths['json']}" +
              "".join(f", {os.path.join(args.out, p)}" for p in result["plots"]))
        print(f"bench took {result['config']['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    from core.cli import main

    sys.exit(main(["bench", *sys.argv[1:]]))
