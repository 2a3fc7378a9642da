"""The Whitted ray-tree kernel (numba).

One call traces the eye rays of a list of screen-lattice points and returns
their linear RGB and exact ray counts.  Parallel over fixed-size chunks of
points (``prange``); each chunk owns one traversal Scratch, one ray stack and
one row of counts, allocated once per chunk, so per-ray work allocates
nothing.  A point's colour depends only on its lattice coordinates: not on
the chunk, the tile or the thread count.

Ray tree
--------
Whitted shading is linear in the weights along the tree, so instead of
recursion every ray is a stack entry (origin, direction, rgb weight, depth,
kind, tmin); a popped ray adds ``weight * local colour`` to its point and
pushes its reflected and refracted children with their weights multiplied by
Ks and T.  The eye ray is depth 1; children are spawned only at depth <
max_depth.  A ray pushes at most two children, so a depth-first stack needs at
most ``2 * max_depth`` entries.

Shading (SPD "Testing Procedures")
----------------------------------
local = ambient Kd C + sum over lights of I_l Lc (Kd C (N.L) + Ks (R.V)^shine)
with I_l = sqrt(L) / (2 L) for L lights, C the surface colour, Lc the light
colour, N the shading normal (interpolated for patches), R the mirror of L
about N, V towards the viewer.  Surfaces are hit from both sides, and both
normals are turned to face the incoming ray before anything else; a
transmitter decides entering or leaving by the geometric normal.

The ray tree follows the SPD Readme's rules, the same for every scene:

- rule 8: a ray hitting a reflective (Ks > 0) *or transmitting* (T > 0)
  surface spawns a reflection ray, depth permitting; a transmitter with
  Ks = 0 (the gears' glass) too, its ray carrying weight 0;
- rule 9: a transmitter also spawns a refraction ray (Snell's law, the
  material's index), unless total internal reflection occurs: then the
  reflection ray, which is made anyway, carries the transmitted weight too;
- rule 10: no shadow ray where N.L <= 0, with N facing the incoming ray, on
  transmitters too (a point on the inside of a glass sphere is lit through
  the glass from the light's side of the sphere's interior);
- rule 2: opaque surfaces are one-sided: the back face of an opaque surface
  (geometric normal facing away from the incoming ray: the inside of a closed
  mesh, the underside of the teapot's lid) is lit by the ambient term only and
  casts no shadow rays, but still reflects (the teapot is double-sided, and
  counting its back faces' reflections is what its published counts hold).
  Such points are inside a solid or behind a sheet, so their shadow rays
  would nearly all be blocked; with them the teapot has 17 % too many blocked
  shadow rays, without them it is within 0.1 %.  Transmitters are lit on both
  sides, so a closed glass solid (a gear, a sphere) is entered through its
  front faces and left through its back faces, each a full surface.

These are the rules of Haines' reference tracer, and the ray counts land on
his table (the SPD Readme) on every scene it lists.  Havran & Sixta's
invariants (GOLEM) differ where their tracer's rules do: it tests N.L with a
transmitter's outward normal even when the ray leaves the solid (mount: 12 %
fewer shadow rays, 71 % fewer blocked; this tracer with that one change gives
mount +0.6 % shadow rays against their count), and it skips geometry within a
fixed distance of a ray's origin (balls' secondary rays, see
tests/core/render/test_spd_invariants.py).

Self-intersection
-----------------
Secondary and shadow rays start at the hit point moved off the surface along
the geometric normal, to the side the new ray leaves on, by a fixed number of
ULPs of each coordinate (Waechter & Binder, "A Fast and Robust Method for
Avoiding Self-Intersection", Ray Tracing Gems ch. 6, scaled from float32 to
float64), and trace from t = 0.  Near the coordinate origin, where ULPs
vanish, a small absolute offset is used instead.  A fixed distance below
which hits are ignored would not do: in the sphereflake, where spheres touch,
one of about 0.01 makes reflected rays skip the front face of the neighbouring
sphere and bounce inside it; that reproduces the published balls secondary-ray
counts, 2.2 % and 5.7 % above exact geometry (tests/core/render/test_spd_invariants.py,
KNOWN_GAPS).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from core._jit import INLINE, JIT, KERNEL, PJIT
from core.accel._prims import surface
from core.accel._traverse import any_hit, closest_hit, new_scratch, skip_in_next_query
from core.accel.layout import NSTATS
from core.render.camera import F_EYE, F_FWD, F_HITHER, F_RIGHT, F_STEP, F_UP
from core.render.stats import (
    NRAYS, R_EYE, R_EYE_HITS, R_REFL, R_REFL_HITS, R_REFR,
    R_REFR_HITS, R_SHADOW, R_SHADOW_BLOCKED,
)
from core.scene.model import MAT_B, MAT_G, MAT_IOR, MAT_KD, MAT_KS, MAT_R, MAT_SHINE, MAT_T

# Offsets (Waechter & Binder): float32 uses 256 ULPs, 1/32 and 1/65536; in
# float64 the intersection error is ~2^29 times smaller, so 2^20 ULPs (2^-32
# relative) keeps the same safety factor while never skipping real geometry.
OFFSET_ULPS = float(2 ** 20)
OFFSET_ORIGIN = 1.0 / 32.0  #: below this |coordinate|, use the absolute offset
OFFSET_ABS = 2.0 ** -33  #: absolute offset near the origin (>= the ULP offset at 1/32)
#: offset_coord: the hit point's terms |o| + |t d| count at 2^-16, so the
#: offset stays >= 16 ULPs of the larger term (its rounding is ~1 ULP).
SUM_SCALE = 2.0 ** -16
ULP_PHI = 2.0 ** -53 + 2.0 ** -105  #: offset_coord's successor factor
ULP_TRICK_MAX = 2.0 ** 1000  #: above, scale + scale * ULP_PHI could overflow: use frexp

KIND_EYE = 0
KIND_REFL = 1
KIND_REFR = 2

# Stack entry columns.
S_OX, S_OY, S_OZ, S_DX, S_DY, S_DZ, S_WR, S_WG, S_WB, S_DEPTH, S_KIND, S_TMIN = range(12)
S_LEN = 12


@njit(**INLINE)
def offset_coord(p, n, terms=0.0):
    """p moved by OFFSET_ULPS ULPs in the direction (and proportion) of the
    unit-normal component n.

    The ULPs are those of max(|p|, terms * SUM_SCALE): a hit point p = o + t d
    carries the rounding of its largest term, so when the ray came from far
    away (|o| + |t d| >> |p|) the offset must outgrow that error, not just
    p's own ULP.  Where the terms are within 2^16 of |p| (every ordinary
    scene), the offset is p's own, unchanged."""
    scale = max(abs(p), terms * SUM_SCALE)
    if scale < OFFSET_ORIGIN:
        return p + OFFSET_ABS * n
    if scale < ULP_TRICK_MAX:
        # ulp(scale) exactly, without libm calls: scale + scale * phi rounds to
        # the successor of scale (Rump, Zimmermann, Boldo & Melquiond 2009,
        # round to nearest, phi = 2^-53 + 2^-105), and the difference of two
        # neighbouring floats is exact.
        return p + n * (OFFSET_ULPS * ((scale + scale * ULP_PHI) - scale))
    e = math.frexp(scale)[1]
    # ulp(x) = 2^(e - 53) for |x| in [2^(e-1), 2^e)
    return p + n * math.ldexp(OFFSET_ULPS, e - 53)


