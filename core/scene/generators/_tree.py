"""SPD-style "tree": a binary tree of cones with a sphere at every joint
(written from the SPD's description, not its file's exact numbers).
"""

from __future__ import annotations

import math

import numpy as np

from core.scene.generators._geometry import _unit
from core.scene.generators._parts import _Parts
from core.scene.generators._sizes import check_size
from core.scene.model import Camera, Scene


#: Tree: branch angles (degrees) either side of the parent's direction, the
#: turn of the branching plane per level, and the shrink factors per level.
TREE_ANGLES = (32.0, -24.0)
TREE_TWIST = 90.0
TREE_LENGTH = (0.78, 0.68)
TREE_TAPER = 0.72


def _rotate(v: np.ndarray, k: np.ndarray, angle: float) -> np.ndarray:
    """Rows of ``v`` rotated by ``angle`` radians about the unit rows of ``k`` (Rodrigues)."""
    c, s = math.cos(angle), math.sin(angle)
    return v * c + np.cross(k, v) * s + k * np.sum(k * v, axis=1, keepdims=True) * (1.0 - c)


def tree(size: int | None = None) -> Scene:
    """SPD-style "tree": a binary tree of ``size`` branch levels (default 12)
    on a ground square.  Every branch is a cone (2^size - 1 of them; 12:
    4,095) narrowing by TREE_TAPER to a joint sphere of the same radius; the
    tips' spheres are green leaves, the rest bark.  Each branch forks into two
    turned by TREE_ANGLES about an axis normal to it, the axis turning by
    TREE_TWIST a level, so the crown fills 3D.  12 levels: 8,191 sources, the
    SPD tree's count.  Not the SPD file's exact tree."""
    levels = check_size("tree", size)
    base = np.zeros((1, 3))
    d = np.array([[0.0, 0.0, 1.0]])
    axis = np.array([[1.0, 0.0, 0.0]])
    length = np.array([1.0])
    radius = 0.09
    cones, joints = [], []
    for level in range(levels):
        top = base + length[:, None] * d
        r_top = radius * TREE_TAPER
        cones.append(np.column_stack([base, np.full(len(base), radius), top, np.full(len(base), r_top)]))
        joints.append(np.column_stack([top, np.full(len(top), r_top)]))
        if level == levels - 1:
            break
        kids = [_rotate(d, axis, math.radians(a)) for a in TREE_ANGLES]
        d = _unit(np.stack(kids, axis=1).reshape(-1, 3))[0]
        axis = _unit(_rotate(np.repeat(axis, 2, axis=0), d, math.radians(TREE_TWIST)))[0]
        base = np.repeat(top, 2, axis=0)
        length = (length[:, None] * np.array(TREE_LENGTH)[None]).reshape(-1)
        radius = r_top
    parts = _Parts()
    ground = parts.material(0.4, 0.6, 0.3, 0.8, 0.0, 1.0, 0.0, 1.0)
    bark = parts.material(0.55, 0.4, 0.25, 0.8, 0.1, 10.0, 0.0, 1.0)
    leaf = parts.material(0.2, 0.7, 0.2, 0.7, 0.2, 20.0, 0.0, 1.0)
    half = 4.0
    parts.quads([[[-half, -half, 0.0], [half, -half, 0.0], [half, half, 0.0], [-half, half, 0.0]]], ground)
    # leaves (the last level's joints) enlarged a little so the crown reads
    leaves = joints[-1].copy()
    leaves[:, 3] = max(leaves[0, 3] * 2.5, 0.02)
    if len(joints) > 1:
        parts.add_spheres(np.concatenate(joints[:-1]), bark)
    parts.add_spheres(leaves, leaf)
    parts.add_cones(np.concatenate(cones), bark)
    return parts.build(
        name=f"tree-{levels}",
        camera=Camera(eye=(4.2, -5.6, 2.6), at=(0.0, 0.0, 1.6), up=(0.0, 0.0, 1.0), angle=45.0, hither=0.01),
        lights=[(5.0, -4.0, 8.0), (-4.0, -3.0, 6.0)],
    )
