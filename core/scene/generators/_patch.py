""""patch": one flat bicubic Bezier patch parallel to the image plane (the
adaptive-grids paper's Table 1).
"""

from __future__ import annotations

import numpy as np

from core.scene.generators._bezier import tessellate_bezier
from core.scene.generators._parts import _Parts
from core.scene.generators._sizes import check_size
from core.scene.model import SOURCE_PATCH, Camera, Scene


#: Control points (4, 4, 3) of the flat patch: a warped grid in z = 0, u along
#: +x and v along +y, so dS/du x dS/dv = +z faces the camera.
_FLAT_PATCH = np.array(
    [
        [[-1.0, -1.0, 0], [-0.2, -1.1, 0], [0.4, -0.9, 0], [1.0, -1.0, 0]],
        [[-1.1, -0.3, 0], [-0.5, -0.1, 0], [0.3, -0.5, 0], [0.9, -0.3, 0]],
        [[-0.9, 0.3, 0], [-0.1, 0.6, 0], [0.6, 0.2, 0], [1.1, 0.4, 0]],
        [[-1.0, 1.0, 0], [-0.4, 0.9, 0], [0.2, 1.1, 0], [1.0, 1.0, 0]],
    ],
    dtype=np.float64,
)


def patch(size: int | None = None) -> Scene:
    """A flat bicubic Bezier patch in the plane z = 0 (zero thickness along the
    view axis), tessellated into ``size`` x ``size`` quads (default 32): 2 size^2
    smooth triangles, all normals +z.  The camera looks straight down -z."""
    level = check_size("patch", size)
    tri, nrm, _ = tessellate_bezier(_FLAT_PATCH[None], level)
    parts = _Parts()
    mat = parts.material(0.8, 0.7, 0.3, 0.8, 0.2, 20.0, 0.0, 1.0)
    parts.triangles(tri, mat, SOURCE_PATCH, normals=nrm)
    return parts.build(
        name=f"patch-{level}",
        camera=Camera(eye=(0.0, 0.0, 3.5), at=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), angle=45.0, hither=0.01),
        lights=[(1.0, 2.0, 4.0)],
    )