@njit(**INLINE)
def eye_ray(frame, i, j):
    """Unit direction and near-clip tmin of the eye ray through lattice point
    (i, j) of the camera ``frame`` (core.render.camera): every kernel that
    traces eye rays uses this one, so the same point gives the same ray."""
    u = i * frame[F_STEP]
    v = -j * frame[F_STEP]
    dx = frame[F_FWD] + u * frame[F_RIGHT] + v * frame[F_UP]
    dy = frame[F_FWD + 1] + u * frame[F_RIGHT + 1] + v * frame[F_UP + 1]
    dz = frame[F_FWD + 2] + u * frame[F_RIGHT + 2] + v * frame[F_UP + 2]
    dn = math.sqrt(dx * dx + dy * dy + dz * dz)
    dx /= dn
    dy /= dn
    dz /= dn
    # near clip plane at distance hither along the view direction
    return dx, dy, dz, frame[F_HITHER] / (dx * frame[F_FWD] + dy * frame[F_FWD + 1] + dz * frame[F_FWD + 2])


@njit(**INLINE)
def _push(stack, sp, ox, oy, oz, dx, dy, dz, wr, wg, wb, depth, kind, tmin):
    stack[sp, S_OX] = ox
    stack[sp, S_OY] = oy
    stack[sp, S_OZ] = oz
    stack[sp, S_DX] = dx
    stack[sp, S_DY] = dy
    stack[sp, S_DZ] = dz
    stack[sp, S_WR] = wr
    stack[sp, S_WG] = wg
    stack[sp, S_WB] = wb
    stack[sp, S_DEPTH] = depth
    stack[sp, S_KIND] = kind
    stack[sp, S_TMIN] = tmin
    return sp + 1


