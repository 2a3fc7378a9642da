"""SPD "balls": the recursive sphereflake on a ground polygon.
"""

from __future__ import annotations

import math

import numpy as np

from core.scene.generators._parts import _Parts
from core.scene.generators._sizes import check_size
from core.scene.model import Camera, Scene


#: Sphereflake child radius over parent radius (SPD balls).
FLAKE_RADIUS_RATIO = 1.0 / 3.0


def _axis_rotation(axis, angle: float) -> np.ndarray:
    """float64 (3, 3): right-handed rotation by ``angle`` radians about ``axis``."""
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) * math.cos(angle) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * np.outer(k, k)


def _rotations_from_z(d: np.ndarray) -> np.ndarray:
    """float64 (n, 3, 3): for unit directions ``d`` (n, 3), the shortest-arc
    rotation taking +z to d (about z x d); +z itself gives the identity and -z a
    half turn about y."""
    sin = np.hypot(d[:, 0], d[:, 1])
    cos = d[:, 2]
    safe = np.where(sin > 1e-12, sin, 1.0)
    kx, ky = -d[:, 1] / safe, d[:, 0] / safe  # unit z x d; its z component is 0
    one_c = 1.0 - cos
    r = np.empty((len(d), 3, 3))
    r[:, 0, 0] = cos + one_c * kx * kx
    r[:, 0, 1] = one_c * kx * ky
    r[:, 0, 2] = sin * ky
    r[:, 1, 0] = one_c * kx * ky
    r[:, 1, 1] = cos + one_c * ky * ky
    r[:, 1, 2] = -sin * kx
    r[:, 2, 0] = -sin * ky
    r[:, 2, 1] = sin * kx
    r[:, 2, 2] = cos
    polar = sin <= 1e-12
    if polar.any():
        r[polar] = np.where(cos[polar, None, None] > 0, np.eye(3), np.diag([-1.0, 1.0, -1.0]))
    return r


def _flake_directions() -> np.ndarray:
    """float64 (9, 3): unit directions of a sphere's children in its own frame
    (parent direction +z): three triplets 120 degrees apart about z, each a
    triplet of cube-face diagonals tilted so one of them rises 54.7 degrees
    (asin(2 / sqrt 6)) from the equator; 3 children end up above, 6 below."""
    h = 1.0 / math.sqrt(2.0)
    trio = np.array([[h, h, 0.0], [h, 0.0, -h], [0.0, h, -h]])
    tilt = _axis_rotation([1.0, -1.0, 0.0], math.asin(2.0 / math.sqrt(6.0)))
    trio = trio @ tilt.T
    sets = [trio @ _axis_rotation([0.0, 0.0, 1.0], k * 2.0 * math.pi / 3.0).T for k in range(3)]
    return np.concatenate(sets)


def sphereflake(size: int | None = None) -> Scene:
    """SPD "balls": a sphereflake of recursion level ``size`` (default 4) on a
    24 x 24 ground square.

    The root sphere (radius 0.5 at the origin) points along +z; every sphere
    of radius r has 9 children of radius r/3 touching it, at distance 4r/3
    along the directions of :func:`_flake_directions` turned (shortest arc)
    from +z onto the parent's own direction, and each child points away from
    its parent.  Spheres are listed depth first (sphere, then each child's
    subtree), as the SPD file lists them.  Level k: sum_{i=0..k} 9^i spheres.
    """
    level = check_size("sphereflake", size)
    objset = _flake_directions()
    count = sum(9**i for i in range(level + 1))
    spheres = np.empty((count, 4))
    centres = np.zeros((1, 3))
    dirs = np.array([[0.0, 0.0, 1.0]])
    pos = np.zeros(1, dtype=np.int64)
    radius = 0.5
    spheres[0] = (0.0, 0.0, 0.0, radius)
    for depth in range(1, level + 1):
        child_dirs = np.einsum("nij,kj->nki", _rotations_from_z(dirs), objset)  # (n, 9, 3)
        centres = (centres[:, None, :] + radius * (1.0 + FLAKE_RADIUS_RATIO) * child_dirs).reshape(-1, 3)
        dirs = child_dirs.reshape(-1, 3)
        radius *= FLAKE_RADIUS_RATIO
        # depth-first position: parent, then 9 subtrees of this many spheres
        subtree = sum(9**i for i in range(level - depth + 1))
        pos = (pos[:, None] + 1 + np.arange(9) * subtree).reshape(-1)
        spheres[pos, :3] = centres
        spheres[pos, 3] = radius

    parts = _Parts()
    ground = parts.material(1.0, 0.75, 0.33, 0.8, 0.0, 100000.0, 0.0, 1.0)
    balls = parts.material(1.0, 0.9, 0.7, 0.5, 0.5, 3.0827, 0.0, 1.0)
    parts.quads([[[12, 12, -0.5], [-12, 12, -0.5], [-12, -12, -0.5], [12, -12, -0.5]]], ground)
    parts.add_spheres(spheres, balls)
    return parts.build(
        name=f"sphereflake-{level}",
        camera=Camera(eye=(2.1, 1.3, 1.7), at=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0), angle=45.0, hither=0.01),
        lights=[(4, 3, 2), (1, -4, 4), (-3, 1, 5)],
    )
