"""Batched ray queries: the public ``core.intersect`` and ``core.occluded``.

Each facade validates and prepares in Python, then one ``prange`` kernel runs
the rays in small chunks dealt round-robin to one worker per thread
(core._parallel), each worker with its own Scratch, so a query allocates per
worker and never per ray.  Results do not depend on the schedule.  The passes
over the whole batch outside the trace (the check for bad rays, the map to
source primitives) run on the same schedule, so no serial pass caps a big
batch's speedup.

Directions may have any finite, non-zero magnitude, from subnormal components
to ones near float64's largest value, and t is always in units of the
caller's direction.  The kernels square direction components (sphere and cone
quadratics), which overflows or underflows at such magnitudes, so each ray is
rescaled by an exact power of two (its largest component into [1, 2), tmin
and tmax alike) and t scaled back, per ray inside the query kernels (as
numpy passes over the batch that cost ~90 ns per ray, about a tenth of a
primary ray's trace).  A power-of-two rescaling
changes no rounding, so for ordinary directions the results are bit-identical
to the unscaled trace; a component over ~1e-308 times smaller than the
largest may flush to zero, a change far below the direction's own precision,
and so does a component below 2^-1022 times the largest (it would be
subnormal after rescaling: a slope no geometry in float64's range resolves).
A hit whose t in the caller's units would overflow float64 lies beyond every
finite tmax and is reported as a miss.
"""

from __future__ import annotations

import math

import numpy as np
from numba import literally, njit, prange

from core._jit import INLINE, JIT, KERNEL, PJIT
from core._parallel import schedule
from core.accel._packet import coherent, new_packet, packet_hits
from core.accel._traverse import any_hit, closest_hit, new_scratch
from core.accel.layout import LANES, NSTATS, AccelArrays, geometry_of
from core.errors import AdagridError

TINY = 2.0**-1022  #: smallest normal float64: rescaled direction components below it count as 0


@njit(**INLINE)
def _scaled(dx, dy, dz, lo, hi):
    """The ray rescaled (module doc): ``(dx, dy, dz) 2^-e, lo 2^e, hi 2^e, e``
    with e such that the largest |component| lies in [1, 2)."""
    m = max(abs(dx), abs(dy), abs(dz))
    if m >= 1.0 and m < 2.0:
        e = 0
    elif m >= 0.5 and m < 1.0:
        # Unit directions: the same exact power-of-two scaling as ldexp, by
        # multiplication (the libm calls cost ~20 ns per ray).
        e = -1
        dx *= 2.0
        dy *= 2.0
        dz *= 2.0
        lo *= 0.5
        hi *= 0.5
    else:
        e = math.frexp(m)[1] - 1
        dx = math.ldexp(dx, -e)
        dy = math.ldexp(dy, -e)
        dz = math.ldexp(dz, -e)
        lo = math.ldexp(lo, e)
        hi = math.ldexp(hi, e)
    # Subnormal after rescaling: a slope of < 2^-1022 that no geometry within
    # float64's range can resolve, but whose reciprocals overflow and whose
    # products lose their bits in the kernels.  Taken as (signed) zero.
    if abs(dx) < TINY:
        dx = math.copysign(0.0, dx)
    if abs(dy) < TINY:
        dy = math.copysign(0.0, dy)
    if abs(dz) < TINY:
        dz = math.copysign(0.0, dz)
    return dx, dy, dz, lo, hi, e


@njit(**INLINE)
def _load(pk, es, o, d, tmin, tmax, i, n):
    """Rays i..i+n-1 into lanes 0..n-1 of ``pk``, rescaled (``_scaled``; the
    exponents into ``es``)."""
    for l in range(n):
        r = i + l
        dx, dy, dz, lo, hi, e = _scaled(d[r, 0], d[r, 1], d[r, 2], tmin[r], tmax[r])
        pk.o[0, l] = o[r, 0]
        pk.o[1, l] = o[r, 1]
        pk.o[2, l] = o[r, 2]
        pk.d[0, l] = dx
        pk.d[1, l] = dy
        pk.d[2, l] = dz
        pk.tmin[l] = lo
        pk.tmax[l] = hi
        es[l] = e


@njit(**INLINE)
def _unscaled(t, p, e):
    """A hit (t, prim) of a ray rescaled by 2^-e (``_scaled``) in the
    caller's units: (t 2^-e, p), a miss where that overflows."""
    if p >= 0:
        t = t if e == 0 else (t * 2.0 if e == -1 else math.ldexp(t, -e))
        if math.isinf(t):
            p = -1  # beyond float64's range: past every finite tmax
    return t, p


