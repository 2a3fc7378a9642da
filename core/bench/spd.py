"""SPD conformance: the published ray counts of the Standard Procedural
Databases, and this tracer's counts beside them.

``python -m core.bench.spd [--dir ../shared/spd] [--scenes balls,gears,...] [--json FILE]``

renders every SPD file found by the SPD testing procedure (the Readme's
"Testing Procedures": 513 x 513 corner rays of a 512 x 512 image, tree depth
5, core.render's rules) and prints a Markdown table of the counts against
both published tables, with the test's verdict per scene.

Two tables exist, and they differ by more than their tracers' noise:

- ``HAINES``: Eric Haines' own tracer (SPD Readme, "Database Analysis"):
  eye hits, reflection, refraction and shadow rays; no lattice row.
- ``HAVRAN``: V. Havran and F. Sixta's GOLEM (docs/havran_stats_grids.txt of
  the package, as listed in ../shared/spd/README.md): eye rays, eye hits,
  shadow rays, blocked shadow rays, secondary rays, secondary hits.

``CONFORMANCE`` states the bar every scene is held to, with one rule set for
all: eye hits within ``EYE_HITS_WITHIN`` rays of Havran's (they follow from
the camera and the geometry alone), shadow and secondary rays within
``HAINES_WITHIN`` of Haines' table or ``HAVRAN_WITHIN`` of Havran's.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

#: Havran & Sixta: eye, eye hits, shadow, shadow blocked, secondary, secondary hits.
HAVRAN = {
    "balls": (263_169, 263_169, 959_244, 285_178, 179_884, 134_368),
    "gears": (263_169, 245_332, 2_088_012, 1_057_557, 494_338, 365_338),
    "lattice": (263_169, 261_170, 1_180_774, 943_159, 243_210, 178_786),
    "mount": (263_169, 173_685, 361_037, 74_555, 710_436, 472_351),
    "rings": (263_169, 263_169, 1_077_336, 510_719, 312_879, 175_688),
    "teapot": (263_169, 161_546, 406_340, 34_757, 226_235, 67_688),
    "tetra": (263_169, 49_950, 46_262, 5_538, 0, 0),
    "tree": (263_169, 169_907, 1_110_323, 47_506, 0, 0),
}
HAVRAN_COUNTS = ("eye", "eye_hits", "shadow", "shadow_blocked", "secondary", "secondary_hits")

#: Haines: eye hits, reflection rays, refraction rays, shadow rays.
HAINES = {
    "balls": (263_169, 175_095, 0, 954_368),
    "gears": (245_086, 304_643, 207_564, 2_246_955),
    "mount": (173_125, 354_769, 354_769, 412_922),
    "rings": (263_169, 315_236, 0, 1_085_002),
    "teapot": (161_120, 225_248, 0, 407_656),
    "tetra": (49_788, 0, 0, 46_112),
    "tree": (169_836, 0, 0, 1_097_419),
}
HAINES_COUNTS = ("eye_hits", "reflected", "refracted", "shadow")

EYE_HITS_WITHIN = 3  #: rays
HAINES_WITHIN = 0.015  #: relative, shadow and secondary rays
HAVRAN_WITHIN = 0.01  #: relative, shadow and secondary rays
CONFORMANCE = (f"eye hits within {EYE_HITS_WITHIN} of Havran's; shadow and secondary rays within "
               f"{HAINES_WITHIN:.1%} of Haines' or {HAVRAN_WITHIN:.0%} of Havran's")


def published(name: str, count: str) -> tuple[int | None, int | None]:
    """(Haines', Havran's) figure of ``count`` for scene ``name``: one of
    "shadow", "secondary" (reflected + refracted) or a column of either
    table; None where a table has no such figure."""
    haines = havran = None
    if name in HAINES:
        row = dict(zip(HAINES_COUNTS, HAINES[name]))
        row["secondary"] = row["reflected"] + row["refracted"]
        haines = row.get(count)
    if name in HAVRAN:
        havran = dict(zip(HAVRAN_COUNTS, HAVRAN[name])).get(count)
    return haines, havran


def off(got: int, want: int) -> float:
    """Relative distance of ``got`` from ``want`` (0 when both are 0)."""
    if got == want:
        return 0.0
    return abs(got - want) / want if want else float("inf")


def conforms(name: str, count: str, got: int) -> bool:
    """Whether ``got`` meets CONFORMANCE for ``count`` ("eye_hits", "shadow" or "secondary")."""
    haines, havran = published(name, count)
    if count == "eye_hits":
        return havran is not None and abs(got - havran) <= EYE_HITS_WITHIN
    return ((havran is not None and off(got, havran) <= HAVRAN_WITHIN)
            or (haines is not None and off(got, haines) <= HAINES_WITHIN))


def counts(scene, accel) -> dict:
    """The SPD procedure's ray counts of ``scene``'s own view: core.render's
    ray stats plus "secondary" and "secondary_hits" (reflected + refracted)."""
    from core.render.options import RenderOptions
    from core.render.tiles import render_image

    _, stats = render_image(scene, accel, options=RenderOptions(sampling="corners", max_depth=5), tile=128)
    r = dict(stats["rays"])
    r["secondary"] = r["reflected"] + r["refracted"]
    r["secondary_hits"] = r["reflected_hits"] + r["refracted_hits"]
    return r


def _cell(got: int, want: int | None) -> str:
    if want is None:
        return "—"
    return f"{want:,} ({(got - want) / want:+.2%})" if want else f"{want:,}"


def report(rows: dict) -> str:
    """Markdown: one line per scene, our counts against both tables."""
    out = [
        "| scene | eye hits (Havran) | shadow rays | vs Haines | vs Havran | secondary rays | vs Haines | vs Havran | conforms |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, r in rows.items():
        _, eye = published(name, "eye_hits")
        ok = all(conforms(name, c, r[c]) for c in ("eye_hits", "shadow", "secondary"))
        cells = [name, f"{r['eye_hits']:,} ({r['eye_hits'] - eye:+d})" if eye is not None else f"{r['eye_hits']:,}"]
        for c in ("shadow", "secondary"):
            haines, havran = published(name, c)
            cells += [f"{r[c]:,}", _cell(r[c], haines), _cell(r[c], havran)]
        cells.append("yes" if ok else "**no**")
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def add_scene_arguments(ap) -> None:
    """The options of a command over the SPD files of a folder (``each_scene``)."""
    ap.add_argument("--dir", default="../shared/spd", help="folder of SPD .nff files (default ../shared/spd)")
    ap.add_argument("--scenes", default=None, help="comma-separated names (default: every .nff there)")
    ap.add_argument("--accel", default="adaptive", help="accel to trace with (default adaptive)")


def each_scene(args):
    """``(name, scene, accel)`` for every SPD file ``args`` names
    (add_scene_arguments), built with ``args.accel``, reporting each done on
    stderr.  SystemExit naming the folder when it holds none."""
    from core.accel.factory import build_accel
    from core.scene.io import load_scene

    folder = Path(args.dir)
    names = args.scenes.split(",") if args.scenes else sorted(p.stem for p in folder.glob("*.nff"))
    if not names:
        raise SystemExit(f"no .nff files in {folder}: give --dir the folder of the SPD files")
    for name in names:
        scene = load_scene(folder / f"{name}.nff")
        yield name, scene, build_accel(scene, args.accel)
        print(f"  {name}: done", file=sys.stderr, flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m core.bench.spd", description=__doc__.split("\n\n")[0])
    add_scene_arguments(ap)  # (the counts do not depend on --accel)
    ap.add_argument("--json", default=None, metavar="FILE", help="also write the counts as JSON")
    args = ap.parse_args(argv)
    rows = {name: counts(scene, accel) for name, scene, accel in each_scene(args)}
    print(f"SPD conformance ({CONFORMANCE}):\n")
    print(report(rows))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
