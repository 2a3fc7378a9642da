"""An old tree against this one: the query kernels' time per ray (and
optionally whole renders and the adaptive build) at a git revision against
the working tree's, on the same rays, in interleaved rounds.

    python -m core.bench.ab REV [--scenes teapot tetra gears] [--size 384] [--rounds 7] [--render] [--build]

REV's ``core`` folder is exported (``git archive``) into a temporary folder.
Two worker processes, one per tree, each import their own ``core`` and take
commands from this process over a pipe: load the scene and build adaptive
grids with that tree's defaults, trace given rays, time a query or a
render.  This process makes the rays (core.bench.compare: ``primary_rays``
at size x size, ``shadow_rays`` to every light) and hands both workers the
same arrays; the hits and occlusion, and with ``--render`` the images, must be
identical, else the run stops.  Each round times every measure once in each
worker, the worker going first alternating, so a slow spell of the machine
falls on both; each tree keeps its fastest time per ray.

Why two processes and not both trees in one (a renamed copy): numba's
dispatcher tells argument types apart by a fingerprint that does not hold a
named tuple's class, so with two trees' ``Geometry`` in one process the tree
called second goes through numba's typing on every call (~0.5 ms a call,
3 % of a 147k-ray eye query: it looked like an import-order bias).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np

from core.errors import AdagridError

#: The worker: run with the tree's root first on sys.path, so ``core`` is that
#: tree.  Uses only entry points every tree since the first wave has.
WORKER = r'''
import json, sys, time
import numpy as np
import numba
numba.set_num_threads(1)
from core.accel.factory import build_accel
from core.accel.query import intersect_prims, occluded
from core.render.options import RenderOptions
from core.render.tiles import render_image
state = {}
for line in sys.stdin:
    cmd = json.loads(line)
    out = {}
    if cmd["op"] == "setup":
        if cmd["generator"]:
            from core.scene.generators import generate
            scene = generate(cmd["generator"], cmd["size"])
        else:
            from core.scene.io import load_scene
            scene = load_scene(cmd["path"])
        accel = build_accel(scene, "adaptive")
        rays = np.load(cmd["rays"])
        state = {"scene": scene, "accel": accel, **{k: rays[k] for k in rays.files}}
        s = state
        t, p = intersect_prims(scene, accel, s["o"], s["d"])
        occ = occluded(scene, accel, s["so"], s["sd"], 0.0, s["stmax"])
        answers = {"t": t, "p": p, "occ": occ, "tri": scene.tri_vertices}
        if cmd["render"]:
            state["opts"] = RenderOptions(sampling="corners")
            answers["image"] = render_image(scene, accel, options=state["opts"], threads=1)[0]
        np.savez(cmd["answers"], **answers)
        import core
        out["core"] = core.__file__
    elif cmd["op"] == "time":
        s = state
        what = cmd["what"]
        t0 = time.perf_counter()
        if what == "build":
            build_accel(s["scene"], "adaptive")
        elif what == "eye":
            intersect_prims(s["scene"], s["accel"], s["o"], s["d"])
        elif what == "shadow":
            occluded(s["scene"], s["accel"], s["so"], s["sd"], 0.0, s["stmax"])
        else:
            render_image(s["scene"], s["accel"], options=s["opts"], threads=1)
        out["s"] = time.perf_counter() - t0
    print(json.dumps(out), flush=True)
'''


def export_tree(rev: str, dest: Path) -> Path:
    """Write REV's ``core`` package under ``dest``; returns ``dest``.
    AdagridError naming the fix when REV is not a revision of this
    repository or has no ``core`` folder."""
    repo = Path(__file__).resolve().parents[2]
    try:
        blob = subprocess.run(["git", "-C", str(repo), "archive", "--format=tar", rev, "core"],
                              check=True, capture_output=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        err = (getattr(e, "stderr", b"") or b"").decode(errors="replace").strip()
        raise AdagridError(f"cannot export core at {rev!r} from {repo}: {err or e}; "
                           "give a commit, tag or branch of this repository (git log --oneline)") from None
    dest.mkdir(parents=True, exist_ok=True)
    tar_path = dest / "core.tar"
    tar_path.write_bytes(blob)
    with tarfile.open(tar_path) as tar:
        tar.extractall(dest, filter="data")
    tar_path.unlink()
    return dest


class Worker:
    """One tree's worker process (WORKER), its root first on sys.path."""

    def __init__(self, name: str, root: Path, script: Path):
        self.name = name
        self.root = root
        self.proc = subprocess.Popen([sys.executable, str(script)], cwd=root, text=True, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     env={**os.environ, "PYTHONPATH": str(root)})

    def ask(self, **cmd) -> dict:
        self.proc.stdin.write(json.dumps(cmd) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            err = self.proc.stderr.read().strip().splitlines()
            raise AdagridError(f"the {self.name} tree's worker failed: {err[-1] if err else 'no output'}")
        return json.loads(line)

    def close(self):
        if self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.wait(timeout=60)


def scene_source(name: str) -> dict:
    """How a worker gets scene ``name``: core.bench.primary.bench_scene_source,
    a file's path made absolute (the workers run elsewhere), a generator
    checked here, before any worker starts."""
    from core.bench.primary import bench_scene_source, spd_dir
    from core.scene.generators import GENERATORS

    src = bench_scene_source(name)
    if src["path"] is not None:
        return {**src, "path": str(Path(src["path"]).resolve())}
    if src["generator"] not in GENERATORS:
        raise AdagridError(f"scene {name!r}: not a file, an SPD name under {spd_dir()} or a generator "
                           f"({', '.join(sorted(GENERATORS))})")
    return src


def _rays(name: str, size: int, path: Path) -> int:
    """Write the bench's eye and shadow rays of scene ``name`` to ``path`` (.npz); returns the eye rays' count."""
    from core.accel.factory import build_accel
    from core.accel.query import intersect_prims
    from core.bench.compare import primary_rays, shadow_rays
    from core.bench.primary import load_bench_scene
    from core.render.tiles import scene_camera

    scene = load_bench_scene(name)[0]
    o, d = primary_rays(scene_camera(scene).with_size(size, size))
    t, _ = intersect_prims(scene, build_accel(scene, "adaptive"), o, d)
    so, sd, stmax = shadow_rays(scene, o, d, t)
    np.savez(path, o=o, d=d, so=so, sd=sd, stmax=stmax)
    return len(o)


def compare(rev: str, scenes, size: int = 384, rounds: int = 7, render: bool = False,
            build: bool = False) -> list[dict]:
    """One row per scene: per measure (eye, shadow, render, build) each tree's
    fastest seconds per ray (per render, per build: adaptive grids, that
    tree's defaults, one thread) and the speed-up old / new."""
    rows = []
    with tempfile.TemporaryDirectory(prefix="adagrid-ab-") as tmp:
        tmp = Path(tmp)
        old_root = export_tree(rev, tmp / "old")
        script = tmp / "worker.py"
        script.write_text(WORKER, encoding="utf-8")
        workers = [Worker("old", old_root, script), Worker("new", Path(__file__).resolve().parents[2], script)]
        try:
            for name in scenes:
                source = scene_source(name)
                n_eye = _rays(name, size, tmp / "rays.npz")
                got = {}
                for w in workers:
                    where = w.ask(op="setup", rays=str(tmp / "rays.npz"), answers=str(tmp / f"{w.name}.npz"),
                                  render=render, **source)["core"]
                    if not Path(where).resolve().is_relative_to(w.root.resolve()):
                        raise AdagridError(f"the {w.name} worker imported {where}, not its tree under {w.root}")
                    got[w.name] = np.load(tmp / f"{w.name}.npz")
                a, b = got["old"], got["new"]
                if not np.array_equal(a["tri"], b["tri"]):
                    raise AdagridError(f"{name}: the two trees read different geometry; compare on a scene both read alike")
                for key in ("t", "p", "occ") + (("image",) if render else ()):
                    if not np.array_equal(a[key], b[key]):
                        raise AdagridError(f"{name}: the two trees' answers differ ({key}); "
                                           "the comparison is only of equal answers")
                n_shadow = len(a["occ"])
                measures = ("eye", "shadow") + (("render",) if render else ()) + (("build",) if build else ())
                best = {(w.name, m): math.inf for w in workers for m in measures}
                for r in range(rounds):
                    for m in measures:
                        for w in (workers if r % 2 == 0 else workers[::-1]):
                            best[(w.name, m)] = min(best[(w.name, m)], w.ask(op="time", what=m)["s"])
                count = {"eye": n_eye, "shadow": max(1, n_shadow), "render": 1, "build": 1}
                row = {"scene": name}
                for m in measures:
                    old, new = best[("old", m)] / count[m], best[("new", m)] / count[m]
                    row[m] = {"old": old, "new": new, "speedup": old / new}
                rows.append(row)
        finally:
            for w in workers:
                w.close()
    return rows


def table(rev: str, rows: list[dict]) -> str:
    """Markdown: per scene and measure, the fastest times and the speed-up."""
    lines = [f"working tree against {rev}: fastest time per ray (per render, per build), speed-up old / new", "",
             "| scene | measure | old | new | speed-up |", "|---|---|---|---|---|"]
    for row in rows:
        for m, r in row.items():
            if m == "scene":
                continue
            unit, scale = ("s", 1.0) if m in ("render", "build") else ("ns", 1e9)
            lines.append(f"| {row['scene']} | {m} | {r['old'] * scale:.4g} {unit} | {r['new'] * scale:.4g} {unit} "
                         f"| {r['speedup']:.3f}x |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m core.bench.ab", description=__doc__.split("\n\n")[0])
    ap.add_argument("rev", help="the old tree: a commit, tag or branch")
    ap.add_argument("--scenes", nargs="+", default=["teapot", "tetra", "gears"],
                    help="SPD names, scene files or generator:size (default teapot tetra gears)")
    ap.add_argument("--size", type=int, default=384, help="eye rays size x size (default 384)")
    ap.add_argument("--rounds", type=int, default=7, help="interleaved timed rounds (default 7)")
    ap.add_argument("--render", action="store_true", help="time whole renders too (corners, 1 thread)")
    ap.add_argument("--build", action="store_true", help="time the adaptive build too (1 thread)")
    ap.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    args = ap.parse_args(argv)
    if args.size < 1 or args.rounds < 1:
        ap.error("--size and --rounds must be at least 1")
    try:
        rows = compare(args.rev, args.scenes, args.size, args.rounds, args.render, args.build)
    except AdagridError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(table(args.rev, rows))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
