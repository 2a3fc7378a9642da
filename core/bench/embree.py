"""Embree 4 (through ``embreex``, the ``adagrid[embree]`` extra) as a
comparator on triangle scenes: the same rays as ours, Mrays/s, and how far
its nearest-hit distances agree with ours.

``embreex`` is imported lazily: without it, ``embree_status()`` says why and
the bench prints that its Embree rows are skipped.

Threads.  embreex traces a batch in a serial Cython loop of
``rtcIntersect1`` / ``rtcOccluded1`` calls, so Embree's tracing figures are
single-thread.  Its BVH build (``rtcCommitScene``) runs on TBB, whose pool is
sized from the CPU affinity mask when it starts; the build here runs with the
calling thread pinned to one CPU (``os.sched_setaffinity``), so TBB's
workers, created then and inheriting the mask, share that one CPU.
``THREADS_NOTE`` says this in the report.

Precision.  Embree works in float32 (vertices, rays, t), ours in float64, so
its distances differ from ours by float32 rounding; the report gives the
fraction of rays whose distances agree within ``REL_TOL`` relative (and
within 1e-4, to show the size of the rest).
"""

from __future__ import annotations

import os
from contextlib import contextmanager

import numpy as np

from core.bench.timing import seconds

REL_TOL = 1e-6  #: relative tolerance on t of the agreement figure (issue 6)
LOOSE_TOL = 1e-4  #: a second, looser tolerance, reported beside it
EMBREE_MISS = 1e30  #: embreex leaves tfar at 1e37 on a miss; anything above this is a miss
THREADS_NOTE = ("Embree: tracing single-threaded (embreex's serial rtcIntersect1/rtcOccluded1 loop); "
                "BVH build pinned to one CPU (sched_setaffinity before TBB starts)")
INSTALL_HINT = "pip install 'adagrid[embree]'"


def embree_status() -> tuple[bool, str]:
    """(available, message): whether ``embreex`` imports, and its version or
    what to install."""
    try:
        import embreex  # noqa: F401
        from embreex import rtcore
    except ImportError as err:
        return False, f"embreex not installed ({err.name or err}); {INSTALL_HINT} to add the Embree rows"
    try:
        version = repr(rtcore.EmbreeDevice())
    except Exception as err:  # a broken wheel: say so, never fail the bench
        return False, f"embreex imports but cannot make a device: {err}"
    from importlib.metadata import version as pkg_version

    return True, f"embreex {pkg_version('embreex')}, {version}"


def is_triangle_scene(scene) -> bool:
    """Embree rows are made only for scenes of triangles alone."""
    return scene.n_triangles > 0 and scene.n_spheres == 0 and scene.n_cones == 0


@contextmanager
def one_cpu():
    """Pin the calling thread (and the threads it starts) to one of its CPUs."""
    getter = getattr(os, "sched_getaffinity", None)
    if getter is None:
        yield
        return
    before = getter(0)
    os.sched_setaffinity(0, {min(before)})
    try:
        yield
    finally:
        os.sched_setaffinity(0, before)


class EmbreeTracer:
    """An Embree scene over ``scene``'s triangles, in global primitive order
    (Embree's primID is our primitive index).

    ``intersect(o, d)``: float32 (n, 3) origins and directions, tnear 0 ->
    (t float64 (n,) with inf on a miss, prim int64 (n,) with -1 on a miss).
    ``occluded(o, d, tfar)``: tfar float32 (n,) -> bool (n,).
    ``build_s``: seconds to build (commit) the BVH."""

    name = "embree"
    threads = 1

    def __init__(self, scene):
        from embreex import mesh_construction, rtcore, rtcore_scene

        tri = np.ascontiguousarray(scene.tri_vertices, dtype=np.float32)

        def build():
            self._device = rtcore.EmbreeDevice()
            self._scene = rtcore_scene.EmbreeScene(self._device)
            self._mesh = mesh_construction.TriangleMesh(self._scene, tri)
            # embreex commits on the first query: make that part of the build.
            probe = np.zeros((1, 3), np.float32)
            self._scene.run(probe, probe + np.float32(1.0), query="DISTANCE")

        with one_cpu():
            self.build_s = seconds(build)[0]

    def intersect(self, o, d):
        out = self._scene.run(o, d, output=1)
        t = out["tfar"].astype(np.float64)
        prim = out["primID"].astype(np.int64)
        miss = (prim < 0) | (t > EMBREE_MISS)
        t[miss] = np.inf
        prim[miss] = -1
        return t, prim

    def occluded(self, o, d, tfar):
        return self._scene.run(o, d, dists=np.ascontiguousarray(tfar, np.float32), query="OCCLUDED") != -1


