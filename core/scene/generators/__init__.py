"""Procedural test scenes: the SPD databases and the adaptive-grids paper's stress scenes.

Written from the published descriptions of Eric Haines' Standard Procedural
Databases (SPD) and of the scenes of Klimaszewski & Sederberg (1997):

==============  ====================================================  ==========
name            what                                                  size
==============  ====================================================  ==========
``sphereflake`` SPD "balls": recursive sphereflake on a ground         level 0-7
                polygon; level k has sum_{i<=k} 9^i spheres (4: 7,381)
``teapot``      SPD "teapot": the 32 Bezier patches of the Utah        K 1-512
                teapot, K x K quads per patch, smooth normals, over a
                12 x 12 checkerboard (K = 12: 9,120 + 144 polygons)
``tetra``       SPD "tetra": Sierpinski tetrahedron, 4^k triangles     level 1-10
``stadium``     "teapot in a stadium": a teapot ~1e-3 of a huge        K 1-512
                sparse stadium of big triangles and floodlight spheres
``space``       many small clusters (sphereflakes, tetrahedra) far     clusters
                apart in an empty volume, seeded and deterministic     1-20000
``patch``       one flat bicubic Bezier patch in the plane z = 0,      K 1-1024
                parallel to the image plane (the paper's Table 1)
``gears``       SPD-style gears: prisms over non-convex 144-vertex     per side
                outlines (not the SPD file's exact layout)             1-64
``mount``       SPD-style "mount": a fractal (diamond-square) height   level 1-10
                field of 2 x 4^k triangles and 4 glass spheres over it
``tree``        SPD-style "tree": a binary tree of 2^k - 1 cones with  levels 1-18
                a sphere at every joint (green leaves at the tips)
``rings``       SPD-style "rings": tilted rings of 12 cylinders and    layers 1-100
                12 spheres each on concentric pentagons
==============  ====================================================  ==========

One module per family (``_sphereflake``, ``_teapot``, ``_tetra``,
``_stadium``, ``_space``, ``_patch``, ``_gears``, ``_mount``, ``_tree``,
``_rings``), over the shared scene assembly (``_parts``), size checks
(``_sizes``), geometry helpers (``_geometry``) and Bezier patches
(``_bezier``).  This package is their one face: import every name from
``core.scene.generators``.

Every generator is ``generator(size=None) -> Scene`` (``None``: the default
size above), vectorised with numpy, deterministic, and validates ``size``.
Source primitives are numbered in global primitive order (triangles, then
spheres), which is also the order an NFF writer lists them in, so a scene
survives ``write -> read`` with its source counts.
"""

from __future__ import annotations

from typing import Callable

from core.errors import AdagridError
from core.scene.generators._bezier import bezier_grid, teapot_mesh, tessellate_bezier
from core.scene.generators._gears import GEAR_TEETH, gears
from core.scene.generators._mount import MOUNT_ROUGHNESS, MOUNT_SEED, mount
from core.scene.generators._parts import SPD_BACKGROUND
from core.scene.generators._patch import patch
from core.scene.generators._rings import RING_RADIUS, RING_SEGMENTS, RING_TILT, RING_TUBE, rings
from core.scene.generators._sizes import SIZES, check_size
from core.scene.generators._space import (
    SPACE_EXTENT,
    SPACE_FLAKE_LEVEL,
    SPACE_FLAKE_SPHERES,
    SPACE_SEED,
    SPACE_TETRA_LEVEL,
    SPACE_TETRA_TRIANGLES,
    space,
)
from core.scene.generators._sphereflake import FLAKE_RADIUS_RATIO, sphereflake
from core.scene.generators._stadium import STADIUM_RADIUS, stadium
from core.scene.generators._teapot import teapot
from core.scene.generators._tetra import tetra
from core.scene.generators._tree import TREE_ANGLES, TREE_LENGTH, TREE_TAPER, TREE_TWIST, tree
from core.scene.model import Scene

__all__ = [
    "FLAKE_RADIUS_RATIO", "GEAR_TEETH", "GENERATORS", "MOUNT_ROUGHNESS", "MOUNT_SEED", "RING_RADIUS",
    "RING_SEGMENTS", "RING_TILT", "RING_TUBE", "SIZES", "SPACE_EXTENT", "SPACE_FLAKE_LEVEL",
    "SPACE_FLAKE_SPHERES", "SPACE_SEED", "SPACE_TETRA_LEVEL", "SPACE_TETRA_TRIANGLES", "SPD_BACKGROUND",
    "STADIUM_RADIUS", "TREE_ANGLES", "TREE_LENGTH", "TREE_TAPER", "TREE_TWIST", "bezier_grid", "check_size",
    "gears", "generate", "mount", "patch", "rings", "space", "sphereflake", "stadium", "teapot", "teapot_mesh",
    "tessellate_bezier", "tetra", "tree",
]


#: name -> generator(size=None) -> Scene.
GENERATORS: dict[str, Callable[..., Scene]] = {
    "sphereflake": sphereflake,
    "teapot": teapot,
    "tetra": tetra,
    "stadium": stadium,
    "space": space,
    "patch": patch,
    "gears": gears,
    "mount": mount,
    "tree": tree,
    "rings": rings,
}


def generate(name: str, size: int | None = None) -> Scene:
    """Generate the scene ``name`` (a key of GENERATORS) at ``size`` (None: its
    default).  Raises AdagridError for an unknown name or a bad size."""
    try:
        generator = GENERATORS[name]
    except (KeyError, TypeError):
        raise AdagridError(
            f"unknown scene generator {name!r}; choose one of: {', '.join(sorted(GENERATORS))}"
        ) from None
    return generator(size)
