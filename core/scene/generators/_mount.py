"""SPD-style "mount": a fractal (diamond-square) height field with glass spheres
over it (written from the SPD's description, not its file's exact numbers).
"""

from __future__ import annotations

import numpy as np

from core.scene.generators._parts import _Parts
from core.scene.generators._sizes import check_size
from core.scene.model import SOURCE_TRIANGLE, Camera, Scene


#: Seed of the mount's midpoint displacement (the scene is deterministic).
MOUNT_SEED = 1997
#: Amplitude factor per subdivision level (2^-H with roughness H = 0.8).
MOUNT_ROUGHNESS = 2.0**-0.8


def _neighbour_mean(h: np.ndarray, rows: np.ndarray, cols: np.ndarray, d: int) -> np.ndarray:
    """Mean of the (up to 4) lattice neighbours at distance d of the points
    (rows, cols) that lie inside ``h``."""
    total = np.zeros(len(rows))
    count = np.zeros(len(rows))
    n = h.shape[0]
    for dr, dc in ((-d, 0), (d, 0), (0, -d), (0, d)):
        r, c = rows + dr, cols + dc
        ok = (r >= 0) & (r < n) & (c >= 0) & (c < n)
        total[ok] += h[r[ok], c[ok]]
        count[ok] += 1
    return total / count


def _diamond_square(level: int, rng: np.random.Generator) -> np.ndarray:
    """float64 (2^level + 1, 2^level + 1): a fractal height field by
    diamond-square midpoint displacement; corners 0, the first centre 1 (the
    peak), displacements uniform in +-amplitude, the amplitude shrinking by
    MOUNT_ROUGHNESS a level."""
    n = 2**level
    h = np.zeros((n + 1, n + 1))
    step, amp, first = n, 0.5, True
    while step > 1:
        half = step // 2
        centre = np.arange(half, n, step)
        cr, cc = np.meshgrid(centre, centre, indexing="ij")
        mean = 0.25 * (h[cr - half, cc - half] + h[cr - half, cc + half] + h[cr + half, cc - half] + h[cr + half, cc + half])
        h[cr, cc] = 1.0 if first else mean + amp * rng.uniform(-1.0, 1.0, mean.shape)
        for r0, c0 in ((0, half), (half, 0)):
            rr, cc2 = np.meshgrid(np.arange(r0, n + 1, step), np.arange(c0, n + 1, step), indexing="ij")
            rr, cc2 = rr.ravel(), cc2.ravel()
            h[rr, cc2] = _neighbour_mean(h, rr, cc2, half) + amp * rng.uniform(-1.0, 1.0, len(rr))
        step, amp, first = half, amp * MOUNT_ROUGHNESS, False
    return h


def mount(size: int | None = None) -> Scene:
    """SPD-style "mount": a fractal mountain over [-1, 1]^2 with four glass
    spheres above it.  The height field is ``_diamond_square`` at level
    ``size`` (default 6), each lattice cell two triangles (2 x 4^size
    triangles; 6: 8,192, as the SPD's mount), shared corners exactly equal so
    the surface has no cracks.  Not the SPD file's exact mountain."""
    level = check_size("mount", size)
    n = 2**level
    h = 0.45 * np.clip(_diamond_square(level, np.random.default_rng(MOUNT_SEED)), -0.2, None)
    xy = np.linspace(-1.0, 1.0, n + 1)
    gx, gy = np.meshgrid(xy, xy, indexing="ij")
    v = np.stack([gx, gy, h], axis=-1)  # (n + 1, n + 1, 3), x outer
    p00, p10, p11, p01 = v[:-1, :-1], v[1:, :-1], v[1:, 1:], v[:-1, 1:]
    # counter-clockwise seen from above: normals point up
    tri = np.stack([np.stack([p00, p10, p11], axis=2), np.stack([p00, p11, p01], axis=2)], axis=2).reshape(-1, 3, 3)
    parts = _Parts()
    rock = parts.material(1.0, 0.9, 0.7, 0.5, 0.0, 0.0, 0.0, 1.0)
    glass = parts.material(1.0, 1.0, 1.0, 0.0, 0.5, 30.0, 0.9, 1.5)
    parts.triangles(tri, rock, SOURCE_TRIANGLE)
    centres = np.array([[-0.45, -0.4], [0.4, -0.5], [0.35, 0.45], [-0.5, 0.35]])
    radius = 0.14
    top = float(h.max())
    parts.add_spheres([(x, y, top + 1.5 * radius, radius) for x, y in centres], glass)
    return parts.build(
        name=f"mount-{level}",
        camera=Camera(eye=(-1.6, -2.6, 1.5), at=(0.0, 0.0, 0.15), up=(0.0, 0.0, 1.0), angle=45.0, hither=0.01),
        lights=[(-3.0, -2.0, 4.0), (2.5, -3.0, 3.0)],
    )