def compare_hits(t_ours, t_theirs, rel: float = REL_TOL) -> dict:
    """Agreement of two tracers' nearest-hit distances on the same rays.

    ``t_ours``, ``t_theirs``: float64 (n,), inf on a miss.  A ray agrees when
    both miss, or both hit with |t_theirs - t_ours| <= rel * t_ours.
    Returns rays, agree (count), fraction, hit_mismatch (one hits, the other
    misses), and fraction_loose (the same at LOOSE_TOL)."""
    a = np.asarray(t_ours, np.float64)
    b = np.asarray(t_theirs, np.float64)
    ha, hb = np.isfinite(a), np.isfinite(b)
    both = ha & hb
    with np.errstate(invalid="ignore"):  # inf - inf where both miss; those rays are decided by ~ha & ~hb
        diff = np.abs(b - a)
    scale = np.abs(a)
    tight = (~ha & ~hb) | (both & (diff <= rel * scale))
    loose = (~ha & ~hb) | (both & (diff <= LOOSE_TOL * scale))
    n = len(a)
    return {
        "rays": int(n),
        "agree": int(tight.sum()),
        "fraction": float(tight.mean()) if n else 1.0,
        "fraction_loose": float(loose.mean()) if n else 1.0,
        "hit_mismatch": int((ha != hb).sum()),
    }


def compare_occlusion(ours, theirs) -> dict:
    """Agreement of two shadow queries: rays, agree, fraction."""
    a = np.asarray(ours, bool)
    b = np.asarray(theirs, bool)
    same = a == b
    return {"rays": int(len(a)), "agree": int(same.sum()), "fraction": float(same.mean()) if len(a) else 1.0}


def embree_row(scene, primary, shadow, ours: dict, timed, repeats: int, tracer_factory=EmbreeTracer) -> dict:
    """The Embree comparator's figures on the bench's own rays.

    ``primary``: (origins, directions) float64 (n, 3), tnear 0 (the bench
    moves each origin to its ray's tmin); ``shadow``: (origins, directions,
    tmax) with tmax float64 (m,).  ``ours``: ``{"primary_t": float64 (n,),
    "shadow": bool (m,)}`` from one of our exact accels.  ``timed(fn,
    repeats)`` -> (timing dict, result), the bench's timer.  ``tracer_factory
    (scene)`` builds the tracer (tests pass a fake one).

    Returns build_s, primary_mrays_s and shadow_mrays_s (timing dicts of
    Mrays/s), agreement (compare_hits), shadow_agreement (compare_occlusion),
    threads."""
    o = np.ascontiguousarray(primary[0], np.float32)
    d = np.ascontiguousarray(primary[1], np.float32)
    so = np.ascontiguousarray(shadow[0], np.float32)
    sd = np.ascontiguousarray(shadow[1], np.float32)
    stmax = np.ascontiguousarray(shadow[2], np.float32)
    builds = []
    tracer = None
    for _ in range(max(1, repeats)):
        tracer = tracer_factory(scene)
        builds.append(tracer.build_s)
    build = {"median": float(np.median(builds)), "min": float(min(builds)), "max": float(max(builds))}
    tp, (t, _) = timed(lambda: tracer.intersect(o, d), repeats)
    ts, occ = timed(lambda: tracer.occluded(so, sd, stmax), repeats)
    return {
        "build_s": build,
        "primary_mrays_s": rate(len(o), tp),
        "shadow_mrays_s": rate(len(so), ts),
        "agreement": compare_hits(ours["primary_t"], t),
        "shadow_agreement": compare_occlusion(ours["shadow"], occ),
        "threads": int(getattr(tracer, "threads", 1)),
    }


def rate(n: int, timing: dict) -> dict:
    """Mrays/s of ``n`` rays from a timing dict of seconds: the median rate
    from the median time; min rate from the slowest run, max from the fastest."""
    return {
        "median": n / timing["median"] / 1e6,
        "min": n / timing["max"] / 1e6,
        "max": n / timing["min"] / 1e6,
    }
