"""Stress suite, watertightness (issue 7): rays aimed exactly at every shared
edge midpoint and every vertex of a closed tessellated sphere and of the
teapot must hit, on every accel, from many directions; nothing slips
through a crack to a surface behind it."""

from __future__ import annotations

import numpy as np
import pytest

from core.accel.query import intersect_prims
from core.bench.stress import build_all
from core.scene.stress_scenes import sphere_mesh, teapot_body


def shared_edges_and_vertices(tri: np.ndarray):
    """The mesh's watertightness targets: midpoints of the edges shared by
    exactly two triangles with bit-identical endpoints, then the vertices all
    of whose edges are such shared edges (their fan is closed).

    Returns ``(targets float64 (m, 3), n_edges, incidence int64 (k, 2))``:
    incidence rows (target, triangle) list the triangles around each target.
    """
    nt = len(tri)
    keys = tri.reshape(-1, 3).view(np.dtype((np.void, 24))).ravel()
    _, vid = np.unique(keys, return_inverse=True)
    vid = vid.reshape(-1, 3)
    edges = np.sort(np.concatenate([vid[:, [0, 1]], vid[:, [1, 2]], vid[:, [2, 0]]]), axis=1)
    face = np.tile(np.arange(nt), 3)
    uniq, inverse, count = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    inner = np.flatnonzero(count == 2)
    edge_target = np.full(len(uniq), -1)
    edge_target[inner] = np.arange(len(inner))
    pos = np.zeros((vid.max() + 1, 3))
    pos[vid.ravel()] = tri.reshape(-1, 3)
    mids = 0.5 * (pos[uniq[inner, 0]] + pos[uniq[inner, 1]])
    open_v = np.unique(uniq[count != 2].ravel())
    closed = np.setdiff1d(np.unique(vid), open_v)
    vert_target = np.full(len(pos), -1)
    vert_target[closed] = len(inner) + np.arange(len(closed))
    inc = [np.stack([edge_target[inverse], face], 1), np.stack([vert_target[vid.ravel()], np.repeat(np.arange(nt), 3)], 1)]
    inc = np.concatenate(inc)
    return np.concatenate([mids, pos[closed]]), len(inner), inc[inc[:, 0] >= 0]


def transversal(tri, targets, incidence, d, cos_min=0.2):
    """bool (m,): rays ``d`` (m, 3) at ``targets`` cross every triangle around
    their target at an angle (|cos| >= cos_min, all from the same side), so
    the target is no silhouette point, where the rounded ray could pass a
    hair outside the surface and rightly miss."""
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    du = d / np.linalg.norm(d, axis=1, keepdims=True)
    c = np.einsum("ij,ij->i", du[incidence[:, 0]], n[incidence[:, 1]])
    lo = np.full(len(d), np.inf)
    hi = np.full(len(d), -np.inf)
    np.minimum.at(lo, incidence[:, 0], c)
    np.maximum.at(hi, incidence[:, 0], c)
    return (hi <= -cos_min) | (lo >= cos_min)


def _directions(k: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((k, 3))
    u = np.concatenate([u, np.eye(3), -np.eye(3)])  # axis-parallel too
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def _rays_at_targets(scene, distance, dirs):
    """Rays from ``distance`` away along each of ``dirs`` to every target,
    kept where they cross the surface there transversally."""
    targets, _, inc = shared_edges_and_vertices(scene.tri_vertices)
    m = len(targets)
    o = (targets[:, None, :] + distance * dirs[None]).reshape(-1, 3)
    d = np.repeat(targets, len(dirs), axis=0) - o
    # incidence of ray (target i, direction j) = incidence of target i
    k = len(dirs)
    inc_r = np.concatenate([np.stack([inc[:, 0] * k + j, inc[:, 1]], 1) for j in range(k)])
    keep = transversal(scene.tri_vertices, np.repeat(targets, k, axis=0), inc_r, d)
    assert keep.mean() > 0.5 and m > 0
    return o[keep], d[keep]


@pytest.fixture(scope="module")
def sphere():
    scene = sphere_mesh(3)
    return scene, build_all(scene)


def test_sphere_mesh_is_closed_with_bit_identical_shared_vertices(sphere):
    scene, _ = sphere
    targets, n_edges, _ = shared_edges_and_vertices(scene.tri_vertices)
    # Euler: a closed triangle mesh has 3f/2 edges and f/2 + 2 vertices.
    f = scene.n_triangles
    assert n_edges == 3 * f // 2 and len(targets) - n_edges == f // 2 + 2


def test_rays_from_inside_through_every_edge_and_vertex_hit_the_surface(sphere):
    # From the centre of a convex closed mesh a ray crosses the surface
    # exactly once, at the target (t = 1 up to rounding).
    scene, built = sphere
    targets, _, _ = shared_edges_and_vertices(scene.tri_vertices)
    rng = np.random.default_rng(1)
    o = 0.05 * rng.standard_normal((len(targets), 3))
    d = targets - o
    for label, st in built.items():
        t, p = intersect_prims(scene, st, o, d)
        assert np.all(p >= 0), f"{label}: {(p < 0).sum()} rays through the cracks"
        assert np.all(np.abs(t - 1.0) <= 1e-9), label


@pytest.mark.parametrize("seed", [0, 1])
def test_rays_from_outside_hit_no_farther_than_their_target(sphere, seed):
    scene, built = sphere
    o, d = _rays_at_targets(scene, 3.0, _directions(6, seed))
    for label, st in built.items():
        t, p = intersect_prims(scene, st, o, d)
        assert np.all(p >= 0), f"{label}: {(p < 0).sum()} of {len(p)} rays through the cracks"
        assert np.all(t <= 1.0 + 1e-9), label


@pytest.mark.parametrize("offset", [1e6, 1e-3])
def test_watertight_far_from_the_origin_and_tiny(offset):
    # The same closed mesh moved to 1e6 (radius 1), and shrunk to radius 1e-3.
    scene = sphere_mesh(2, radius=1.0, centre=(offset, -offset, 0.5 * offset)) if offset > 1 else sphere_mesh(2, radius=offset)
    built = build_all(scene)
    targets, _, _ = shared_edges_and_vertices(scene.tri_vertices)
    centre = scene.tri_vertices.reshape(-1, 3).mean(axis=0)
    d = targets - centre
    for label, st in built.items():
        t, p = intersect_prims(scene, st, np.broadcast_to(centre, d.shape), d)
        assert np.all(p >= 0), f"{label}: {(p < 0).sum()} rays through the cracks"


def test_teapot_edges_and_vertices_are_hit_from_every_direction():
    scene = teapot_body(4)
    built = build_all(scene)
    o, d = _rays_at_targets(scene, 10.0, _directions(3, 7))
    assert len(o) > 2 * scene.n_triangles  # the patches' interiors at least
    for label, st in built.items():
        t, p = intersect_prims(scene, st, o, d)
        assert np.all(p >= 0), f"{label}: {(p < 0).sum()} of {len(p)} rays through the cracks"
        assert np.all(t <= 1.0 + 1e-9), label
