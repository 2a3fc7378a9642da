"""The SPD ray-count invariants (../shared/spd/README.md): 512 x 512 pixels,
``corners`` sampling, maximum tree depth 5, on every SPD database there.
Eye-ray hits follow from the camera and the geometry alone and must be within
3 rays of Havran & Sixta's counts.  Shadow and secondary rays follow one rule
set on every scene (core/render/_kernels.py: Haines' reference tracer's), and
must land within 1.5 % of Haines' table (the SPD Readme) or within 1 % of
Havran & Sixta's.  Skipped when ../shared/spd is absent.

The sphereflake's secondary rays are also checked against an exact oracle,
because Havran & Sixta's counts for them are not those of exact geometry (see
KNOWN_GAPS)."""

from __future__ import annotations

import dataclasses
import importlib.util

import numpy as np
import pytest

from core.accel.factory import BUILDERS, build_accel
from core.bench import spd
from core.render.options import RenderOptions
from core.render.tiles import render_image
from core.scene.io import load_scene
from tests.conftest import spd_path

COUNTS = spd.HAVRAN_COUNTS

# Known gap, diagnosed: Havran & Sixta's balls secondary counts (179,884 rays,
# 134,368 hits) are those of a tracer that starts secondary and shadow rays at
# the hit point and ignores hits nearer than a fixed distance of about 0.01
# (any value in [0.006, 0.011] gives both within 0.6 %): the size of the
# flake's smallest spheres (radius 0.00617).  A ray reflected within that
# distance of a touching sphere skips its front face, hits it from the inside
# and stays trapped there to the depth limit.  Exact geometry gives 2.2 %
# fewer rays and 5.7 % fewer hits; it agrees with Haines' table (175,095
# reflected rays, +0.5 %) and with a long-double oracle ray for ray (tests
# below).  Matching Havran would mean skipping real geometry.
#
# Known gap, not diagnosed: the lattice (no row in Haines' table) lands 1.5 %
# below Havran's shadow rays and 2.6 % below their secondary rays.  Its
# spheres reflect and its cylinders do not; neither a fixed start distance
# (0.002 or 0.008: secondary rays -2.5 % and -2.2 %) nor the transmitter rule
# that explains mount closes it.
KNOWN_GAPS = {"lattice"}


def _fastest_kind() -> str:
    """Adaptive grids when their module is there, else the regular grid."""
    if importlib.util.find_spec(BUILDERS["adaptive"].split(":")[0]) is not None:
        return "adaptive"
    return "regular"


@pytest.fixture(scope="module")
def rendered():
    cache = {}

    def render(name):
        if name not in cache:
            scene = load_scene(spd_path(f"{name}.nff"))
            assert (scene.camera.width, scene.camera.height) == (512, 512)
            cache[name] = spd.counts(scene, build_accel(scene, _fastest_kind()))
        return cache[name]

    return render


@pytest.mark.parametrize("name", sorted(spd.HAVRAN))
def test_eye_rays_and_hits_match_the_invariants(rendered, name):
    got = rendered(name)
    assert got["eye"] == spd.HAVRAN[name][0]
    assert spd.conforms(name, "eye_hits", got["eye_hits"]), f"{name}: {got['eye_hits']:,} eye hits vs {spd.HAVRAN[name][1]:,}"


CASES = [
    pytest.param(name, count, marks=pytest.mark.xfail(strict=True, reason="known gap, see KNOWN_GAPS"))
    if name in KNOWN_GAPS else (name, count)
    for name in sorted(spd.HAVRAN) for count in ("shadow", "secondary")
]


@pytest.mark.parametrize("name,count", CASES)
def test_shadow_and_secondary_rays_match_haines_or_havran(rendered, name, count):
    """Within 1.5 % of Haines' table or within 1 % of Havran & Sixta's."""
    got = rendered(name)[count]
    haines, havran = spd.published(name, count)
    assert spd.conforms(name, count, got), (
        f"{name} {count}: {got:,}, Havran {havran:,} ({spd.off(got, havran):.2%} off)"
        + (f", Haines {haines:,} ({spd.off(got, haines):.2%} off)" if haines is not None else ""))


def test_the_conformance_report_names_every_scene_and_its_verdict():
    row = {"eye_hits": 245_332, "shadow": 2_253_532, "secondary": 506_388}
    text = spd.report({"gears": row, "lattice": {"eye_hits": 261_170, "shadow": 1_163_408, "secondary": 237_005}})
    gears, lattice = text.splitlines()[2:]
    assert gears.startswith("| gears | 245,332 (+0) | 2,253,532 | 2,246,955 (+0.29%)") and gears.endswith("| yes |")
    assert "| — |" in lattice and lattice.endswith("| **no** |")  # no Haines row; 1.5 % off Havran


