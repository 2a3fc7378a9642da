"""Where a query kernel's time goes, line by line: a sampling profile of the
compiled numba code.

    python -m core.bench.kernel_profile SCENE [--query closest|any|render|build] [--accel adaptive] [--size 256] [--seconds 10] [--top 25]

SCENE is a scene file (NFF, OBJ, ...), an SPD name, or ``generator:size``
(``teapot:160``): core.bench.primary.load_bench_scene.
The rays are the eye rays of the scene's view, ``size`` x ``size`` in tile
order (core.bench.compare.primary_rays), or for ``--query any`` the shadow
rays from their hits to every light (core.bench.compare.shadow_rays), or
for ``--query render`` the scene's whole Whitted render at ``size`` x
``size`` (SPD shading, corner sampling: eye, shadow, reflected and refracted
rays), or for ``--query build`` the build of ``--accel`` (adaptive or
regular: the samples of its binning kernel count,
``core.accel._adaptive_grids.voxelize_family`` or
``core.accel._grid_build._fill_kernel`` and what they call; the rest of the
build is outside); one thread.

With DWARF line tables numba keeps reference counts that its optimised build
prunes: kernels that run with reference counting (the build's, unlike the
queries') show NRT_incref / NRT_decref samples here, up to a quarter of the
gears' build, that the real build does not pay.

How: a child process sets ``NUMBA_DEBUGINFO=1`` and a numba cache of its
own (a temporary folder, so the project's cached kernels are left alone and
the kernel is compiled with DWARF line tables, a few minutes), writes the
kernel's object code and the run-time address of each of its functions, and
repeats the query for ``seconds`` while ``perf record -e cpu-clock`` (a
timer, so no hardware counters are needed) samples its instruction pointer.
Each sample maps through the function it falls in and the object code's
line table to a source line (line 0, compiler-made code, goes to the line
before it), and each line to its function and labelled block: the ``# ---``
comments that cut the long kernels into phases.  The blocks add up to three
parts (``PARTS``, by source file): traversal, primitive tests, and the rest
of the kernel (for a render: the ray tree, shading and the pixel loop).

Needs ``perf`` (Debian: linux-perf), ``readelf`` and ``objdump`` (binutils).
Line tables of optimised code are approximate at the edges of inlined
functions: read a block's share, not a single line's, and think of a few
per cent as noise.
"""

from __future__ import annotations

import argparse
import ast
import bisect
import collections
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: Sampling rate of ``perf record`` (samples per second of CPU time).
FREQUENCY = 4000
TOOLS = ("perf", "readelf", "objdump")
#: Source file -> the part of a query or render its lines belong to.
PARTS = {"_traverse.py": "traversal", "_robust.py": "traversal", "_bvh_kernels.py": "traversal",
         "_packet.py": "traversal", "_prims.py": "primitive tests",
         "_grid_build.py": "grid build", "_adaptive_grids.py": "grid build"}
OTHER_PART = "ray tree, shading, ray set-up and the rest"


