"""SPD-style "gears": prisms over non-convex 144-vertex outlines.
"""

from __future__ import annotations

import math

import numpy as np

from core.scene.generators._parts import _Parts
from core.scene.generators._sizes import check_size
from core.scene.model import SOURCE_POLYGON, Camera, Scene
from core.scene.triangulate import triangulate_many


#: Teeth per gear; 4 outline vertices per tooth give the SPD gears' 144-gons.
GEAR_TEETH = 36


def _gear_outline(teeth: int, inner: float, outer: float, phase: float) -> np.ndarray:
    """float64 (4 * teeth, 2): a non-convex gear outline, counter-clockwise;
    per tooth a root point, two tip points and a root point again (trapezoid
    teeth with half the pitch on top)."""
    pitch = 2.0 * math.pi / teeth
    frac = np.array([0.0, 0.2, 0.45, 0.65])  # root, tip, tip, root, as fractions of a pitch
    rad = np.array([inner, outer, outer, inner])
    ang = phase + (np.arange(teeth)[:, None] + frac[None]) * pitch
    r = np.broadcast_to(rad, ang.shape)
    return np.stack([r * np.cos(ang), r * np.sin(ang)], axis=-1).reshape(-1, 2)


def gears(size: int | None = None) -> Scene:
    """SPD-style "gears": ``size`` x ``size`` gears (default 4) standing on a
    floor square; each gear a prism over a non-convex 144-vertex outline
    (:data:`GEAR_TEETH` trapezoid teeth): top and bottom faces are single
    144-gon polygon sources triangulated by the NFF reader's ear clipper, and
    the 144 side walls are quads.  Neighbours are turned half a tooth so their
    teeth interleave.  Not the SPD file's exact layout."""
    n = check_size("gears", size)
    parts = _Parts()
    floor = parts.material(0.6, 0.6, 0.6, 0.8, 0.0, 1.0, 0.0, 1.0)
    metal = [parts.material(0.9, 0.6, 0.2, 0.6, 0.4, 30.0, 0.0, 1.0),
             parts.material(0.4, 0.6, 0.9, 0.6, 0.4, 30.0, 0.0, 1.0)]
    spacing, thick = 1.88, 0.25
    half = 0.5 * spacing * n + 0.5
    parts.quads([[[-half, -half, 0.0], [half, -half, 0.0], [half, half, 0.0], [-half, half, 0.0]]], floor)
    pitch = 2.0 * math.pi / GEAR_TEETH
    for parity in (0, 1):
        ij = [(i, j) for i in range(n) for j in range(n) if (i + j) % 2 == parity]
        if not ij:
            continue
        outline = _gear_outline(GEAR_TEETH, 0.85, 1.0, 0.5 * pitch * parity)
        k = len(outline)
        centres = (np.array(ij, dtype=np.float64) - 0.5 * (n - 1)) * spacing
        xy = centres[:, None, :] + outline[None]  # (g, k, 2)
        bottom = np.concatenate([xy, np.zeros((len(ij), k, 1))], axis=2)
        top = np.concatenate([xy, np.full((len(ij), k, 1), thick)], axis=2)
        # caps: top counter-clockwise seen from above (normal +z), bottom reversed
        caps = np.stack([top, bottom[:, ::-1]], axis=1).reshape(-1, 3)
        index = triangulate_many(caps, np.arange(0, len(caps) + 1, k))
        parts.triangles(caps[index], metal[parity], SOURCE_POLYGON,
                        group=np.repeat(np.arange(2 * len(ij)), k - 2))
        nxt = np.roll(np.arange(k), -1)
        walls = np.stack([bottom, bottom[:, nxt], top[:, nxt], top], axis=2)  # outward, (g, k, 4, 3)
        parts.quads(walls.reshape(-1, 4, 3), metal[parity])
    return parts.build(
        name=f"gears-{n}",
        camera=Camera(eye=(0.6 * half, -2.2 * half, 1.6 * half), at=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0),
                      angle=45.0, hither=0.01),
        lights=[(2.0 * half, -half, 3.0 * half), (-2.0 * half, -2.0 * half, 2.0 * half)],
    )