@njit(**INLINE)
def _spawn(stack, sp, px, py, pz, pex, pey, pez, ngx, ngy, ngz, dx, dy, dz, wr, wg, wb, depth, kind):
    """Push a secondary ray from hit point p along (dx, dy, dz), normalised
    here: its origin moved off the surface (geometric normal ng) to the side
    the ray leaves on, pe the magnitudes of p's terms (offset_coord)."""
    dn = math.sqrt(dx * dx + dy * dy + dz * dz)
    dx /= dn
    dy /= dn
    dz /= dn
    side = 1.0 if ngx * dx + ngy * dy + ngz * dz >= 0.0 else -1.0
    return _push(stack, sp,
                 offset_coord(px, side * ngx, pex), offset_coord(py, side * ngy, pey), offset_coord(pz, side * ngz, pez),
                 dx, dy, dz, wr, wg, wb, depth, kind, 0.0)


@njit(**INLINE)
def _trace_tree(geom, acc, scratch, mats, prim_mat, lights, bg, max_depth, ambient,
                stack, ox, oy, oz, dx, dy, dz, tmin, tree, out):
    """Trace one eye ray's whole tree; add its colour to out float64 (3,) and
    its ray counts to tree int64 (NRAYS,)."""
    nl = lights.shape[0]
    n_tri = geom.tri.shape[0]
    intensity = math.sqrt(nl) / (2.0 * nl) if nl > 0 else 0.0
    sp = _push(stack, 0, ox, oy, oz, dx, dy, dz, 1.0, 1.0, 1.0, 1.0, KIND_EYE, tmin)
    while sp > 0:
        sp -= 1
        rox = stack[sp, S_OX]
        roy = stack[sp, S_OY]
        roz = stack[sp, S_OZ]
        rdx = stack[sp, S_DX]
        rdy = stack[sp, S_DY]
        rdz = stack[sp, S_DZ]
        wr = stack[sp, S_WR]
        wg = stack[sp, S_WG]
        wb = stack[sp, S_WB]
        depth = int(stack[sp, S_DEPTH])
        kind = int(stack[sp, S_KIND])
        rtmin = stack[sp, S_TMIN]

        # -- nearest hit ----------------------------------------------------
        t, p = closest_hit(geom, acc, scratch, rox, roy, roz, rdx, rdy, rdz, rtmin, np.inf)
        if kind == KIND_EYE:
            tree[R_EYE] += 1
        elif kind == KIND_REFL:
            tree[R_REFL] += 1
        else:
            tree[R_REFR] += 1
        if p < 0:
            out[0] += wr * bg[0]
            out[1] += wg * bg[1]
            out[2] += wb * bg[2]
            continue
        if kind == KIND_EYE:
            tree[R_EYE_HITS] += 1
        elif kind == KIND_REFL:
            tree[R_REFL_HITS] += 1
        else:
            tree[R_REFR_HITS] += 1

        # -- surface frame --------------------------------------------------
        px = rox + t * rdx
        py = roy + t * rdy
        pz = roz + t * rdz
        # Magnitudes of the terms of p, for the self-intersection offsets.
        pex = abs(rox) + abs(t * rdx)
        pey = abs(roy) + abs(t * rdy)
        pez = abs(roz) + abs(t * rdz)
        ngx, ngy, ngz, nsx, nsy, nsz = surface(geom, p, rox, roy, roz, rdx, rdy, rdz, t)
        m = prim_mat[p]
        kd = mats[m, MAT_KD]
        ks = mats[m, MAT_KS]
        shine = mats[m, MAT_SHINE]
        tr = mats[m, MAT_T]
        cr = mats[m, MAT_R]
        cg = mats[m, MAT_G]
        cb = mats[m, MAT_B]
        # Both normals to the side the ray arrives from (geometric decides).
        entering = ngx * rdx + ngy * rdy + ngz * rdz < 0.0
        if not entering:
            ngx, ngy, ngz = -ngx, -ngy, -ngz
            nsx, nsy, nsz = -nsx, -nsy, -nsz
        if tr <= 0.0 and nsx * rdx + nsy * rdy + nsz * rdz > 0.0:
            # An opaque surface's shading normal always faces the viewer.
            nsx, nsy, nsz = -nsx, -nsy, -nsz
        vx, vy, vz = -rdx, -rdy, -rdz

        # -- local shading: ambient + lights -------------------------------
        lr = ambient * kd * cr
        lg = ambient * kd * cg
        lb = ambient * kd * cb
        # The back of an opaque surface gets no direct light (see the module
        # docstring): it is the inside of a solid or the hidden side of a sheet.
        n_lit = nl if entering or tr > 0.0 else 0
        for li in range(n_lit):
            lx = lights[li, 0] - px
            ly = lights[li, 1] - py
            lz = lights[li, 2] - pz
            dist = math.sqrt(lx * lx + ly * ly + lz * lz)
            if dist == 0.0:
                continue
            lx /= dist
            ly /= dist
            lz /= dist
            ndl = nsx * lx + nsy * ly + nsz * lz
            if ndl <= 0.0:
                continue
            side = 1.0 if ngx * lx + ngy * ly + ngz * lz >= 0.0 else -1.0
            sox = offset_coord(px, side * ngx, pex)
            soy = offset_coord(py, side * ngy, pey)
            soz = offset_coord(pz, side * ngz, pez)
            tree[R_SHADOW] += 1
            if p < n_tri:  # a plane it leaves: the ray cannot meet p again
                skip_in_next_query(scratch, acc, p)
            if any_hit(geom, acc, scratch, sox, soy, soz, lx, ly, lz, 0.0, dist):
                tree[R_SHADOW_BLOCKED] += 1
                continue
            spec = 0.0
            if ks > 0.0:
                # R = mirror of L about N; Phong term (R.V)^shine
                rx = 2.0 * ndl * nsx - lx
                ry = 2.0 * ndl * nsy - ly
                rz = 2.0 * ndl * nsz - lz
                rv = rx * vx + ry * vy + rz * vz
                if rv > 0.0:
                    spec = ks * rv ** shine
            lr += intensity * lights[li, 3] * (kd * cr * ndl + spec)
            lg += intensity * lights[li, 4] * (kd * cg * ndl + spec)
            lb += intensity * lights[li, 5] * (kd * cb * ndl + spec)
        out[0] += wr * lr
        out[1] += wg * lg
        out[2] += wb * lb

        if depth >= max_depth:
            continue
        cosi = -(rdx * nsx + rdy * nsy + rdz * nsz)

        # -- reflection and refraction (SPD rules 8 and 9) ------------------
        # Every reflective or transmitting surface spawns a reflection ray,
        # a transmitter with Ks = 0 too (the gears' glass: the published
        # counts hold these rays; their weight, Ks, is 0).  A transmitter
        # also spawns a refraction ray by Snell's law, unless total internal
        # reflection occurs: then the transmitted weight joins the
        # reflection ray, and no refraction ray is made.
        if ks <= 0.0 and tr <= 0.0:
            continue
        refl_w = ks
        if tr > 0.0:
            ior = mats[m, MAT_IOR]
            if ior <= 0.0:
                ior = 1.0
            eta = 1.0 / ior if entering else ior
            k = 1.0 - eta * eta * (1.0 - cosi * cosi)
            if k < 0.0:
                refl_w = ks + tr
            else:
                a = eta * cosi - math.sqrt(k)
                sp = _spawn(stack, sp, px, py, pz, pex, pey, pez, ngx, ngy, ngz,
                            eta * rdx + a * nsx, eta * rdy + a * nsy, eta * rdz + a * nsz,
                            wr * tr, wg * tr, wb * tr, depth + 1.0, KIND_REFR)
        sp = _spawn(stack, sp, px, py, pz, pex, pey, pez, ngx, ngy, ngz,
                    rdx + 2.0 * cosi * nsx, rdy + 2.0 * cosi * nsy, rdz + 2.0 * cosi * nsz,
                    wr * refl_w, wg * refl_w, wb * refl_w, depth + 1.0, KIND_REFL)


