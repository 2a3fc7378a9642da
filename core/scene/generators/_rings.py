"""SPD-style "rings": tilted rings of cylinders and spheres on concentric
pentagons (written from the SPD's description, not its file's exact numbers).
"""

from __future__ import annotations

import math

import numpy as np

from core.scene.generators._geometry import _unit
from core.scene.generators._parts import _Parts
from core.scene.generators._sizes import check_size
from core.scene.model import Camera, Scene


#: Rings: segments per ring, ring radius and tube radius relative to the
#: pentagons' spacing, and the tilt of a ring's plane (alternating sign).
RING_SEGMENTS = 12
RING_RADIUS = 0.62
RING_TUBE = 0.06
RING_TILT = 55.0


def rings(size: int | None = None) -> Scene:
    """SPD-style "rings": one ring at the centre and 5 j rings evenly spaced
    along the j-th concentric pentagon (circumradius j), j = 1..``size``
    (default 11: 331 rings), over a floor square.  A ring is RING_SEGMENTS
    cylinders (cones of equal radii) between points of a circle of radius
    RING_RADIUS, with a sphere at every joint; its plane stands tilted by
    +-RING_TILT about the radial direction, alternating, so neighbours cross.
    Not the SPD file's exact pattern."""
    layers = check_size("rings", size)
    centres = [np.zeros((1, 2))]
    for j in range(1, layers + 1):
        corner = j * np.stack([np.cos(np.arange(6) * 0.4 * math.pi + 0.5 * math.pi),
                               np.sin(np.arange(6) * 0.4 * math.pi + 0.5 * math.pi)], axis=1)
        f = np.arange(j) / j  # j rings per edge, 5 j per pentagon
        centres.append((corner[:5, None] * (1.0 - f)[None, :, None] + corner[1:, None] * f[None, :, None]).reshape(-1, 2))
    c2 = np.concatenate(centres)
    m = len(c2)
    z = RING_RADIUS + 0.2
    c = np.column_stack([c2, np.full(m, z)])
    radial = np.column_stack([c2, np.zeros(m)])
    radial, norm = _unit(radial)
    radial[norm == 0] = (1.0, 0.0, 0.0)  # the centre ring
    up = np.tile([0.0, 0.0, 1.0], (m, 1))
    sign = np.where(np.arange(m) % 2 == 0, 1.0, -1.0)
    tilt = math.radians(RING_TILT)
    # the ring's plane holds e1 (tangential) and e2 (vertical, tilted about the radial direction)
    tangent = np.cross(up, radial)
    e1 = radial
    e2 = up * math.cos(tilt) + sign[:, None] * tangent * math.sin(tilt)
    theta = 2.0 * math.pi * np.arange(RING_SEGMENTS) / RING_SEGMENTS
    pts = c[:, None] + RING_RADIUS * (np.cos(theta)[None, :, None] * e1[:, None] + np.sin(theta)[None, :, None] * e2[:, None])
    nxt = np.roll(pts, -1, axis=1)
    r = np.full((m, RING_SEGMENTS, 1), RING_TUBE)
    parts = _Parts()
    floor = parts.material(0.7, 0.7, 0.7, 0.8, 0.0, 1.0, 0.0, 1.0)
    colours = [parts.material(*rgb, 0.6, 0.4, 25.0, 0.0, 1.0) for rgb in ((0.9, 0.3, 0.2), (0.2, 0.5, 0.9), (0.9, 0.8, 0.2))]
    half = layers + 1.5
    parts.quads([[[-half, -half, 0.0], [half, -half, 0.0], [half, half, 0.0], [-half, half, 0.0]]], floor)
    for k, mat in enumerate(colours):  # (the scene lists every sphere before every cone)
        sel = np.arange(m) % 3 == k
        if np.any(sel):
            parts.add_spheres(np.concatenate([pts[sel], r[sel]], axis=2).reshape(-1, 4), mat)
            parts.add_cones(np.concatenate([pts[sel], r[sel], nxt[sel], r[sel]], axis=2).reshape(-1, 8), mat)
    extent = layers + 1.0
    return parts.build(
        name=f"rings-{layers}",
        camera=Camera(eye=(0.35 * extent, -1.9 * extent, 1.5 * extent), at=(0.0, 0.0, 0.5), up=(0.0, 0.0, 1.0),
                      angle=45.0, hither=0.01),
        lights=[(extent, -2.0 * extent, 3.0 * extent), (-2.0 * extent, -extent, 2.0 * extent)],
    )