@njit(**INLINE)
def _closest_each(geom, acc, s, o, d, tmin, tmax, i0, i1, out_t, out_p):
    """Nearest hits of rays i0..i1-1 ray by ray, straight from the arrays."""
    for r in range(i0, i1):
        dx, dy, dz, lo, hi, e = _scaled(d[r, 0], d[r, 1], d[r, 2], tmin[r], tmax[r])
        t, p = closest_hit(geom, acc, s, o[r, 0], o[r, 1], o[r, 2], dx, dy, dz, lo, hi)
        out_t[r], out_p[r] = _unscaled(t, p, e)


@njit(**INLINE)
def _any_each(geom, acc, s, o, d, tmin, tmax, i0, i1, out):
    """Any hits of rays i0..i1-1 ray by ray, straight from the arrays."""
    for r in range(i0, i1):
        dx, dy, dz, lo, hi, e = _scaled(d[r, 0], d[r, 1], d[r, 2], tmin[r], tmax[r])
        out[r] = any_hit(geom, acc, s, o[r, 0], o[r, 1], o[r, 2], dx, dy, dz, lo, hi)


@njit(**KERNEL)
def _closest_rays(geom, acc, s, pk, es, o, d, tmin, tmax, i0, i1, packets, out_t, out_p):
    """Nearest hits of rays i0..i1-1 with Scratch ``s`` and Packet ``pk`` (one
    chunk of ``_closest_kernel``): with ``packets``, LANES consecutive rays at
    a time, as one packet where they are coherent
    (core.accel._packet.coherent); else ray by ray, straight from the
    arrays.  A plain function without reference counting, so the traversal
    inlines into its loop and nothing is counted per ray."""
    if not packets:
        _closest_each(geom, acc, s, o, d, tmin, tmax, i0, i1, out_t, out_p)
        return
    for i in range(i0, i1, LANES):
        n = min(LANES, i1 - i)
        if not coherent(d, i, n):
            _closest_each(geom, acc, s, o, d, tmin, tmax, i, i + n, out_t, out_p)
            continue
        _load(pk, es, o, d, tmin, tmax, i, n)
        packet_hits(geom, acc, s, pk, n, False)
        for l in range(n):
            out_t[i + l], out_p[i + l] = _unscaled(pk.t[l], pk.prim[l], es[l])


