"""The basic benchmark: primary-ray throughput and whole-render time per
acceleration structure on the SPD scenes, and the helpers every benchmark
shares (``load_bench_scene``, ``spd_dir``, ``machine``).  ``adagrid bench``
itself runs the comparators table of core.bench.compare; ``run_bench`` here
is the older per-measure runner, kept for scripts and its test.

Two measures, each a function ``measure(scene, accel, camera, repeats)``
returning a dict, registered in ``MEASURES`` so later benchmarks (BVH and
Embree side by side, adaptive sampling, plots) add rows without touching the
driver:

- ``primary``: nearest hits of the camera's eye rays (one per pixel centre)
  through ``core.accel.query.intersect_prims``; Mrays/s.
- ``render``: the whole Whitted render (``render_image``, SPD shading, depth
  5, every ray counted); seconds and Mrays/s over all rays.

Every figure is the median of ``repeats`` timed runs (core.bench.timing),
after one untimed warm-up run that compiles the kernels (or loads them from
numba's cache); the compile time is reported apart.  Brute force tests
every primitive for every ray, so for it ``primary`` traces a fixed subset
of the eye rays and ``render`` runs at a reduced resolution (the row says
which).
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

import numba
import numpy as np

from core.accel.query import intersect_prims
from core.bench.timing import median_time, seconds
from core.errors import AdagridError
from core.render.camera import eye_rays
from core.render.options import RenderOptions
from core.render.tiles import render_image, scene_camera

SPD_SCENES = ("balls", "teapot", "tetra")
#: generator used when ../shared/spd is absent: SPD file name -> core.scene.generators name
GENERATED = {"balls": "sphereflake", "teapot": "teapot", "tetra": "tetra"}
BRUTE_PRIMARY_RAYS = 4096  #: eye rays brute force traces for ``primary``
BRUTE_RENDER_SIZE = 32  #: image side brute force renders for ``render``


def spd_dir() -> Path:
    """Where the SPD files live: $ADAGRID_SPD_DIR, else ../shared/spd beside the checkout."""
    env = os.environ.get("ADAGRID_SPD_DIR")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2].parent / "shared" / "spd"


def bench_scene_source(name: str) -> dict:
    """Where bench scene ``name`` comes from: a scene file's path; an SPD
    name (the file from ``spd_dir()`` when it exists, else the generated
    scene); ``generator:size`` (``teapot:160``, the 1.6M-triangle teapot); or
    a generator name.  ``{"path": file or None, "generator": name or None,
    "size": int or None (the generator's default)}``."""
    if Path(name).is_file():
        return {"path": name, "generator": None, "size": None}
    gen, _, size = name.partition(":")
    if size:
        if not size.isdigit():
            raise AdagridError(f"bench scene {name!r}: give generator:size with a whole size, e.g. teapot:160")
        return {"path": None, "generator": gen, "size": int(size)}
    path = spd_dir() / f"{name}.nff"
    if path.exists():
        return {"path": str(path), "generator": None, "size": None}
    return {"path": None, "generator": GENERATED.get(name, name), "size": None}


def load_bench_scene(name: str, *, quick: bool = False):
    """(scene, source) for a bench scene name (``bench_scene_source``);
    ``source`` says which."""
    from core.scene.generators import generate
    from core.scene.io import load_scene

    src = bench_scene_source(name)
    if src["path"] is not None:
        return load_scene(src["path"]), src["path"]
    gen, size = src["generator"], src["size"]
    return generate(gen, size), f"generated {gen}" + ("" if size is None else f" size {size}")


def scenes_main(argv, prog: str, doc: str, scene_rows, report, *, size: int, repeats: int, extra=()) -> int:
    """The command line of a per-scene bench (``python -m core.bench.warmth``,
    ``core.bench.packets``): scenes, ``--accel``, ``--size``, ``--repeats`` and
    the ``extra`` options ((flag, type, default, help) each); prints
    ``report(rows)`` of ``scene_rows(name, scene, accel, size, *extras, repeats)``."""
    import argparse

    ap = argparse.ArgumentParser(prog=prog, description=doc.split("\n\n")[0])
    ap.add_argument("scenes", nargs="+", help="SPD names, scene files or generator:size (teapot:160)")
    ap.add_argument("--accel", default="adaptive", help="accel kind (default adaptive)")
    ap.add_argument("--size", type=int, default=size, help=f"eye rays per side (default {size})")
    for flag, kind, default, text in extra:
        ap.add_argument(flag, type=kind, default=default, help=f"{text} (default {default})")
    ap.add_argument("--repeats", type=int, default=repeats, help=f"alternating rounds, the fastest kept (default {repeats})")
    args = ap.parse_args(argv)
    extras = [getattr(args, flag.lstrip("-").replace("-", "_")) for flag, *_ in extra]
    rows = []
    for name in args.scenes:
        rows += scene_rows(name, load_bench_scene(name)[0], args.accel, args.size, *extras, args.repeats)
    print(report(rows))
    return 0


def machine() -> dict:
    """CPU model (from /proc/cpuinfo), logical CPUs, numba threads, versions."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": model,
        "cpus": os.cpu_count(),
        "threads": numba.get_num_threads(),
        "python": platform.python_version(),
        "numba": numba.__version__,
    }


def measure_primary(scene, accel, camera, repeats: int) -> dict:
    o, d, tmin = eye_rays(camera, "center")
    note = ""
    if accel.kind == "brute" and len(o) > BRUTE_PRIMARY_RAYS:
        pick = np.random.default_rng(0).choice(len(o), BRUTE_PRIMARY_RAYS, replace=False)
        o, d, tmin = o[pick], d[pick], tmin[pick]
        note = f"{BRUTE_PRIMARY_RAYS} of the eye rays"

    def run():
        return intersect_prims(scene, accel, o, d, tmin)

    run()  # warm
    secs, (_, p) = median_time(run, repeats)
    return {"rays": len(o), "seconds": secs, "mrays_s": len(o) / secs / 1e6,
            "hit_fraction": float(np.mean(p >= 0)), "note": note}


def measure_render(scene, accel, camera, repeats: int) -> dict:
    note = ""
    if accel.kind == "brute":
        camera = camera.with_size(BRUTE_RENDER_SIZE, BRUTE_RENDER_SIZE)
        note = f"{BRUTE_RENDER_SIZE}x{BRUTE_RENDER_SIZE} pixels"
    options = RenderOptions()

    def run():
        return render_image(scene, accel, camera, options)

    secs, (_, stats) = median_time(run, repeats)
    rays = stats["rays"]["total"]
    return {"rays": rays, "seconds": secs, "mrays_s": rays / secs / 1e6,
            "N_IT": stats["per_ray"]["N_IT"], "N_TS": stats["per_ray"]["N_TS"], "note": note}


MEASURES = {"primary": measure_primary, "render": measure_render}


def run_bench(scenes=SPD_SCENES, kinds=("brute", "regular"), *, quick: bool = False,
              repeats: int = 3, measures=tuple(MEASURES), report=print) -> list[dict]:
    """Run every measure for every (scene, kind); returns the rows, one dict
    each (scene, source, kind, measure, n_prims, width, height, build_s,
    threads, plus the measure's figures), and calls ``report(row)`` as each
    finishes.  ``quick``: 128 x 128 images and one timed run."""
    from core.accel.factory import build_accel

    if quick:
        repeats = 1
    threads = numba.get_num_threads()
    rows = []
    for name in scenes:
        scene, source = load_bench_scene(name, quick=quick)
        camera = scene_camera(scene)
        if quick:
            camera = camera.with_size(128, 128)
        for kind in kinds:
            try:
                build_s, accel = seconds(lambda: build_accel(scene, kind))
            except (ImportError, ValueError) as err:
                row = {"scene": name, "kind": kind, "skipped": f"{type(err).__name__}: {err}"}
                rows.append(row)
                report(row)
                continue
            for m in measures:
                row = {"scene": name, "source": source, "kind": kind, "measure": m,
                       "n_prims": scene.n_prims, "width": camera.width, "height": camera.height,
                       "build_s": build_s, "threads": threads,
                       **MEASURES[m](scene, accel, camera, repeats)}
                row["mrays_s_per_thread"] = row["mrays_s"] / threads
                rows.append(row)
                report(row)
    return rows
