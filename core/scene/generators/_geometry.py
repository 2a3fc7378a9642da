"""Small geometry helpers shared by several scene families.
"""

from __future__ import annotations

import numpy as np


def _unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0), n[..., 0]


def _checkerboard(n: int, lo: float, hi: float, z: float) -> tuple[np.ndarray, np.ndarray]:
    """Quads float64 (n*n, 4, 3) of an n x n board in the plane z, x outer and
    y inner loop, corners (x0,y0) (x1,y0) (x1,y1) (x0,y1); and bool (n*n,),
    true on the cells with i + j odd."""
    edges = np.linspace(lo, hi, n + 1)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    i, j = i.ravel(), j.ravel()
    x0, x1, y0, y1 = edges[i], edges[i + 1], edges[j], edges[j + 1]
    zz = np.full_like(x0, z)
    quads = np.stack(
        [np.stack([x0, y0, zz], 1), np.stack([x1, y0, zz], 1), np.stack([x1, y1, zz], 1), np.stack([x0, y1, zz], 1)],
        axis=1,
    )
    return quads, (i + j) % 2 == 1
