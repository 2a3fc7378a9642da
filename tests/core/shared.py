"""What the core tests share: random scenes and rays, the comparison of an
accel against brute force, the accels every exactness test runs, and a small
scene of every primitive kind and material effect for the renderer."""

from __future__ import annotations

import numpy as np

from core.accel import build_accel
from core.accel.query import intersect_prims
from core.scene.model import Camera, Scene

#: (kind, params) of the accels the exactness tests run, and their test ids.
ACCELS = [("regular", {"resolution": "cubic"}), ("regular", {"resolution": "axis", "density": 2.0}),
          ("adaptive", {}), ("bvh", {})]
IDS = [f"{k}-{'-'.join(map(str, p.values()))}" if p else k for k, p in ACCELS]

MATS = [
    # r, g, b, Kd, Ks, shine, T, ior
    [0.9, 0.9, 0.8, 0.8, 0.0, 1.0, 0.0, 1.0],  # 0 matte ground
    [1.0, 0.3, 0.2, 0.5, 0.5, 30.0, 0.0, 1.0],  # 1 mirror-ish
    [0.9, 1.0, 0.9, 0.1, 0.1, 80.0, 0.8, 1.5],  # 2 glass
    [0.2, 0.5, 1.0, 0.7, 0.3, 8.0, 0.0, 1.0],  # 3 smooth patch / cone
]


def random_scene(rng, n_tri=0, n_sph=0, n_cone=0, *, spread=10.0, size=0.5, clusters=0) -> Scene:
    """A scene of small random primitives in [0, spread]^3; with ``clusters``
    > 0 the primitive centres gather around that many points (the
    teapot-in-a-stadium shape of scene that adaptive grids are for)."""

    def centres(k):
        if clusters:
            hubs = rng.random((clusters, 3)) * spread
            return hubs[rng.integers(0, clusters, k)] + rng.normal(size=(k, 3)) * spread * 0.01
        return rng.random((k, 3)) * spread

    tri = centres(n_tri)[:, None, :] + rng.normal(size=(n_tri, 3, 3)) * size
    sph = np.c_[centres(n_sph), rng.random(n_sph) * size + 1e-3]
    base = centres(n_cone)
    apex = base + rng.normal(size=(n_cone, 3)) * size
    radii = rng.random((n_cone, 2)) * size * 0.5
    radii[rng.random(n_cone) < 0.2, 1] = 0.0  # some pointed cones
    cyl = rng.random(n_cone) < 0.3
    radii[cyl, 1] = radii[cyl, 0]  # some cylinders
    cone = np.c_[base, radii[:, 0] + 1e-3, apex, radii[:, 1]]
    return Scene.from_arrays(
        tri_vertices=tri,
        spheres=sph,
        sphere_inside=rng.random(n_sph) < 0.2,
        cones=cone,
        cone_inside=rng.random(n_cone) < 0.2,
    )


def random_rays(rng, box, n):
    """(origins, directions) float64 (n, 3): a mix of rays from around and
    inside ``box`` (6,), random directions, a share of them axis-parallel
    with exact 0.0 and -0.0 components."""
    lo, hi = np.asarray(box[:3]), np.asarray(box[3:])
    ext = np.maximum(hi - lo, 1e-3)
    o = lo - 0.5 * ext + rng.random((n, 3)) * 2.0 * ext
    target = lo + rng.random((n, 3)) * ext
    d = target - o
    d[np.all(d == 0, axis=1)] = 1.0
    k = n // 4
    axis = rng.integers(0, 3, k)
    sign = np.where(rng.random(k) < 0.5, -1.0, 1.0)
    dd = np.where(rng.random((k, 3)) < 0.5, 0.0, -0.0)
    dd[np.arange(k), axis] = sign
    d[:k] = dd
    return o, d