def _child(args) -> int:
    """In the child (NUMBA_DEBUGINFO set): write ``out/kernel.o`` and
    ``out/symbols.json``, then repeat the query under perf."""
    import warnings

    from numba.core.errors import NumbaDebugInfoWarning

    warnings.simplefilter("ignore", NumbaDebugInfoWarning)  # numba's own helpers, whose source it cannot find
    from core.accel import query
    from core.accel.factory import build_accel
    from core.bench.compare import primary_rays, shadow_rays
    from core.bench.primary import load_bench_scene
    from core.render import _kernels
    from core.render.options import RenderOptions
    from core.render.tiles import num_threads, render_image, scene_camera

    out = Path(args.out)
    scene, _ = load_bench_scene(args.scene)
    accel = build_accel(scene, args.accel)
    o, d = primary_rays(scene_camera(scene).with_size(args.size, args.size))
    with num_threads(1):
        if args.query == "build":
            from core.accel import _adaptive_grids, _grid_build

            kernels = {"adaptive": _adaptive_grids.voxelize_family, "regular": _grid_build._fill_kernel}
            if args.accel not in kernels:
                raise SystemExit(f"kernel_profile: --query build profiles the grid builds: --accel {' or '.join(kernels)}")
            rays = scene.n_prims
            run = lambda: build_accel(scene, args.accel)  # noqa: E731
            kernel = kernels[args.accel]
        elif args.query == "render":
            camera = scene_camera(scene).with_size(args.size, args.size)
            opts = RenderOptions(sampling="corners")
            stats = render_image(scene, accel, camera, opts, threads=1)[1]
            rays = stats["rays"]["total"]
            run = lambda: render_image(scene, accel, camera, opts, threads=1)  # noqa: E731
            kernel = _kernels._trace_worker
        elif args.query == "closest":
            rays = len(o)
            run = lambda: query.intersect_prims(scene, accel, o, d)  # noqa: E731
            kernel = query._CLOSEST[False, True]
        else:
            so, sd, smax = shadow_rays(scene, o, d, query.intersect_prims(scene, accel, o, d)[0])
            rays = len(so)
            run = lambda: query.occluded(scene, accel, so, sd, 0.0, smax)  # noqa: E731
            kernel = query._ANY[False, True]
        run()  # compile
        (cres,) = kernel.overloads.values()
        lib = cres.library
        obj = out / "kernel.o"
        obj.write_bytes(lib._get_compiled_object())
        symbols = {}
        for name, _, _ in _functions(obj):
            try:
                address = lib.get_pointer_to_function(name)
            except Exception:  # a symbol the library does not export
                continue
            if address:
                symbols[name] = address
        (out / "symbols.json").write_text(json.dumps(symbols))
        perf = subprocess.Popen(["perf", "record", "-q", "-e", "cpu-clock", "-F", str(FREQUENCY),
                                 "-p", str(os.getpid()), "-o", str(out / "perf.data")])
        time.sleep(0.5)  # perf attaches
        t0, calls = time.perf_counter(), 0
        while time.perf_counter() - t0 < args.seconds or calls == 0:
            run()
            calls += 1
        perf.send_signal(2)
        if perf.wait() not in (0, -2) or not (out / "perf.data").is_file():
            raise SystemExit("kernel_profile: perf record could not sample this process (as a user, it needs "
                             "kernel.perf_event_paranoid <= 1: sysctl kernel.perf_event_paranoid=1)")
    (out / "run.json").write_text(json.dumps({"calls": calls, "rays": rays}))
    return 0


def _functions(obj: Path) -> list[tuple[str, int, int]]:
    """(name, offset in its section, size) of every function in ``obj``."""
    out = []
    for line in subprocess.run(["readelf", "-sW", str(obj)], capture_output=True, text=True, check=True).stdout.splitlines():
        f = line.split()
        if len(f) >= 8 and f[3] == "FUNC" and f[6].isdigit() and int(f[2]) > 0:
            out.append((f[7], int(f[1], 16), int(f[2])))
    return out


def _line_table(obj: Path) -> list[tuple[int, str, int]]:
    """Sorted (offset, source file name, line) rows of ``obj``'s DWARF line table."""
    rows = []
    text = subprocess.run(["objdump", "--dwarf=decodedline", str(obj)], capture_output=True, text=True, check=True).stdout
    for line in text.splitlines():
        m = re.match(r"(\S+\.py)\s+(\d+|-)\s+(0x[0-9a-f]+|\d+)", line)
        if m:
            rows.append((int(m.group(3), 0), m.group(1), 0 if m.group(2) == "-" else int(m.group(2))))
    rows.sort()
    return rows


class _Blocks:
    """Source line -> "function: block" label, from each file's syntax tree
    and its ``# ---`` comments (the kernels' labelled phases)."""

    def __init__(self, root: Path):
        self.root = root
        self.files: dict[str, tuple[list[str], list[tuple[int, int, str]]]] = {}

    def _file(self, name: str):
        if name not in self.files:
            paths = sorted(self.root.rglob(name))
            lines, spans = [], []
            if paths:
                src = paths[0].read_text()
                lines = src.splitlines()
                for node in ast.walk(ast.parse(src)):
                    if isinstance(node, ast.FunctionDef):
                        spans.append((node.lineno, node.end_lineno, node.name))
            self.files[name] = (lines, spans)
        return self.files[name]

    def source(self, name: str, line: int) -> str:
        lines, _ = self._file(name)
        return lines[line - 1].strip() if 0 < line <= len(lines) else ""

    def label(self, name: str, line: int) -> str:
        lines, spans = self._file(name)
        inner = [s for s in spans if s[0] <= line <= s[1]]
        if not inner:
            return name
        lo, _, fn = max(inner)  # the innermost function starts last
        block = ""
        for k in range(line - 1, lo - 1, -1):
            m = re.match(r"\s*# --- (.*?)(?:[:.]|$)", lines[k]) if k < len(lines) else None
            if m:
                block = ": " + m.group(1)
                break
        return fn + block


