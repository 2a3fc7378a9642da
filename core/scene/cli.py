"""``adagrid info`` and ``adagrid generate``."""

from __future__ import annotations

import json
import sys
import warnings

from core.errors import AdagridError
from core.scene.nff import CONE_FORMS
from core.scene.model import MAT_IOR, MAT_KD, MAT_KS, MAT_SHINE, MAT_T, Scene


def register(subparsers) -> None:
    p = subparsers.add_parser("info", help="describe a scene file: counts, bounds, lights, materials, camera, hash")
    p.add_argument("scene", metavar="SCENE", help="scene file (NFF, OBJ, PLY, STL, OFF, glTF/GLB)")
    p.add_argument("--format", default=None, help="file format, when the extension does not say it")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=_info)

    g = subparsers.add_parser("generate", help="write a procedural test scene as NFF")
    g.add_argument("name", metavar="NAME", help="generator name (see the error for the list)")
    g.add_argument("--size", type=int, default=None, help="size / recursion level (generator's default if omitted)")
    g.add_argument("-o", "--output", required=True, metavar="FILE.nff", help="NFF file to write")
    g.add_argument("--cone-form", choices=CONE_FORMS, default="spd",
                   help="how cones are written: 'spd' on one line as the SPD programs write them "
                        "(default), 'nff' as the NFF document shows them (c, then base and apex lines)")
    g.set_defaults(func=_generate)


def describe(scene: Scene) -> dict:
    """The facts ``adagrid info`` reports, as plain JSON-able values."""
    b = scene.bounds()
    cam = scene.camera
    return {
        "name": scene.name,
        "hash": scene.content_hash(),
        "primitives": {
            "triangles": scene.n_triangles, "spheres": scene.n_spheres, "cones": scene.n_cones,
            "total": scene.n_prims,
        },
        "source_primitives": dict(scene.source_counts(), total=scene.n_source),
        "dropped_degenerate": scene.dropped_degenerate,
        "smooth_triangles": int(scene.tri_smooth.sum()),
        "bounds": {"lo": [float(x) for x in b[:3]], "hi": [float(x) for x in b[3:]]},
        "lights": [{"position": [float(x) for x in l[:3]], "colour": [float(x) for x in l[3:]]} for l in scene.lights],
        "materials": [
            {"colour": [float(x) for x in m[:3]], "kd": float(m[MAT_KD]), "ks": float(m[MAT_KS]),
             "shine": float(m[MAT_SHINE]), "t": float(m[MAT_T]), "ior": float(m[MAT_IOR])}
            for m in scene.materials
        ],
        "background": [float(x) for x in scene.background],
        "camera": None if cam is None else {
            "from": list(cam.eye), "at": list(cam.at), "up": list(cam.up), "angle": cam.angle,
            "hither": cam.hither, "resolution": [cam.width, cam.height],
        },
        "nodes": len(scene.node_names),
    }


_PLURAL = {"triangle": "triangles", "polygon": "polygons", "patch": "patches", "sphere": "spheres", "cone": "cones"}


def _v(xs) -> str:
    return " ".join(f"{x:.6g}" for x in xs)


def _info(args) -> int:
    from core.scene.io import load_scene

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scene = load_scene(args.scene, format=args.format)
    for w in caught:
        print(f"adagrid info: warning: {w.message}", file=sys.stderr)
    d = describe(scene)
    if args.json:
        print(json.dumps(d, indent=2))
        return 0
    p, s = d["primitives"], d["source_primitives"]
    out = [
        f"scene       {args.scene}",
        f"hash        {d['hash']}",
        f"primitives  {p['total']:,}: {p['triangles']:,} triangles ({d['smooth_triangles']:,} smooth), "
        f"{p['spheres']:,} spheres, {p['cones']:,} cones",
        f"sources     {s['total']:,}: " + ", ".join(f"{s[k]:,} {_PLURAL[k]}" for k in s if k != "total" and s[k]),
        f"dropped     {d['dropped_degenerate']:,} degenerate triangles",
        f"bounds      {_v(d['bounds']['lo'])}  ..  {_v(d['bounds']['hi'])}",
        f"background  {_v(d['background'])}",
        f"lights      {len(d['lights'])}",
    ]
    out += [f"  l {_v(l['position'])}  colour {_v(l['colour'])}" for l in d["lights"]]
    out.append(f"materials   {len(d['materials'])}")
    out += [f"  f {_v(m['colour'])}  Kd {m['kd']:g} Ks {m['ks']:g} shine {m['shine']:g} T {m['t']:g} ior {m['ior']:g}"
            for m in d["materials"]]
    cam = d["camera"]
    if cam is None:
        out.append("camera      none")
    else:
        out.append(f"camera      from {_v(cam['from'])}  at {_v(cam['at'])}  up {_v(cam['up'])}  "
                   f"angle {cam['angle']:g}  hither {cam['hither']:g}  {cam['resolution'][0]}x{cam['resolution'][1]}")
    if d["nodes"]:
        out.append(f"nodes       {d['nodes']}: " + ", ".join(scene.node_names[:10]) + (" ..." if d["nodes"] > 10 else ""))
    print("\n".join(out))
    return 0


def _generate(args) -> int:
    from core.scene import generators
    from core.scene.nff import write_nff

    if args.name not in generators.GENERATORS:
        raise AdagridError(f"unknown scene generator {args.name!r}; choose one of {', '.join(sorted(generators.GENERATORS))}")
    scene = generators.generate(args.name, args.size)
    write_nff(scene, args.output, cone_form=args.cone_form)
    print(f"wrote {args.output}: {scene.n_source:,} source primitives, {scene.n_prims:,} primitives, hash {scene.content_hash()[:16]}",
          file=sys.stderr)
    return 0