def assert_matches_brute(scene, accel, o, d, tmin=0.0, tmax=np.inf, *, reference=None):
    """Nearest hits of ``accel`` equal brute force on every ray: the same
    primitive (ties resolve to the smaller index everywhere) and the same t.
    ``reference``: brute force's (t, prim) for these rays, if already traced.
    Returns brute force's (t, prim)."""
    if reference is None:
        reference = intersect_prims(scene, build_accel(scene, "brute"), o, d, tmin, tmax)
    tb, pb = reference
    ts, ps = intersect_prims(scene, accel, o, d, tmin, tmax)
    with np.errstate(invalid="ignore"):
        bad = np.flatnonzero((pb != ps) | ~((tb == ts) | (np.abs(tb - ts) <= 1e-9 * np.abs(tb))))
    if len(bad):
        i = bad[0]
        raise AssertionError(
            f"{accel.kind}: {len(bad)} of {len(o)} rays differ from brute force; first: ray {i} "
            f"o={o[i].tolist()} d={d[i].tolist()} brute (t={tb[i]!r}, prim={pb[i]}) vs (t={ts[i]!r}, prim={ps[i]})"
        )
    return tb, pb


def mixed_scene(camera=None, lights=((4.0, -3.0, 5.0, 1.0, 1.0, 1.0), (-3.0, -2.0, 4.0, 1.0, 0.8, 0.6))) -> Scene:
    """Every primitive kind, reflection, refraction, smooth normals, two lights."""
    ground = [[[-4, -4, -1], [4, -4, -1], [4, 4, -1]], [[-4, -4, -1], [4, 4, -1], [-4, 4, -1]]]
    # A bent smooth quad: vertex normals disagree with the face normals.
    patch = [[[-2.5, 1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, 2.0, 0.5]], [[-2.5, 1.0, -1.0], [-1.0, 2.0, 0.5], [-2.5, 2.0, 0.5]]]
    pn = [[[0, -0.6, 0.8], [0.3, -0.7, 0.65], [0.2, -0.9, 0.4]], [[0, -0.6, 0.8], [0.2, -0.9, 0.4], [-0.1, -0.8, 0.6]]]
    return Scene.from_arrays(
        tri_vertices=ground + patch,
        tri_normals=[np.zeros((3, 3))] * 2 + pn,
        tri_smooth=[0, 0, 1, 1],
        spheres=[[0.0, 0.0, 0.0, 0.8], [1.5, 0.7, -0.4, 0.6], [-0.6, -1.4, -0.6, 0.4]],
        cones=[[2.2, -1.0, -1.0, 0.3, 2.2, -1.0, 0.2, 0.1]],
        prim_material=[0, 0, 3, 3, 1, 2, 0, 3],
        materials=MATS,
        lights=list(lights),
        background=(0.1, 0.2, 0.4),
        camera=camera or Camera(eye=(0.3, -6.0, 2.0), at=(0.0, 0.0, -0.3), up=(0, 0, 1), angle=45.0, hither=0.01, width=23, height=19),
    )


def block_rays(eye, at, n=48, fov=0.9, block=8):
    """Eye rays of an n x n view from ``eye`` towards ``at``, in ``block`` x
    ``block`` tiles (the order packets want)."""
    eye = np.asarray(eye, float)
    fwd = np.asarray(at, float) - eye
    fwd /= np.linalg.norm(fwd)
    up = np.array([0.0, 0.0, 1.0]) if abs(fwd[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    right = np.cross(fwd, up)
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    ii, jj = np.meshgrid(np.arange(n), np.arange(n))
    order = np.lexsort(((ii % block).ravel(), (jj % block).ravel(), (ii // block).ravel(), (jj // block).ravel()))
    s = (np.arange(n) - (n - 1) / 2) / n * fov
    d = fwd[None] + s[ii.ravel()][:, None] * right[None] - s[jj.ravel()][:, None] * up[None]
    d = np.ascontiguousarray(d[order])
    return np.ascontiguousarray(np.broadcast_to(eye, d.shape)), d