@njit(**KERNEL)
def _trace_points(geom, acc, scratch, stack, tree, snap, out, mats, prim_mat, lights, bg, frame, li, lj, owned,
                  max_depth, ambient, k0, k1, rgb, counts_row):
    """The per-point loop of ``_trace_chunk``, with its working memory given:
    compiled without reference counting, so the whole ray tree and the
    traversal inline into one loop with no call boundary and no refcount
    traffic per ray (passing the geometry tuples to a function per ray costs
    ~1 us)."""
    ex = frame[F_EYE]
    ey = frame[F_EYE + 1]
    ez = frame[F_EYE + 2]
    for k in range(k0, k1):
        # -- eye ray through the lattice point ----------------------------------
        dx, dy, dz, tmin = eye_ray(frame, li[k], lj[k])

        for s in range(NSTATS):
            snap[s] = scratch.counters[s]
        for s in range(NRAYS):
            tree[s] = 0
        out[0] = 0.0
        out[1] = 0.0
        out[2] = 0.0
        _trace_tree(geom, acc, scratch, mats, prim_mat, lights, bg, max_depth, ambient,
                    stack, ex, ey, ez, dx, dy, dz, tmin, tree, out)
        rgb[k, 0] = out[0]
        rgb[k, 1] = out[1]
        rgb[k, 2] = out[2]
        if owned[k]:
            for s in range(NRAYS):
                counts_row[s] += tree[s]
        else:
            for s in range(NSTATS):
                scratch.counters[s] = snap[s]