@njit(**JIT)
def _closest_worker(geom, acc, n_prims, n_grids, o, d, tmin, tmax, chunk, packets, w, workers, out_t, out_p, counters_row):
    """Worker w of ``workers`` (one Scratch and Packet): chunks w, w + workers,
    ... of ``chunk`` rays (core._parallel; a multiple of LANES, so the packets
    do not depend on the schedule), its STAT_* counts into counters_row.
    ``packets`` is compiled as a constant (``literally``), which spares a
    query without packets part of the packet code: a cold ``intersect``
    compiles in ~22 s (~33 s with a run-time flag, ~14 s before packets;
    passing the lane tracer as a function argument compiled in ~12 s but
    then missed numba's cache, ~4 s in every process)."""
    literally(packets)
    n = o.shape[0]
    s = new_scratch(n_prims, n_grids)
    # The packet's stamp and lane-mask tables only where packets are traced:
    # on the 1.6M-triangle teapot they cost 11-20 ms a call to allocate.
    pk = new_packet(n_prims if packets else 0, n_grids if packets else 0)
    es = np.zeros(LANES, np.int64)
    for c in range(w, (n + chunk - 1) // chunk, workers):
        _closest_rays(geom, acc, s, pk, es, o, d, tmin, tmax, c * chunk, min(n, (c + 1) * chunk), packets, out_t, out_p)
    counters_row[:] = s.counters


# The entry points called from Python, ``packets`` compiled in as a constant
# of each: a call from Python that passes it to a ``literally`` argument
# goes through numba's typing every time (~7 ms a call, measured: half the
# set-up per ray of a 147k-ray query), where a call without one is
# dispatched at once.  One worker (no parallel launch) or every worker.


@njit(**JIT)
def _closest_one(geom, acc, n_prims, n_grids, o, d, tmin, tmax, chunk, out_t, out_p, counters_row):
    _closest_worker(geom, acc, n_prims, n_grids, o, d, tmin, tmax, chunk, False, 0, 1, out_t, out_p, counters_row)


@njit(**JIT)
def _closest_one_packets(geom, acc, n_prims, n_grids, o, d, tmin, tmax, chunk, out_t, out_p, counters_row):
    _closest_worker(geom, acc, n_prims, n_grids, o, d, tmin, tmax, chunk, True, 0, 1, out_t, out_p, counters_row)


@njit(**PJIT)
def _closest_all(geom, acc, n_prims, n_grids, o, d, tmin, tmax, chunk, out_t, out_p, worker_counters):
    workers = worker_counters.shape[0]
    for w in prange(workers):
        _closest_worker(geom, acc, n_prims, n_grids, o, d, tmin, tmax, chunk, False, w, workers, out_t, out_p,
                        worker_counters[w])


@njit(**PJIT)
def _closest_all_packets(geom, acc, n_prims, n_grids, o, d, tmin, tmax, chunk, out_t, out_p, worker_counters):
    workers = worker_counters.shape[0]
    for w in prange(workers):
        _closest_worker(geom, acc, n_prims, n_grids, o, d, tmin, tmax, chunk, True, w, workers, out_t, out_p,
                        worker_counters[w])


@njit(**KERNEL)
def _any_rays(geom, acc, s, pk, es, o, d, tmin, tmax, i0, i1, packets, out):
    """Any hits of rays i0..i1-1 (as ``_closest_rays``)."""
    if not packets:
        _any_each(geom, acc, s, o, d, tmin, tmax, i0, i1, out)
        return
    for i in range(i0, i1, LANES):
        n = min(LANES, i1 - i)
        if not coherent(d, i, n):
            _any_each(geom, acc, s, o, d, tmin, tmax, i, i + n, out)
            continue
        _load(pk, es, o, d, tmin, tmax, i, n)
        packet_hits(geom, acc, s, pk, n, True)
        for l in range(n):
            out[i + l] = pk.prim[l] >= 0


@njit(**JIT)
def _any_worker(geom, acc, n_prims, n_grids, o, d, tmin, tmax, chunk, packets, w, workers, out, counters_row):
    """Any hits, scheduled as ``_closest_worker``."""
    literally(packets)
    n = o.shape[0]
    s = new_scratch(n_prims, n_grids)
    # The packet's stamp and lane-mask tables only where packets are traced:
    # on the 1.6M-triangle teapot they cost 11-20 ms a call to allocate.
    pk = new_packet(n_prims if packets else 0, n_grids if packets else 0)
    es = np.zeros(LANES, np.int64)
    for c in range(w, (n + chunk - 1) // chunk, workers):
        _any_rays(geom, acc, s, pk, es, o, d, tmin, tmax, c * chunk, min(n, (c + 1) * chunk), packets, out)
    counters_row[:] = s.counters


@njit(**JIT)
def _any_one(geom, acc, n_prims, n_grids, o, d, tmin, tmax, chunk, out, counters_row):
    _any_worker(geom, acc, n_prims, n_grids, o, d, tmin, tmax, chunk, False, 0, 1, out, counters_row)


@njit(**JIT)
def _any_one_packets(geom, acc, n_prims, n_grids, o, d, tmin, tmax, chunk, out, counters_row):
    _any_worker(geom, acc, n_prims, n_grids, o, d, tmin, tmax, chunk, True, 0, 1, out, counters_row)


@njit(**PJIT)
def _any_all(geom, acc, n_prims, n_grids, o, d, tmin, tmax, chunk, out, worker_counters):
    workers = worker_counters.shape[0]
    for w in prange(workers):
        _any_worker(geom, acc, n_prims, n_grids, o, d, tmin, tmax, chunk, False, w, workers, out, worker_counters[w])


@njit(**PJIT)
def _any_all_packets(geom, acc, n_prims, n_grids, o, d, tmin, tmax, chunk, out, worker_counters):
    workers = worker_counters.shape[0]
    for w in prange(workers):
        _any_worker(geom, acc, n_prims, n_grids, o, d, tmin, tmax, chunk, True, w, workers, out, worker_counters[w])


#: (packets, one worker) -> the entry point of each query
_CLOSEST = {(False, True): _closest_one, (True, True): _closest_one_packets,
            (False, False): _closest_all, (True, False): _closest_all_packets}
_ANY = {(False, True): _any_one, (True, True): _any_one_packets, (False, False): _any_all, (True, False): _any_all_packets}


BAD_NONFINITE = 1
BAD_ZERO = 2


@njit(**KERNEL)
def _first_bad_in(o, d, chunk, w, workers):
    """(index, BAD_NONFINITE or BAD_ZERO) of the first ray in worker w's
    chunks (core._parallel) with a NaN or inf in its origin or direction, or
    with a zero direction; (-1, 0) if none.  One pass (numpy's isfinite/any
    passes cost ~7 % of an eye-ray query)."""
    n = o.shape[0]
    for c in range(w, (n + chunk - 1) // chunk, workers):
        for i in range(c * chunk, min(n, (c + 1) * chunk)):
            s = 0.0
            for a in range(3):
                s += o[i, a] * 0.0 + d[i, a] * 0.0
            if s != 0.0:
                return i, BAD_NONFINITE
            if d[i, 0] == 0.0 and d[i, 1] == 0.0 and d[i, 2] == 0.0:
                return i, BAD_ZERO
    return -1, 0


@njit(**PJIT)
def _first_bad_kernel(o, d, chunk, found):
    """Each worker's ``_first_bad_in`` into found int64 (workers, 2)."""
    workers = found.shape[0]
    for w in prange(workers):
        i, why = _first_bad_in(o, d, chunk, w, workers)
        found[w, 0] = i
        found[w, 1] = why


def _first_bad_ray(o, d):
    """(index, BAD_NONFINITE or BAD_ZERO) of the first bad ray, (-1, 0) if
    none: on every thread, the first bad one of all workers' firsts."""
    chunk, found = schedule(len(o), 2)
    if len(found) == 0:
        return -1, 0
    if len(found) == 1:  # no parallel launch (trace_points' rule: safe from any thread)
        return _first_bad_in(o, d, chunk, 0, 1)
    _first_bad_kernel(o, d, chunk, found)
    bad = found[found[:, 0] >= 0]
    if not len(bad):
        return -1, 0
    i, why = bad[np.argmin(bad[:, 0])]
    return int(i), int(why)


@njit(**JIT)
def _sources_in(prim, prim_source, out, chunk, w, workers):
    n = prim.shape[0]
    for c in range(w, (n + chunk - 1) // chunk, workers):
        for i in range(c * chunk, min(n, (c + 1) * chunk)):
            p = prim[i]
            out[i] = prim_source[p] if p >= 0 else -1


@njit(**PJIT)
def _sources_kernel(prim, prim_source, out, chunk, workers):
    for w in prange(workers):
        _sources_in(prim, prim_source, out, chunk, w, workers)


def _sources(prim, prim_source):
    """int64 (n,): prim_source[prim], -1 where prim is -1, on every thread."""
    out = np.empty(len(prim), np.int64)
    chunk, rows = schedule(len(prim), 1)
    if len(rows) == 1:
        _sources_in(prim, prim_source, out, chunk, 0, 1)
    elif len(rows):
        _sources_kernel(prim, prim_source, out, chunk, len(rows))
    return out


def arrays_of(scene, accel, caller: str = "intersect") -> AccelArrays:
    """The arrays of ``accel``, the Accel that ``build_accel(scene, kind)``
    returned, checked against ``scene`` (its primitive count and content
    hash): the one rule of every query and render entry point.  Bare
    AccelArrays are refused, as they cannot be checked.  ``caller`` starts the
    error message."""
    arrays = getattr(accel, "arrays", None)
    if not isinstance(arrays, AccelArrays):
        got = "its .arrays alone, which cannot be checked against the scene" if isinstance(accel, AccelArrays) \
            else f"a {type(accel).__name__}"
        raise AdagridError(f"{caller}: pass the Accel that core.build_accel(scene, kind) returned, not {got}")
    if accel.n_prims != scene.n_prims or accel.scene_hash != scene.content_hash() or \
            len(arrays.slot_tri) not in (0, scene.n_triangles):
        raise AdagridError(
            f"{caller}: the accel was built for another scene; build it for this one with "
            "core.build_accel(scene, kind)"
        )
    return arrays


def _rays(origins, directions, tmin, tmax):
    o = np.ascontiguousarray(origins, dtype=np.float64)
    d = np.ascontiguousarray(directions, dtype=np.float64)
    if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape:
        raise AdagridError(
            f"intersect: origins {o.shape} and directions {d.shape} must both be (n, 3) arrays of the same n"
        )
    i, why = _first_bad_ray(o, d)
    if why == BAD_NONFINITE:
        raise AdagridError(f"intersect: ray {i} is not finite; origins and directions must be finite (no NaN or inf)")
    if why == BAD_ZERO:
        raise AdagridError(f"intersect: direction {i} is zero; every ray needs a non-zero direction")
    n = len(o)
    bounds = []
    for name, v in (("tmin", tmin), ("tmax", tmax)):
        a = np.asarray(v, dtype=np.float64)
        if a.ndim != 0 and a.shape != (n,):
            raise AdagridError(f"intersect: {name} must be a number or an (n,) array, got shape {a.shape}")
        if np.any(np.isnan(a)):
            raise AdagridError(f"intersect: {name} holds NaN")
        if a.ndim == 0:
            a = np.full(n, float(a))
        bounds.append(np.ascontiguousarray(a))
    return o, d, bounds[0], bounds[1]


def _check_counters(counters):
    if counters is not None and not (
        isinstance(counters, np.ndarray) and counters.dtype == np.int64 and counters.shape == (NSTATS,)
    ):
        raise AdagridError(f"intersect: counters must be None or an int64 array of shape ({NSTATS},)")


def _add_counters(counters, worker_counters):
    if counters is not None:
        counters += worker_counters.sum(axis=0)


def intersect_prims(scene, accel, origins, directions, tmin=0.0, tmax=np.inf, *, counters=None, packets=False):
    """Nearest hits as global primitive indices.

    ``origins``, ``directions`` float (n, 3) (directions need not be unit:
    t is in units of the direction, whatever its magnitude; see the module
    doc); ``tmin``, ``tmax`` numbers or (n,)
    arrays, a hit counts in the open interval (tmin, tmax).  Returns
    ``(t float64 (n,), prim int64 (n,))``, (inf, -1) on a miss.  ``counters``:
    an optional int64 (NSTATS,) array the STAT_* counts are added to.
    ``packets``: trace each run of LANES consecutive rays (rays
    [64 q, 64 q + 64)) as one packet where they are coherent
    (core.accel._packet: give coherent rays in tile order, 8 x 8 blocks of
    a camera's eye rays, say); the results are the same bit for bit, and the
    counters add packet counts.  Off by default: on today's kernels it is
    no faster than ray by ray on adaptive grids (benchmarks/PAPER_TABLES.md)."""
    arrays = arrays_of(scene, accel)
    _check_counters(counters)
    packets = bool(packets)
    o, d, lo, hi = _rays(origins, directions, tmin, tmax)
    geom = geometry_of(scene)
    n = len(o)
    out_t = np.empty(n)
    out_p = np.empty(n, np.int64)
    chunk, worker_counters = schedule(n, NSTATS, multiple=LANES)
    if n:  # one worker: no parallel launch, so safe from any thread (core.render._kernels.trace_points)
        one = len(worker_counters) == 1
        _CLOSEST[packets, one](geom, arrays, scene.n_prims, len(arrays.grid_box), o, d, lo, hi, chunk, out_t, out_p,
                               worker_counters[0] if one else worker_counters)
    _add_counters(counters, worker_counters)
    return out_t, out_p


def intersect(scene, accel, origins, directions, tmin=0.0, tmax=np.inf, *, counters=None, packets=False):
    """Nearest hits: ``(t float64 (n,), source int64 (n,))`` with source the
    scene's source primitive (``scene.prim_source``) hit, (inf, -1) on a
    miss.  Arguments as ``intersect_prims``."""
    t, p = intersect_prims(scene, accel, origins, directions, tmin, tmax, counters=counters, packets=packets)
    return t, _sources(p, np.ascontiguousarray(scene.prim_source, dtype=np.int64))


def occluded(scene, accel, origins, directions, tmin=0.0, tmax=np.inf, *, counters=None, packets=False):
    """Shadow query: bool (n,), True where anything is hit in (tmin, tmax).
    Arguments as ``intersect_prims``."""
    arrays = arrays_of(scene, accel, "occluded")
    _check_counters(counters)
    packets = bool(packets)
    o, d, lo, hi = _rays(origins, directions, tmin, tmax)
    geom = geometry_of(scene)
    n = len(o)
    out = np.zeros(n, np.bool_)
    chunk, worker_counters = schedule(n, NSTATS, multiple=LANES)
    if n:
        one = len(worker_counters) == 1
        _ANY[packets, one](geom, arrays, scene.n_prims, len(arrays.grid_box), o, d, lo, hi, chunk, out,
                           worker_counters[0] if one else worker_counters)
    _add_counters(counters, worker_counters)
    return out
