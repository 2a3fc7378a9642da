"""``adagrid render``: a scene file to a PNG, with ray statistics."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from core._json import dumps
from core.errors import AdagridError


def register(subparsers) -> None:
    from core.accel.factory import BUILDERS, DEFAULT_KIND

    p = subparsers.add_parser(
        "render", help="render a scene to PNG",
        description="Render SCENE with Whitted ray tracing (SPD shading) to a PNG image.",
    )
    p.add_argument("scene", help="scene file (NFF, OBJ, ...)")
    p.add_argument("-o", "--output", required=True, help="PNG file to write")
    p.add_argument("--accel", default=DEFAULT_KIND, choices=sorted(BUILDERS),
                   help=f"acceleration structure (default {DEFAULT_KIND})")
    p.add_argument("--sampling", default="center", choices=("center", "corners", "adaptive"),
                   help="one ray per pixel centre, the SPD procedure: rays at the pixel corners, or adaptive "
                        "area sampling of the corners (default center)")
    p.add_argument("--samples", type=int, default=1,
                   help="rays per pixel on a stratified pattern, with center or corners (default 1)")
    p.add_argument("--threshold", type=float, default=None,
                   help="adaptive: corner colour difference (linear RGB) that subdivides a square; 0 traces every corner (default 0.02)")
    p.add_argument("--spacing", type=int, default=None, help="adaptive: coarse-lattice spacing in pixels (default 8)")
    p.add_argument("--reference", metavar="REF.png|.npy",
                   help="reference image of the same view: the stats get an error block (RMSE, max abs, PSNR, >1/255)")
    p.add_argument("--width", type=int, help="image width in pixels (default: the scene camera's)")
    p.add_argument("--height", type=int, help="image height in pixels (default: the scene camera's)")
    p.add_argument("--max-depth", type=int, default=5, help="deepest ray-tree level, eye rays being 1 (default 5)")
    p.add_argument("--tile", type=int, default=64, help="tile size in pixels (default 64)")
    p.add_argument("--stats", metavar="FILE.json", help="write ray statistics and timings as JSON")
    p.add_argument("--threads", type=int, help="numba threads (default: all CPUs)")
    o = p.add_argument_group("turntable", "--orbit N renders N views around the scene with one accel and "
                             "writes them as one looping animation to -o (.png: animated PNG, .gif: GIF)")
    o.add_argument("--orbit", type=int, metavar="N", help="frames of a full turn about the camera's up axis")
    o.add_argument("--elevation", type=float, metavar="DEG",
                   help="degrees above the plane perpendicular to up (default: the camera's)")
    o.add_argument("--radius", type=float, help="distance from the look-at point (default: the camera's)")
    o.add_argument("--fps", type=float, default=12.0, help="frames per second of the animation (default 12)")
    o.add_argument("--frames-dir", metavar="DIR", help="also write each frame as DIR/frame-NNN.png")
    p.set_defaults(func=run)


def accel_info(accel) -> dict:
    """JSON-safe description of a built Accel: kind, parameters, voxels, grids, bytes."""
    acc = accel.arrays
    info = {
        "kind": accel.kind,
        "params": {k: v for k, v in accel.params.items() if isinstance(v, (int, float, str, bool, type(None)))},
        "voxels": int(len(acc.cell_start) - 1),
        "grids": int(len(acc.grid_box)),
        "items": int(len(acc.items)),
        "nodes": int(len(acc.node_box)),
        "memory_bytes": int(accel.nbytes),
    }
    build = {k: v for k, v in accel.stats.items() if isinstance(v, (int, float, str, bool))}
    if build:
        info["build"] = build
    return info


def run(args) -> int:
    from core.accel.factory import build_accel
    from core.render.image import to_png
    from core.render.options import RenderOptions
    from core.render.tiles import num_threads, render_image, scene_camera, warm_up
    from core.scene.io import load_scene

    extra = {k: v for k, v in (("threshold", args.threshold), ("spacing", args.spacing)) if v is not None}
    options = RenderOptions(sampling=args.sampling, max_depth=args.max_depth, samples=args.samples, **extra)
    reference = None
    if args.reference:
        from core.render.error import load_reference

        reference = load_reference(args.reference)
    if (args.width is None) != (args.height is None):
        raise AdagridError("render: give both --width and --height, or neither")
    with num_threads(args.threads):
        import numba

        threads = numba.get_num_threads()
        # Compile outside the timed section, so trace_s measures tracing only.
        compile_s = warm_up(args.accel)

        t0 = time.perf_counter()
        scene = load_scene(args.scene)
        t1 = time.perf_counter()
        accel = build_accel(scene, args.accel)
        t2 = time.perf_counter()
        camera = scene_camera(scene)
        if args.width is not None:
            camera = camera.with_size(args.width, args.height)
        if reference is not None and reference.shape != (camera.height, camera.width, 3):
            raise AdagridError(
                f"render: --reference {args.reference} is {reference.shape[1]}x{reference.shape[0]} but the image "
                f"is {camera.width}x{camera.height}; give a reference of the same size (or --width/--height)"
            )
        if args.orbit is not None:
            return _orbit(args, scene, accel, camera, options, t2 - t1)
        rgb, stats = render_image(scene, accel, camera, options, tile=args.tile,
                                  progress=sys.stderr.isatty(), reference=reference)
        t3 = time.perf_counter()
    to_png(rgb, args.output)
    t4 = time.perf_counter()

    if args.stats:
        report = {
            "scene": str(args.scene),
            "image": {"width": camera.width, "height": camera.height, "tile": args.tile},
            "options": options.to_dict(),
            "threads": threads,
            **stats,
            "timing": {
                "load_s": t1 - t0, "build_s": t2 - t1, "trace_s": t3 - t2,
                "write_s": t4 - t3, "total_s": t4 - t0, "compile_s": compile_s,
            },
            "accel": accel_info(accel),
        }
        Path(args.stats).write_text(dumps(report, indent=2) + "\n")
    r = stats["rays"]
    print(
        f"{args.output}: {camera.width}x{camera.height} {options.sampling}, {args.accel}, "
        f"{r['total']:,} rays ({r['eye']:,} eye, {r['shadow']:,} shadow, "
        f"{r['reflected'] + r['refracted']:,} secondary) in {t3 - t2:.2f} s on {threads} threads",
        file=sys.stderr,
    )
    if "error" in stats:
        e = stats["error"]
        print(f"error against {args.reference}: PSNR {e['psnr_db']:.2f} dB, RMSE {e['rmse']:.5f}, "
              f"max {e['max_abs']:.4f}, {100 * e['frac_over_1_255']:.2f} % of pixels off by > 1/255", file=sys.stderr)
    return 0


def _orbit(args, scene, accel, camera, options, build_s: float) -> int:
    """``--orbit N``: N frames around the scene on the one accel, as one
    animation (and each frame's PNG with --frames-dir)."""
    from core.render.camera import camera_frame, orbit_cameras
    from core.render.image import ANIMATION_FORMATS, animation_bytes, to_8bit, to_png
    from core.render.stats import merge_stats
    from core.render.tiles import render_image

    suffix = Path(args.output).suffix.lower()
    if suffix not in ANIMATION_FORMATS:
        raise AdagridError(f"render --orbit: {args.output} is neither .png (animated PNG) nor .gif: "
                           "name the animation NAME.png or NAME.gif")
    if args.reference:
        raise AdagridError("render --orbit: --reference compares one view; leave it out of a turntable")
    cameras = orbit_cameras(camera, args.orbit, radius=args.radius, elevation=args.elevation)
    for cam in cameras:
        camera_frame(cam, options.sampling)  # every view checked before the first is traced
    frames_dir = Path(args.frames_dir) if args.frames_dir else None
    if frames_dir is not None:
        frames_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    frames, total = [], None
    for k, cam in enumerate(cameras):
        rgb, stats = render_image(scene, accel, cam, options, tile=args.tile)
        frames.append(to_8bit(rgb))
        total = stats if total is None else merge_stats(total, stats)
        if frames_dir is not None:
            to_png(rgb, frames_dir / f"frame-{k:03d}.png")
        if sys.stderr.isatty():
            print(f"\rframe {k + 1}/{len(cameras)}", end="", file=sys.stderr)
    trace_s = time.perf_counter() - t0
    Path(args.output).write_bytes(animation_bytes(frames, suffix, args.fps))
    if args.stats:
        report = {"scene": str(args.scene), "image": {"width": camera.width, "height": camera.height,
                                                      "tile": args.tile, "frames": len(cameras)},
                  "options": options.to_dict(), **total,
                  "timing": {"build_s": build_s, "trace_s": trace_s},
                  "accel": accel_info(accel)}
        Path(args.stats).write_text(dumps(report, indent=2) + "\n")
    print(f"{args.output}: {len(cameras)} frames of {camera.width}x{camera.height}, {accel.kind}, one build "
          f"({build_s:.2f} s), traced in {trace_s:.2f} s", file=sys.stderr)
    return 0
