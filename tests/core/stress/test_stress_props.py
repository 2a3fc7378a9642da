"""Stress suite, property-based (issue 7): random scenes and rays in the
stiff regimes (scales 1e-6..1e6, offsets to 1e7, flat boxes, duplicated
primitives), every accel equal to brute force bit for bit.

Hypothesis runs derandomized (``STRESS`` below): the same examples on every
run and machine, so a failure in CI reproduces locally as is.
"""

from __future__ import annotations

import os

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.accel.query import intersect_prims, occluded
from core.bench.stress import ACCELS, build_all, mismatches, stress_rays
from core.scene.model import Scene

#: Fixed examples (derandomize) and no example database, so runs reproduce exactly.
STRESS = settings(max_examples=int(os.environ.get("STRESS_EXAMPLES", 40)), deadline=None, derandomize=True, database=None,
                  suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@st.composite
def stiff_scenes(draw):
    """A random scene: triangles, spheres, cones of sizes 10^[lo, hi] at an
    offset 10^k from the origin, optionally flattened onto a coordinate plane
    (or two), optionally with some primitives duplicated bit for bit."""
    seed = draw(st.integers(0, 2**31 - 1))
    lo = draw(st.integers(-6, 2))
    hi = draw(st.integers(lo, min(lo + 8, 6)))
    offset = draw(st.sampled_from([0.0, 1e3, 1e6, 1e7]))
    flat = draw(st.sampled_from([(), (2,), (0, 1)]))
    dup = draw(st.booleans())
    nt, ns, nc = draw(st.integers(0, 24)), draw(st.integers(0, 8)), draw(st.integers(0, 4))
    rng = np.random.default_rng(seed)
    size = lambda k: 10.0 ** rng.uniform(lo, hi, k)  # noqa: E731
    spread = 10.0**hi * 4

    def centres(k):
        c = rng.uniform(-spread, spread, (k, 3))
        for a in flat:
            c[:, a] = 0.0
        return c + offset

    tri = centres(nt)[:, None, :] + size(nt)[:, None, None] * rng.standard_normal((nt, 3, 3))
    for a in flat:
        tri[:, :, a] = offset
    if len(flat) == 2:
        # Keep some area: a sliver across the line, at least ~1000 ulps of the
        # offset wide (zero-area triangles are dropped at load, never traced).
        tri[:, 2, flat[0]] += np.maximum(size(nt) * 1e-9, 2.0**-42 * offset)
    if dup and nt:
        tri = np.concatenate([tri, tri[rng.permutation(nt)[: max(1, nt // 3)]]])
    sph = np.concatenate([centres(ns), size(ns)[:, None]], axis=1)
    if flat:
        sph = sph[:0]
    base = centres(nc)
    axis = size(nc)[:, None] * rng.standard_normal((nc, 3))
    cones = np.concatenate([base, size(nc)[:, None] * 0.3, base + axis, size(nc)[:, None] * 0.1], axis=1)
    if flat:
        cones = cones[:0]
    return Scene.from_arrays(tri_vertices=tri, spheres=sph, cones=cones)


@STRESS
@given(stiff_scenes(), st.integers(0, 2**31 - 1))
def test_every_accel_equals_brute_force_on_stiff_scenes(scene, ray_seed):
    built = build_all(scene)
    rays = stress_rays(scene, built, n=32, seed=ray_seed)
    ref_t, ref_p = intersect_prims(scene, built["brute"], rays.o, rays.d, rays.tmin)
    assert not np.any(np.isnan(ref_t))
    for label, _, _ in ACCELS[1:]:
        s = built[label]
        t, p = intersect_prims(scene, s, rays.o, rays.d, rays.tmin)
        bad = mismatches(scene, rays, ref_t, ref_p, t, p)
        assert len(bad) == 0, f"{label}: {len(bad)} mismatches, families {sorted(set(rays.family[bad]))}"
        assert np.array_equal(p, ref_p) and np.array_equal(t, ref_t), label
        assert np.array_equal(occluded(scene, s, rays.o, rays.d, rays.tmin), ref_p >= 0), label