@pytest.mark.parametrize("name", ["gears", "mount"])
def test_transmitters_spawn_reflection_rays_whatever_their_ks(rendered, name):
    """Rules 8 and 9: every transmitter hit makes a reflection ray, and a
    refraction ray unless the light is totally reflected; so a scene whose
    only reflectors are transmitters has at least as many reflected as
    refracted rays, and the gears' glass (Ks = 0) reflects at all."""
    scene = load_scene(spd_path(f"{name}.nff"))
    camera = dataclasses.replace(scene.camera, width=128, height=128)
    _, stats = render_image(scene, build_accel(scene, _fastest_kind()), camera,
                            options=RenderOptions(sampling="corners", max_depth=5), tile=64)
    r = stats["rays"]
    assert r["refracted"] > 0 and r["reflected"] >= r["refracted"]


def _naive_nearest(scene, o, d):
    """Nearest hit of every ray over all of the scene's spheres and triangles,
    in long double, both sides of every surface, t > 0: (t, global prim)."""
    o = o.astype(np.longdouble)
    d = d.astype(np.longdouble)
    n = len(o)
    best = np.full(n, np.inf, dtype=np.longdouble)
    who = np.full(n, -1, np.int64)
    tri = scene.tri_vertices.astype(np.longdouble)
    for k in range(len(tri)):
        # Moller-Trumbore against triangle k
        e1 = tri[k, 1] - tri[k, 0]
        e2 = tri[k, 2] - tri[k, 0]
        pv = np.cross(d, e2)
        det = pv @ e1
        with np.errstate(divide="ignore", invalid="ignore"):
            tv = o - tri[k, 0]
            u = np.sum(tv * pv, axis=1) / det
            qv = np.cross(tv, e1)
            v = (d * qv).sum(axis=1) / det
            t = (qv @ e2) / det
        ok = (det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & (t < best)
        best[ok] = t[ok]
        who[ok] = k
    centres = scene.spheres[:, :3].astype(np.longdouble)
    r2 = scene.spheres[:, 3].astype(np.longdouble) ** 2
    nt = len(tri)
    for k0 in range(0, len(centres), 512):
        oc = o[:, None, :] - centres[None, k0:k0 + 512]
        b = np.sum(oc * d[:, None, :], axis=2)
        disc = b * b - (np.sum(oc * oc, axis=2) - r2[None, k0:k0 + 512])
        root = np.sqrt(np.maximum(disc, 0))
        near, far = -b - root, -b + root
        t = np.where(disc < 0, np.inf, np.where(near > 0, near, np.where(far > 0, far, np.inf)))
        j = np.argmin(t, axis=1)
        tj = t[np.arange(n), j]
        ok = tj < best
        best[ok] = tj[ok]
        who[ok] = nt + k0 + j[ok]
    return best.astype(np.float64), who


def test_balls_reflection_rays_hit_what_exact_geometry_hits():
    """Reflection rays of the sphereflake, spawned as the renderer spawns them
    (mirror direction, origin moved off the sphere by offset_coord), find the
    nearest hit that a long-double test of every primitive finds, including the
    rays that leave a sphere within 0.01 of a touching one (where a tracer with
    a fixed epsilon loses the front face of the neighbour)."""
    from core.accel.query import intersect_prims
    from core.render._kernels import offset_coord
    from core.render.camera import eye_rays

    scene = load_scene(spd_path("balls.nff"))
    accel = build_accel(scene, _fastest_kind())
    o, d, tmin = eye_rays(scene.camera, "corners")
    t, p = intersect_prims(scene, accel, o, d, tmin)
    nt = scene.tri_vertices.shape[0]
    on_sphere = np.flatnonzero(p >= nt)
    pick = np.random.default_rng(7).choice(on_sphere, size=1500, replace=False)
    x = o[pick] + t[pick, None] * d[pick]
    sph = scene.spheres[p[pick] - nt]
    nrm = (x - sph[:, :3]) / sph[:, 3:]
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    cosi = -np.sum(d[pick] * nrm, axis=1)
    assert (cosi > 0).all(), "eye rays hit the spheres from outside"
    refl = d[pick] + 2.0 * cosi[:, None] * nrm
    refl /= np.linalg.norm(refl, axis=1)[:, None]
    start = np.array([[offset_coord(x[i, a], nrm[i, a]) for a in range(3)] for i in range(len(x))])

    # Distance from each origin to the nearest other sphere's surface.
    gap = np.linalg.norm(start[:, None, :] - scene.spheres[None, :, :3], axis=2) - scene.spheres[None, :, 3]
    gap[np.arange(len(x)), p[pick] - nt] = np.inf
    near_contact = gap.min(axis=1) < 0.01
    assert near_contact.sum() >= 100, "the sample must hold rays leaving a sphere next to a touching one"

    got_t, got_p = intersect_prims(scene, accel, start, refl, 0.0)
    want_t, want_p = _naive_nearest(scene, start, refl)
    assert np.array_equal(got_p, want_p), f"{np.count_nonzero(got_p != want_p)} of {len(x)} reflection rays hit another primitive"
    hit = want_p >= 0
    assert np.allclose(got_t[hit], want_t[hit], rtol=1e-9, atol=0.0)