@njit(**JIT)
def tree_memory(geom, acc, max_depth):
    """The working memory of ``_trace_points``, allocated once per worker or
    tile: (traversal Scratch, ray-tree stack, ray counts of one tree,
    counter snapshot, colour out)."""
    n_prims = geom.tri.shape[0] + geom.sph.shape[0] + geom.cone.shape[0]
    return (new_scratch(n_prims, acc.grid_box.shape[0]), np.empty((2 * max_depth + 2, S_LEN)),
            np.zeros(NRAYS, np.int64), np.empty(NSTATS, np.int64), np.zeros(3))


@njit(**JIT)
def _trace_worker(geom, acc, mats, prim_mat, lights, bg, frame, li, lj, owned,
                  max_depth, ambient, chunk, w, workers, rgb, counts_row):
    """Worker w of ``workers``: chunks w, w + workers, ... of ``chunk`` points
    (core._parallel), colours into rgb, counts into counts_row int64
    (NCOUNTS,).  Its Scratch, stack and counters are allocated here once.  A
    point that is not ``owned`` (a corner shared with another tile) adds no
    ray counts and has the accel counters put back as they were."""
    n = li.shape[0]
    scratch, stack, tree, snap, out = tree_memory(geom, acc, max_depth)
    for c in range(w, (n + chunk - 1) // chunk, workers):
        _trace_points(geom, acc, scratch, stack, tree, snap, out, mats, prim_mat, lights, bg, frame, li, lj, owned,
                      max_depth, ambient, c * chunk, min(n, (c + 1) * chunk), rgb, counts_row)
    for s in range(NSTATS):
        counts_row[NRAYS + s] += scratch.counters[s]


@njit(**PJIT)
def render_points(geom, acc, mats, prim_mat, lights, bg, frame, li, lj, owned,
                  max_depth, ambient, chunk, rgb, counts):
    """Trace the eye rays of lattice points (li[k], lj[k]).

    geom, acc: Geometry and AccelArrays tuples.  mats float64 (nm, 8), prim_mat
    int64 (n,), lights float64 (nl, 6), bg float64 (3,), frame float64 (16,)
    (core.render.camera.CameraFrame).  li, lj float64 (n_pts,): lattice
    offsets in pixels from the screen centre (right, down).  owned uint8
    (n_pts,): 1 = count this point's rays and accel work (a corner shared
    by two tiles is counted by one of them only).  rgb float64 (n_pts, 3) out:
    linear colour per point.  counts int64 (workers, NCOUNTS) out, zeroed by
    the caller: ray counts then STAT_* counters per worker, each worker taking
    every workers-th chunk of ``chunk`` points (core._parallel.split).
    """
    workers = counts.shape[0]
    for w in prange(workers):
        _trace_worker(geom, acc, mats, prim_mat, lights, bg, frame, li, lj, owned,
                      max_depth, ambient, chunk, w, workers, rgb, counts[w])


def trace_points(geom, acc, mats, prim_mat, lights, bg, frame, li, lj, owned,
                 max_depth, ambient, chunk, rgb, counts):
    """``render_points``, or with one worker (counts of shape (1, NCOUNTS))
    its serial worker alone: a one-thread call never enters numba's threading
    layer, so any number of Python threads may trace at once (the default
    ``workqueue`` layer aborts on concurrent parallel launches), and no
    thread pool is woken for nothing."""
    if counts.shape[0] == 1:
        _trace_worker(geom, acc, mats, prim_mat, lights, bg, frame, li, lj, owned,
                      max_depth, ambient, chunk, 0, 1, rgb, counts[0])
    else:
        render_points(geom, acc, mats, prim_mat, lights, bg, frame, li, lj, owned,
                      max_depth, ambient, chunk, rgb, counts)


@njit(**JIT)
def pixel_means(pts, nx, ny, corners, out):
    """The pixels of a rectangle's lattice colours: pts float64 (ny * nx, 3)
    row-major; out float32 (h, w, 3), h = ny - 1 and w = nx - 1 for
    ``corners`` (each pixel the mean of its four corners, in the fixed order
    ((tl + tr) + (bl + br)) / 4, so a pixel is the same whichever rectangle
    made it), else the points themselves.  Serial: ~1 ns a pixel, and callable
    from any thread (see trace_points)."""
    h, w = out.shape[0], out.shape[1]
    for y in range(h):
        for x in range(w):
            k = y * nx + x
            for ch in range(3):
                if corners:
                    out[y, x, ch] = ((pts[k, ch] + pts[k + 1, ch]) + (pts[k + nx, ch] + pts[k + nx + 1, ch])) * 0.25
                else:
                    out[y, x, ch] = pts[k, ch]
