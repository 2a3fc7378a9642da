"""The numerical stress suite's runner (issue 7): every stress scene, every
acceleration structure, the hard ray families, compared with a reference.

``run_stress(...)`` is what ``adagrid bench --stress`` prints and what
``python -m core.bench.stress`` runs; the tests in tests/core/stress/test_stress_*.py
use the same rays (``stress_rays``) and the same mismatch rule
(``mismatches``), so a row with zero mismatches here is a case the suite
passes.

Mismatch rule (issue 3): an accel's nearest hit (t, prim) matches the
reference (t_ref, prim_ref) when both miss, or both hit with
|t - t_ref| <= 1e-9 |t_ref| and either prim == prim_ref or prim is also hit
at t_ref by its own primitive test (a tie).  The project's tie rule
(equal t: the smaller primitive index wins) makes every accel agree with
brute force bit for bit, which the tests assert on top of the rule.

Directions: t is measured in units of the direction, so the suite's rays keep
whatever length they are made with, including components of 1e-300 and 1e300
(the facade rescales them exactly; see core.accel.query).

Run: ``python -m core.bench.stress [--case C ...] [--accel S ...]
[--rays N] [--repeat R]``; exit status 1 when any row has a mismatch.
"""

from __future__ import annotations

import argparse
import sys
from typing import NamedTuple

import numpy as np

from core.accel._prims import hit_prim
from core.accel.layout import KIND_BVH, KIND_GRID, NSTATS, STAT_GRID_ENTRIES, STAT_STEPS, geometry_of
from core.accel.query import intersect_prims
from core.accel.factory import build_accel
from core.bench.timing import run_times
from core.scene.stress_scenes import STRESS_SCENES

#: Relative tolerance on t of the mismatch rule (issue 3).
T_REL = 1e-9

#: (label, kind, params) of every accel the suite runs.
ACCELS = (
    ("brute", "brute", {}),
    ("regular_cubic", "regular", {"resolution": "cubic"}),
    ("regular_axis", "regular", {"resolution": "axis"}),
    ("adaptive", "adaptive", {}),
    ("adaptive_l2", "adaptive", {"max_levels": 2}),
    ("bvh", "bvh", {}),
)


class Rays(NamedTuple):
    """A batch of rays: origins, directions float64 (n, 3), tmin float64 (n,),
    and the family (str) each came from, object (n,)."""

    o: np.ndarray
    d: np.ndarray
    tmin: np.ndarray
    family: np.ndarray


def build_all(scene, accels=ACCELS) -> dict:
    """label -> Accel for every entry of ``accels``."""
    return {label: build_accel(scene, kind, **params) for label, kind, params in accels}


# -- rays -------------------------------------------------------------------------