def attribute(out: Path, root: Path) -> dict:
    """The samples of a child run in ``out``, mapped to source lines, blocks and parts:
    {"samples", "outside", "lines": [(share, file, line, source)], "blocks": [(share, label)],
    "parts": [(share, part)]} (samples outside the kernel in no part)."""
    obj = out / "kernel.o"
    runtime = json.loads((out / "symbols.json").read_text())
    ranges = sorted((runtime[n], runtime[n] + size, off) for n, off, size in _functions(obj) if n in runtime)
    starts = [r[0] for r in ranges]
    rows = _line_table(obj)
    offsets = [r[0] for r in rows]
    ips = subprocess.run(["perf", "script", "-i", str(out / "perf.data"), "-F", "ip"],
                         capture_output=True, text=True, check=True).stdout.split()
    lines = collections.Counter()
    outside = 0
    for ip in (int(x, 16) for x in ips):
        k = bisect.bisect_right(starts, ip) - 1
        if k < 0 or ip >= ranges[k][1]:
            outside += 1
            continue
        j = bisect.bisect_right(offsets, ip - ranges[k][0] + ranges[k][2]) - 1
        while j > 0 and rows[j][2] == 0:  # compiler-made code: the line before it
            j -= 1
        if j < 0:
            outside += 1
            continue
        lines[rows[j][1], rows[j][2]] += 1
    total = max(len(ips), 1)
    blocks_of = _Blocks(root)
    blocks = collections.Counter()
    parts = collections.Counter()
    for (name, line), n in lines.items():
        blocks[blocks_of.label(name, line)] += n
        parts[PARTS.get(name, OTHER_PART)] += n
    return {
        "samples": len(ips), "outside": outside,
        "lines": [(n / total, name, line, blocks_of.source(name, line)) for (name, line), n in lines.most_common()],
        "blocks": [(n / total, label) for label, n in blocks.most_common()],
        "parts": [(n / total, part) for part, n in parts.most_common()],
    }


def report(result: dict, top: int) -> str:
    out = [f"{result['samples']} samples, {result['outside'] / max(result['samples'], 1):.1%} outside the kernel", "",
           "| share | part |", "| --- | --- |"]
    out += [f"| {s:.1%} | {part} |" for s, part in result["parts"]]
    out += ["", "| share | function: block |", "| --- | --- |"]
    out += [f"| {s:.1%} | {label} |" for s, label in result["blocks"]]
    out += ["", "| share | line | source |", "| --- | --- | --- |"]
    out += [f"| {s:.1%} | {name}:{line} | `{src[:72]}` |" for s, name, line, src in result["lines"][:top]]
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m core.bench.kernel_profile", description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", help="a scene file, an SPD name, or generator:size (teapot:160)")
    ap.add_argument("--query", choices=("closest", "any", "render", "build"), default="closest",
                    help="eye rays (closest), shadow rays (any), a whole render (render) or the accel's build (build)")
    ap.add_argument("--accel", default="adaptive", help="accel kind (default adaptive)")
    ap.add_argument("--size", type=int, default=256, help="eye rays (or a render's pixels) per side (default 256)")
    ap.add_argument("--seconds", type=float, default=10.0, help="sampling time (default 10)")
    ap.add_argument("--top", type=int, default=25, help="source lines listed (default 25)")
    ap.add_argument("--out", help=argparse.SUPPRESS)  # the child's folder
    args = ap.parse_args(argv)
    if args.out:
        return _child(args)
    missing = [t for t in TOOLS if shutil.which(t) is None]
    if missing:
        raise SystemExit(f"kernel_profile needs {', '.join(missing)}: install linux-perf and binutils")
    with tempfile.TemporaryDirectory(prefix="adagrid-kprof-") as tmp:
        env = dict(os.environ, NUMBA_DEBUGINFO="1", NUMBA_CACHE_DIR=str(Path(tmp) / "numba"))
        child = [sys.executable, "-m", "core.bench.kernel_profile", args.scene, "--query", args.query, "--accel", args.accel,
                 "--size", str(args.size), "--seconds", str(args.seconds), "--out", tmp]
        if subprocess.run(child, env=env).returncode != 0:
            raise SystemExit("kernel_profile: the profiled query failed (its error is above)")
        result = attribute(Path(tmp), Path(__file__).resolve().parents[1])
        run = json.loads((Path(tmp) / "run.json").read_text())
    what = {"render": "render", "build": "build"}.get(args.query, f"{args.query} query")
    of = "primitives" if args.query == "build" else "rays"
    print(f"{args.scene}, {args.accel}, {what}: {run['calls']} calls of {run['rays']} {of}\n")
    print(report(result, args.top))
    return 0


if __name__ == "__main__":
    sys.exit(main())
