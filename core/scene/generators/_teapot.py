"""SPD "teapot": the tessellated Utah teapot over a checkerboard.
"""

from __future__ import annotations

from core.scene.generators._bezier import teapot_mesh
from core.scene.generators._geometry import _checkerboard
from core.scene.generators._parts import _Parts
from core.scene.generators._sizes import check_size
from core.scene.model import SOURCE_PATCH, Camera, Scene


def _teapot_parts(parts: _Parts, level: int) -> None:
    """SPD teapot content: 12 x 12 checkerboard on [-4, 4]^2 (white cells
    first, then grey) and the tessellated teapot."""
    white = parts.material(1.0, 1.0, 1.0, 0.5, 0.5, 4.81884, 0.0, 0.0)
    grey = parts.material(0.5, 0.5, 0.5, 0.5, 0.5, 4.81884, 0.0, 0.0)
    pot = parts.material(1.0, 0.5, 0.1, 0.75, 0.25, 3.0827, 0.0, 0.0)
    quads, odd = _checkerboard(12, -4.0, 4.0, 0.0)
    parts.quads(quads[odd], white)
    parts.quads(quads[~odd], grey)
    tri, nrm, _ = teapot_mesh(level)
    parts.triangles(tri, pot, SOURCE_PATCH, normals=nrm)


def teapot(size: int | None = None) -> Scene:
    """SPD "teapot": the Utah teapot tessellated at ``size`` (default 12) over
    a 12 x 12 checkerboard.

    Triangles: 288 floor triangles (144 quads, SOURCE_POLYGON), then
    64 size^2 - 8 size smooth patch triangles (SOURCE_PATCH; size 12: 9,120,
    as the SPD file); at size 1 the spout tip's corners are collinear and its
    2 patches vanish too."""
    level = check_size("teapot", size)
    parts = _Parts()
    _teapot_parts(parts, level)
    return parts.build(
        name=f"teapot-{level}",
        camera=Camera(eye=(4.86, 7.2, 5.4), at=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0), angle=45.0, hither=1.0),
        lights=[(-3.1, 9.8, 12.1), (11.3, 5.1, 8.8)],
    )
