""""space": many small clusters (sphereflakes, Sierpinski tetrahedra) far apart
in an empty volume, seeded and deterministic.
"""

from __future__ import annotations

import numpy as np

from core.scene.generators._parts import _Parts
from core.scene.generators._sizes import check_size
from core.scene.generators._sphereflake import sphereflake
from core.scene.generators._tetra import _sierpinski
from core.scene.model import SOURCE_TRIANGLE, Camera, Scene


#: Edge of the cube the space clusters are scattered in.
SPACE_EXTENT = 1000.0
#: Seed of the space scene's numpy Generator.
SPACE_SEED = 1997
#: Detail of the space clusters: sphereflake and Sierpinski levels.  A cluster
#: must hold hundreds of primitives for the scene to test what it is for: a
#: regular n^(1/3) grid puts each cluster in one or two voxels, so a ray
#: through a cluster's voxel tests the whole cluster.
SPACE_FLAKE_LEVEL = 3
SPACE_TETRA_LEVEL = 5
#: Primitives per even (sphereflake) and odd (Sierpinski) cluster.
SPACE_FLAKE_SPHERES = sum(9**i for i in range(SPACE_FLAKE_LEVEL + 1))
SPACE_TETRA_TRIANGLES = 4**SPACE_TETRA_LEVEL


def space(size: int | None = None) -> Scene:
    """Sparse "space": ``size`` clusters (default 100) scattered uniformly in a
    cube of edge 1000 centred on the origin (numpy Generator seeded 1997).

    Even clusters are sphereflakes of level SPACE_FLAKE_LEVEL (3: 820
    spheres), odd ones Sierpinski tetrahedra of level SPACE_TETRA_LEVEL (5:
    1,024 triangles), each scaled 2 to 8, so a cluster is ~1% of the scene.  The camera looks at the first cluster from just outside
    it, towards the centre, with the rest of the volume behind."""
    count = check_size("space", size)
    rng = np.random.default_rng(SPACE_SEED)
    centres = rng.uniform(-0.5 * SPACE_EXTENT, 0.5 * SPACE_EXTENT, size=(count, 3))
    scales = rng.uniform(2.0, 8.0, size=count)

    parts = _Parts()
    flake_mat = parts.material(0.9, 0.8, 0.6, 0.6, 0.4, 20.0, 0.0, 1.0)
    tetra_mat = parts.material(0.3, 0.6, 0.9, 0.8, 0.2, 10.0, 0.0, 1.0)
    flake = sphereflake(SPACE_FLAKE_LEVEL).spheres  # unit sphereflake, root radius 0.5 at the origin
    tet = _sierpinski(SPACE_TETRA_LEVEL)  # in [-1, 1]^3
    fl = np.arange(0, count, 2)
    te = np.arange(1, count, 2)
    sph = np.empty((len(fl), len(flake), 4))
    sph[..., :3] = centres[fl, None, :] + scales[fl, None, None] * flake[None, :, :3]
    sph[..., 3] = scales[fl, None] * flake[None, :, 3]
    tris = centres[te, None, None, :] + 0.5 * scales[te, None, None, None] * tet[None]
    parts.triangles(tris.reshape(-1, 3, 3), tetra_mat, SOURCE_TRIANGLE)
    parts.add_spheres(sph.reshape(-1, 4), flake_mat)
    # look at the first cluster from just outside it, towards the volume centre,
    # so that one cluster fills part of the view and the others lie behind it
    at = centres[0]
    out = at / max(float(np.linalg.norm(at)), 1e-9)
    eye = at + 6.0 * scales[0] * out
    d = SPACE_EXTENT
    return parts.build(
        name=f"space-{count}",
        camera=Camera(eye=tuple(eye), at=tuple(at), up=(0.0, 0.0, 1.0), angle=45.0, hither=0.1),
        lights=[tuple(eye + [0.0, 0.0, 4.0 * scales[0]]), (2 * d, 1.5 * d, 3 * d)],
        background=(0.0, 0.0, 0.02),
    )