def _unit_rows(v):
    n = np.linalg.norm(v, axis=1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def grid_planes(accel, grid: int = 0) -> list[np.ndarray]:
    """The voxel boundary coordinates of grid ``grid`` of a grid accel, per
    axis: three float64 arrays of r + 1 values, computed as the traversal
    does (lo + i * cell size)."""
    box, res = accel.grid_box[grid], accel.grid_res[grid]
    out = []
    for a in range(3):
        cs = (box[a + 3] - box[a]) / res[a]
        out.append(box[a] + np.arange(res[a] + 1) * cs)
    return out


def stress_rays(scene, accels: dict | None = None, n: int = 256, seed: int = 0) -> Rays:
    """The suite's ray families over ``scene`` (about ``n`` rays each where a
    family is random; the deterministic families add what they need):

    - ``random``: origins in and around the box, aimed at primitive centres;
    - ``axis``: exactly axis-parallel (the other components 0.0 or -0.0),
      through primitive centres, from outside the box and from inside;
    - ``voxel``: along voxel edges (two coordinates on voxel planes) and
      through voxel corners, from each grid accel's root and first child;
    - ``graze``: tangent to spheres (through a silhouette point) and through
      cone rim points;
    - ``surface``: starting exactly on a primitive (triangle centroid and
      vertex, sphere pole), tmin 0;
    - ``inside``: from sphere centres and random points inside the box;
    - ``corner``: from the 8 corners of the scene box;
    - ``far``: from 1e8 away, aimed at primitive centres;
    - ``extreme``: direction components of 1e-300, 5e-324 (denormal) and
      1e300, 1e150 alongside ordinary ones.
    """
    rng = np.random.default_rng(seed)
    box = scene.bounds()
    lo, hi = box[:3], box[3:]
    span = hi - lo
    size = max(float(span.max()), 1e-300 if scene.n_prims else 1.0)
    mid = 0.5 * (lo + hi)
    pb = scene.prim_bounds()
    centres = 0.5 * (pb[:, :3] + pb[:, 3:]) if len(pb) else mid[None]
    fam: dict[str, list] = {}

    def add(name, o, d, tmin=0.0):
        o = np.asarray(o, np.float64).reshape(-1, 3)
        d = np.asarray(d, np.float64).reshape(-1, 3)
        keep = np.any(d != 0.0, axis=1) & np.all(np.isfinite(o), axis=1) & np.all(np.isfinite(d), axis=1)
        tm = np.broadcast_to(np.asarray(tmin, np.float64), (len(o),))
        fam.setdefault(name, []).append((o[keep], d[keep], tm[keep]))

    pick = lambda k: centres[rng.integers(0, len(centres), k)]  # noqa: E731

    # random
    o = lo - 0.3 * span + 1.6 * span * rng.random((n, 3))
    o = np.where(span > 0, o, lo + size * (rng.random((n, 3)) - 0.5))
    add("random", o, pick(n) - o)

    # axis-parallel, +-0.0 in the other components
    for a in range(3):
        for sign in (1.0, -1.0):
            c = pick(max(n // 6, 4))
            o = c.copy()
            o[:, a] = (lo[a] - 0.5 * size) if sign > 0 else (hi[a] + 0.5 * size)
            d = np.where(rng.random((len(c), 3)) < 0.5, 0.0, -0.0)
            d[:, a] = sign
            add("axis", o, d)
            inside = lo + span * rng.random((len(c), 3))
            add("axis", inside, d)

    # voxel edges and corners of every grid accel
    for st in (accels or {}).values():
        acc = st.arrays
        if int(acc.kind[0]) != KIND_GRID:
            continue
        for g in sorted({0, min(1, len(acc.grid_box) - 1)}):
            planes = grid_planes(acc, g)
            gl, gh = acc.grid_box[g, :3], acc.grid_box[g, 3:]
            gs = max(float((gh - gl).max()), 1e-300)
            for a in range(3):
                b, c = (a + 1) % 3, (a + 2) % 3
                k = max(n // 12, 4)
                o = np.empty((k, 3))
                o[:, b] = rng.choice(planes[b], k)
                o[:, c] = rng.choice(planes[c], k)
                o[:, a] = gl[a] - 0.25 * gs
                d = np.zeros((k, 3))
                d[:, a] = 1.0
                add("voxel", o, d)
            # through the corners: from a corner, along a diagonal of the cells
            cells = (gh - gl) / acc.grid_res[g]
            k = max(n // 8, 4)
            o = np.stack([rng.choice(p, k) for p in planes], axis=1)
            d = cells * np.where(rng.random((k, 3)) < 0.5, -1.0, 1.0)
            d[:, cells == 0] = 1.0
            add("voxel", o, d)

    # grazing: sphere silhouettes, cone rims
    nt, ns = scene.n_triangles, scene.n_spheres
    if ns:
        i = rng.integers(0, ns, n // 2)
        c, r = scene.spheres[i, :3], scene.spheres[i, 3:4]
        d = _unit_rows(rng.standard_normal((len(i), 3)))
        u = _unit_rows(np.cross(d, rng.standard_normal((len(i), 3))))
        p = c + r * u
        add("graze", p - 3.0 * r * d, d)
        add("graze", p, d)  # from the tangent point itself
    if scene.n_cones:
        i = rng.integers(0, scene.n_cones, n // 2)
        cone = scene.cones[i]
        end = rng.random(len(i)) < 0.5
        ctr = np.where(end[:, None], cone[:, 4:7], cone[:, 0:3])
        rad = np.where(end, cone[:, 7], cone[:, 3])[:, None]
        w = _unit_rows(cone[:, 4:7] - cone[:, 0:3])
        u = _unit_rows(np.cross(w, rng.standard_normal((len(i), 3))))
        p = ctr + rad * u
        d = _unit_rows(rng.standard_normal((len(i), 3)))
        add("graze", p - 2.0 * (rad + 1.0) * d, d)

    # starting on a surface
    if nt:
        i = rng.integers(0, nt, n // 2)
        tri = scene.tri_vertices[i]
        add("surface", tri.mean(axis=1), rng.standard_normal((len(i), 3)))
        add("surface", tri[:, 0], rng.standard_normal((len(i), 3)))
    if ns:
        i = rng.integers(0, ns, n // 4)
        pole = scene.spheres[i, :3].copy()
        pole[:, 2] += scene.spheres[i, 3]
        add("surface", pole, rng.standard_normal((len(i), 3)))

    # inside spheres and the box
    if ns:
        i = rng.integers(0, ns, n // 4)
        add("inside", scene.spheres[i, :3], rng.standard_normal((len(i), 3)))
    add("inside", lo + span * rng.random((n // 2, 3)), rng.standard_normal((n // 2, 3)))

    # box corners
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    add("corner", corners, mid - corners + (corners == mid) * 1.0)
    add("corner", np.repeat(corners, 4, axis=0), rng.standard_normal((32, 3)))

    # very long rays from far away
    far = _unit_rows(rng.standard_normal((n // 2, 3))) * 1e8 + mid
    add("far", far, pick(n // 2) - far)

    # denormal and huge components
    k = max(n // 8, 6)
    o = lo - 0.3 * span + 1.6 * span * rng.random((k, 3))
    d = pick(k) - o
    for tiny in (1e-300, 5e-324):
        dt = d.copy()
        dt[:, rng.integers(0, 3)] = tiny
        add("extreme", o, dt)
    for big in (1e300, 1e150, 1e-150):
        add("extreme", o, d * big)

    os_, ds, ts, fs = [], [], [], []
    for name, parts in fam.items():
        for o, d, tm in parts:
            os_.append(o)
            ds.append(d)
            ts.append(tm)
            fs.append(np.full(len(o), name, dtype=object))
    return Rays(np.concatenate(os_), np.concatenate(ds), np.concatenate(ts), np.concatenate(fs))


# -- comparison ---------------------------------------------------------------------


def mismatches(scene, rays: Rays, ref_t, ref_p, t, p) -> np.ndarray:
    """Indices (int64) of the rays where (t, p) breaks the mismatch rule
    against the reference (ref_t, ref_p); see the module doc."""
    ref_hit = ref_p >= 0
    hit = p >= 0
    bad = ref_hit != hit
    both = ref_hit & hit
    tol = np.where(both, T_REL * np.abs(ref_t), 0.0)
    with np.errstate(invalid="ignore"):  # inf - inf where both miss
        bad |= both & ~(np.abs(t - ref_t) <= tol)
    geom = geometry_of(scene)
    for i in np.flatnonzero(both & ~bad & (p != ref_p)):
        o, d = rays.o[i], rays.d[i]
        tq = hit_prim(geom, int(p[i]), o[0], o[1], o[2], d[0], d[1], d[2], rays.tmin[i], np.inf)
        if not abs(tq - ref_t[i]) <= tol[i]:
            bad[i] = True
    return np.flatnonzero(bad)


def step_bound(accel) -> int:
    """Most traversal steps (STAT_STEPS) one query may take.

    Grids: a ray crosses at most rx + ry + rz - 2 voxels of a grid (each step
    advances one index monotonically), and enters each grid at most once
    (mailboxed), so the bound is that sum over every grid.  BVH: each node is
    visited at most once.  Brute force takes no steps."""
    acc = accel.arrays
    kind = int(acc.kind[0])
    if kind == KIND_GRID:
        return int(np.maximum(acc.grid_res.sum(axis=1) - 2, 1).sum())
    if kind == KIND_BVH:
        return int(len(acc.node_info))
    return 0


def per_query_steps(scene, accel, rays: Rays, index) -> np.ndarray:
    """int64 (k, 2): (steps, grid entries) of each ray ``index`` traced alone."""
    out = np.zeros((len(index), 2), np.int64)
    for j, i in enumerate(index):
        c = np.zeros(NSTATS, np.int64)
        intersect_prims(scene, accel, rays.o[i:i + 1], rays.d[i:i + 1], rays.tmin[i:i + 1], counters=c)
        out[j] = c[STAT_STEPS], c[STAT_GRID_ENTRIES]
    return out


def cells_of(accel) -> int:
    """Voxels of all grids of an accel together (0 for brute / BVH)."""
    acc = accel.arrays
    return int(np.prod(acc.grid_res, axis=1).sum()) if len(acc.grid_res) else 0


# -- the runner -------------------------------------------------------------------------


class Row(NamedTuple):
    case: str
    accel: str
    rays: int
    mismatches: int
    seconds: float


def run_stress(cases=None, accels=None, *, rays: int = 256, seed: int = 0, repeat: int = 1) -> list[Row]:
    """Trace every case's ``stress_rays`` through every accel; one Row
    per (case, accel): rays traced, mismatches against brute force, and
    the best-of-``repeat`` seconds of the query (the build and the kernel
    compilation excluded: a warm-up query runs first).

    ``cases``: names of core.scene.stress_scenes.STRESS_SCENES (None: all);
    ``accels``: labels of ACCELS (None: all)."""
    names = list(STRESS_SCENES) if cases is None else list(cases)
    unknown = [c for c in names if c not in STRESS_SCENES]
    chosen = [s for s in ACCELS if accels is None or s[0] in accels]
    if unknown or (accels is not None and len(chosen) != len(set(accels))):
        from core.errors import AdagridError

        raise AdagridError(
            f"stress: unknown case or accel; cases: {', '.join(STRESS_SCENES)}; "
            f"accels: {', '.join(s[0] for s in ACCELS)}"
        )
    rows = []
    for case in names:
        scene = STRESS_SCENES[case]()
        built = build_all(scene, chosen)
        rs = stress_rays(scene, built, rays, seed)
        brute = build_accel(scene, "brute")
        ref_t, ref_p = intersect_prims(scene, brute, rs.o, rs.d, rs.tmin)
        for label, st in built.items():
            intersect_prims(scene, st, rs.o[:8], rs.d[:8], rs.tmin[:8])
            times, (t, p) = run_times(lambda: intersect_prims(scene, st, rs.o, rs.d, rs.tmin), repeat)
            bad = mismatches(scene, rs, ref_t, ref_p, t, p)
            rows.append(Row(case, label, len(rs.o), len(bad), min(times)))
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m core.bench.stress", description=__doc__.splitlines()[0])
    parser.add_argument("--case", action="append", help="a stress case (repeatable; default all)")
    parser.add_argument("--accel", action="append", help="an accel label (repeatable; default all)")
    parser.add_argument("--rays", type=int, default=256, help="rays per random family (default 256)")
    parser.add_argument("--repeat", type=int, default=3, help="timing repeats, best kept (default 3)")
    args = parser.parse_args(argv)
    rows = run_stress(args.case, args.accel, rays=args.rays, repeat=args.repeat)
    print(f"{'case':20s} {'accel':14s} {'rays':>7s} {'mismatch':>8s} {'ms':>9s}")
    for r in rows:
        print(f"{r.case:20s} {r.accel:14s} {r.rays:7d} {r.mismatches:8d} {1e3 * r.seconds:9.3f}")
    return 1 if any(r.mismatches for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
