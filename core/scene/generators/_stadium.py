""""Teapot in a stadium": the SPD teapot scene, ~1e-3 of a huge sparse stadium.
"""

from __future__ import annotations

import math

import numpy as np

from core.scene.generators._geometry import _checkerboard
from core.scene.generators._parts import _Parts
from core.scene.generators._sizes import check_size
from core.scene.generators._teapot import _teapot_parts
from core.scene.model import Camera, Scene


#: Stadium radius; the teapot (about 6.5 wide) is ~1e-3 of the scene.
STADIUM_RADIUS = 3000.0


def stadium(size: int | None = None) -> Scene:
    """"Teapot in a stadium": the SPD teapot scene (tessellated at ``size``,
    default 12) on the centre spot of a stadium 6 km across.

    Around it: an 8 x 8 field of 750-unit squares at z = -0.01 (just under the
    checkerboard), 6 tiers of stands (48 segments, a riser and a tread quad
    each) from radius 1500 to 3000 rising to z = 900, and 12 floodlight
    spheres of radius 60 on a ring of radius 3100 at z = 1500.  The camera
    frames the teapot, so renders show it with stands behind."""
    level = check_size("stadium", size)
    parts = _Parts()
    _teapot_parts(parts, level)
    field = parts.material(0.2, 0.6, 0.2, 0.8, 0.0, 1.0, 0.0, 1.0)
    stands = parts.material(0.6, 0.6, 0.65, 0.8, 0.1, 10.0, 0.0, 1.0)
    lamps = parts.material(1.0, 1.0, 0.9, 0.9, 0.3, 20.0, 0.0, 1.0)
    quads, _ = _checkerboard(8, -STADIUM_RADIUS, STADIUM_RADIUS, -0.01)
    parts.quads(quads, field)

    seg, tiers = 48, 6
    a = np.linspace(0.0, 2.0 * math.pi, seg + 1)
    ca, sa = np.cos(a), np.sin(a)
    radii = np.linspace(0.5 * STADIUM_RADIUS, STADIUM_RADIUS, tiers + 1)
    heights = np.linspace(0.0, 0.3 * STADIUM_RADIUS, tiers + 1)

    def ring(r, z, k):
        return np.stack([r * ca[k], r * sa[k], np.full(len(k), z)], axis=1)

    k0, k1 = np.arange(seg), np.arange(1, seg + 1)
    steps = []
    for t in range(tiers):
        r, z0, z1, r_next = radii[t], heights[t], heights[t + 1], radii[t + 1]
        riser = np.stack([ring(r, z0, k0), ring(r, z0, k1), ring(r, z1, k1), ring(r, z1, k0)], axis=1)
        tread = np.stack([ring(r, z1, k0), ring(r, z1, k1), ring(r_next, z1, k1), ring(r_next, z1, k0)], axis=1)
        steps += [riser, tread]
    parts.quads(np.concatenate(steps), stands)

    b = np.linspace(0.0, 2.0 * math.pi, 12, endpoint=False)
    ring_r = STADIUM_RADIUS + 100.0
    parts.add_spheres(
        np.stack([ring_r * np.cos(b), ring_r * np.sin(b), np.full(12, 1500.0), np.full(12, 60.0)], axis=1), lamps
    )
    return parts.build(
        name=f"stadium-{level}",
        camera=Camera(eye=(4.86, 7.2, 5.4), at=(0.0, 0.0, 1.0), up=(0.0, 0.0, 1.0), angle=45.0, hither=0.1),
        lights=[(-3.1, 9.8, 12.1), (0.0, 0.0, 2000.0)],
    )
