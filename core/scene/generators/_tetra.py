"""SPD "tetra": the Sierpinski tetrahedron.
"""

from __future__ import annotations

import numpy as np

from core.scene.generators._parts import _Parts
from core.scene.generators._sizes import check_size
from core.scene.model import SOURCE_TRIANGLE, Camera, Scene


#: Tetrahedron corners A, B, C, D inscribed in the cube [-1, 1]^3.
_TETRA_CORNERS = np.array([[-1.0, -1.0, 1.0], [-1.0, 1.0, -1.0], [1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
#: Faces ABC, DCB, CDA, BAD (outward-facing, counter-clockwise seen from outside).
_TETRA_FACES = np.array([[0, 1, 2], [3, 2, 1], [2, 3, 0], [1, 0, 3]])


def _sierpinski(level: int, centre=(0.0, 0.0, 0.0), scale: float = 1.0) -> np.ndarray:
    """float64 (4^level, 3, 3): the faces of the 4^(level-1) leaf tetrahedra,
    each parent replaced by 4 half-size copies at its corners A, B, C, D."""
    centres = np.asarray(centre, dtype=np.float64).reshape(1, 3)
    half = scale
    for _ in range(level - 1):
        half *= 0.5
        centres = (centres[:, None, :] + half * _TETRA_CORNERS[None]).reshape(-1, 3)
    corners = centres[:, None, :] + half * _TETRA_CORNERS[None]  # (n, 4, 3)
    return corners[:, _TETRA_FACES].reshape(-1, 3, 3)


def tetra(size: int | None = None) -> Scene:
    """SPD "tetra": a Sierpinski tetrahedron of level ``size`` (default 6), the
    unit-cube-inscribed tetrahedron replaced size - 1 times by 4 half copies:
    4^size triangles (6: 4,096)."""
    level = check_size("tetra", size)
    parts = _Parts()
    red = parts.material(1.0, 0.2, 0.2, 1.0, 0.0, 100000.0, 0.0, 0.0)
    parts.triangles(_sierpinski(level), red, SOURCE_TRIANGLE)
    return parts.build(
        name=f"tetra-{level}",
        camera=Camera(
            eye=(1.02285, -3.17715, -2.17451), at=(-0.004103, -0.004103, 0.216539),
            up=(-0.816497, -0.816497, 0.816497), angle=45.0, hither=1.0,
        ),
        lights=[(2, -18, -5)],
    )
