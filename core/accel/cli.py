"""``adagrid build``: build an acceleration structure over a scene file and
report its statistics (the columns of the adaptive-grids paper's tables)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from core.accel._order import ORDERS
from core.accel.accel_stats import build_report
from core.accel.factory import accel_params, build_accel
from core.errors import AdagridError

#: Accel kinds ``adagrid build`` offers.
KINDS = ("adaptive", "regular")
#: CLI option -> builder parameter; an option the chosen kind does not take is an error.
OPTIONS = {
    "f": "f", "m": "m", "max_objects": "max_objects", "max_levels": "max_levels",
    "density": "density", "orphans": "orphans", "resolution": "resolution",
    "merge_by_density": "merge_by_density", "big_item": "big_item", "order": "order",
}
#: Flags that are not "--" + the option with dashes.
FLAGS = {"orphans": "--no-orphans", "merge_by_density": "--paper-merge"}


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "build", help="build an acceleration structure and report its statistics",
        description="Build adaptive grids (Klimaszewski & Sederberg 1997) or the regular grid over SCENE; "
                    "print a summary and optionally write all statistics as JSON.",
    )
    p.add_argument("scene", metavar="SCENE", help="scene file (NFF, OBJ, PLY, STL, OFF, glTF/GLB)")
    p.add_argument("--accel", choices=KINDS, default="adaptive", help="accel to build (default adaptive)")
    p.add_argument("--f", type=float, default=None, help="merge factor of Eq. 1 (adaptive; default 2)")
    p.add_argument("--m", type=float, default=None, help="size bound of Eq. 2 and 3 (adaptive; default 0.1)")
    p.add_argument("--max-objects", type=int, default=None, dest="max_objects",
                   help="primitives a voxel may list before it gets a subvoxel grid (adaptive; default 12)")
    p.add_argument("--max-levels", type=int, default=None, dest="max_levels",
                   help="subvoxel grid levels (adaptive; default 1)")
    p.add_argument("--no-orphans", action="store_false", default=None, dest="orphans",
                   help="list orphans in the root grid instead of an orphanage box (adaptive)")
    p.add_argument("--paper-merge", action="store_false", default=None, dest="merge_by_density",
                   help="merge boxes by the paper's Eq. 1 alone, without the density bound (adaptive)")
    p.add_argument("--big-item", type=float, default=None, dest="big_item",
                   help="primitives over this fraction of a crowded voxel's half area stay in it; "
                        "0 = the paper's rule (adaptive; default 0.25)")
    p.add_argument("--density", type=float, default=None, help="voxels per item, lambda of Eq. 5 (default 1)")
    p.add_argument("--resolution", choices=("cubic", "axis"), default=None,
                   help="regular grid: n^(1/3) per axis (cubic, default) or Eq. 5 per axis")
    p.add_argument("--order", choices=ORDERS, default=None,
                   help="the triangles' order in memory: a copy in Morton order of their centres "
                        "(morton; 72 bytes a triangle), the scene's own (scene), or Morton order where its "
                        "voxel lists touch a tenth fewer cache lines (auto, default)")
    p.add_argument("--threads", type=int, default=None,
                   help="threads of the build: the adaptive grids voxelize local grids side by side, "
                        "with the same result on any count (default: numba's, every CPU)")
    p.add_argument("--stats", metavar="FILE.json", default=None, help="write every statistic to this JSON file")
    p.add_argument("--format", default=None, help="scene file format, when the extension does not say it")
    p.set_defaults(func=_build)


def _build(args) -> int:
    from core.render.tiles import num_threads
    from core.scene.io import load_scene

    given = {OPTIONS[k]: getattr(args, k) for k in OPTIONS if getattr(args, k) is not None}
    takes = accel_params(args.accel)
    wrong = sorted(k for k in given if k not in takes)
    if wrong:
        flags = ", ".join(FLAGS.get(k, "--" + k.replace("_", "-")) for k in wrong)
        raise AdagridError(f"--accel {args.accel} takes no {flags}; drop it or choose "
                           f"--accel {'adaptive' if args.accel != 'adaptive' else 'regular'}")
    t0 = time.perf_counter()
    scene = load_scene(args.scene, format=args.format)
    load_s = time.perf_counter() - t0
    with num_threads(args.threads):
        accel = build_accel(scene, args.accel, **given)
    report = build_report(accel)
    report["scene"] = str(args.scene)
    report["load_s"] = load_s
    print(summary(report))
    if args.stats:
        path = Path(args.stats)
        try:
            path.write_text(json.dumps(report, indent=2, sort_keys=True) + "\n")
        except OSError as err:
            raise AdagridError(f"cannot write --stats {path}: {err.strerror or err}; give a writable path") from None
        print(f"statistics written to {path}", file=sys.stderr)
    return 0


def summary(report: dict) -> str:
    """The human summary of a build_report dict, a few aligned lines."""
    s = report["accel"]
    occ = s.get("occupancy", {})
    sub = s.get("subvoxel_grids", {})
    lines = [
        f"{report['kind']} over {report.get('scene', '?')}: {report['n_prims']} primitives, "
        f"built in {report['build_s']:.3f} s",
        "  params        " + ", ".join(f"{k}={v}" for k, v in report["params"].items()),
    ]
    if "voxels" in s:
        lines += [
            f"  grids         {s['grids']} ({s['local_grids']} local below the root, subvoxel by level "
            f"{ {int(k): v for k, v in sub.items()} or '{}'}), depth {s['depth']}",
            f"  voxels        {s['voxels']} total, {s['nonempty_voxels']} non-empty ({s['nonempty_pct']:.1f}%)",
            f"  references    {s['references']} ({s['prim_references']} primitive, {s['grid_references']} grid)",
            f"  orphans       {report['orphans']}",
            f"  occupancy     mean {occ['mean']:.3f}  variance {occ['variance']:.3f}  skewness {occ['skewness']:.3f}  "
            f"kurtosis {occ['kurtosis']:.3f}  nonuniformity {occ['nonuniformity']:.3f}  max {occ['max']}",
        ]
    lines.append(f"  memory        {s['kept_bytes']} bytes kept, {report['peak_build_bytes']} peak during build")
    if report["stage_s"]:
        lines.append("  stages        " + ", ".join(f"{k} {v:.3f} s" for k, v in report["stage_s"].items()))
    return "\n".join(lines)
