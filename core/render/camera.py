"""Eye rays for the NFF pinhole camera.

Screen convention
-----------------
The camera looks from ``eye`` towards ``at``.  ``up`` need not be
perpendicular to the view direction: it is orthogonalised (Gram-Schmidt), so
the picture's vertical is the projection of ``up`` onto the screen plane.
Pixel column 0 is on the left (``-right``, with ``right = forward x up``),
row 0 at the top (``+up``).

Ray lattice
-----------
Every eye ray goes through a point of one lattice on the screen plane at unit
distance in front of the eye.  Lattice coordinates (i, j) are measured in
pixel steps from the screen centre (i to the right, j downwards); a step is
``step`` (``CameraFrame.step``) on that unit-distance screen:

- ``center`` sampling traces the W x H pixel centres, i = x - (W - 1) / 2
  for x = 0 .. W-1 (and likewise for rows).
- ``corners`` sampling (the SPD procedure) traces the (W+1) x (H+1) pixel
  corners, i = x - W / 2 for x = 0 .. W; a pixel is the mean of its four.

``angle`` (degrees) is NFF's full field of view "from the centre of the first
to the centre of the last pixel row/column", read as: from the first to the
last *traced* row/column of rays, on the narrower side of the lattice, with
the same step across and down (square pixels; a wider image sees more, not a
stretched picture).  So ``step = 2 tan(angle / 2) / (N - 1)`` with N the
lattice points on the narrower side: the pixel count for ``center`` and one
more for ``corners``, and in both modes the outermost traced rays make exactly
``angle / 2`` with the view direction.

For ``corners`` this is what the SPD ray counts require: the 513 corner rays
of a 512-pixel image span exactly ``angle``.  Brute-force eye rays through
that lattice hit the teapot 161,546 and the tetra 49,950 times, the published
counts; letting the 512 pixel centres span ``angle`` instead (corners half a
step outside) gives 49,797 for the tetra.  See tests/core/render/test_spd_invariants.py.
The two modes' fields of view therefore differ by one step in W (0.2 % at
512 pixels).

Hither
------
NFF's ``hither`` is a near clipping *plane*: an eye ray starts where it
crosses the plane at distance ``hither`` along the view direction, that is at
``t = hither / (d . forward)`` along the unit direction ``d``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from core.errors import AdagridError
from core.scene.model import Camera

SAMPLINGS = ("center", "corners")


class CameraFrame(NamedTuple):
    """A camera reduced to what the ray kernels need.

    ``frame`` float64 (16,): eye xyz, forward xyz, right xyz, up xyz (unit,
    orthonormal), step, hither -- the layout the render kernel reads.
    """

    frame: np.ndarray
    width: int
    height: int

    @property
    def step(self) -> float:
        return float(self.frame[12])


# Slots of CameraFrame.frame.
F_EYE, F_FWD, F_RIGHT, F_UP = 0, 3, 6, 9
F_STEP, F_HITHER = 12, 13
FRAME_LEN = 16


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    n = float(np.sqrt(v @ v))
    if not np.isfinite(n) or n == 0.0:
        raise AdagridError(f"camera: {what} has zero length; give the camera distinct 'from' and 'at' and an 'up' that is not along the view direction")
    return v / n


def camera_frame(camera: Camera, sampling: str = "center") -> CameraFrame:
    """Validate ``camera`` and compute its orthonormal frame and the lattice
    step of ``sampling`` (see the module docstring).

    Raises AdagridError for an unusable camera (eye at the look-at point, up
    parallel to the view direction, angle outside (0, 180), size < 1).

    Every tile of a render asks for the same frame, so each camera's frame
    is computed once (a few numpy calls, ~0.15 ms that would hold the
    interpreter lock per tile) and each caller gets its own copy.  The key
    is the camera's repr, exact to the bit (-0.0 is not 0.0)."""
    key = (repr(camera), sampling)
    cf = _FRAMES.get(key)
    if cf is None:
        cf = _frame(camera, sampling)
        if len(_FRAMES) >= MAX_FRAMES:
            _FRAMES.clear()
        _FRAMES[key] = cf
    return CameraFrame(cf.frame.copy(), cf.width, cf.height)


#: camera frames already computed, by (repr(camera), sampling); at most MAX_FRAMES.
_FRAMES: dict[tuple[str, str], CameraFrame] = {}
MAX_FRAMES = 256


def _frame(camera: Camera, sampling: str) -> CameraFrame:
    w, h = int(camera.width), int(camera.height)
    if w < 1 or h < 1:
        raise AdagridError(f"camera: resolution {w}x{h} is empty; give a width and height of at least 1 pixel")
    if not (0.0 < float(camera.angle) < 180.0):
        raise AdagridError(f"camera: angle {camera.angle} must lie strictly between 0 and 180 degrees")
    if not (float(camera.hither) >= 0.0 and math.isfinite(float(camera.hither))):
        raise AdagridError(f"camera: hither {camera.hither} must be a finite distance >= 0")
    eye = np.asarray(camera.eye, dtype=np.float64).reshape(3)
    at = np.asarray(camera.at, dtype=np.float64).reshape(3)
    up = np.asarray(camera.up, dtype=np.float64).reshape(3)
    fwd = _unit(at - eye, "the view direction (at - from)")
    # Gram-Schmidt: keep the part of up that is perpendicular to the view.
    up_perp = up - (up @ fwd) * fwd
    if float(np.sqrt(up_perp @ up_perp)) <= 1e-12 * float(np.sqrt(up @ up)):
        raise AdagridError("camera: 'up' is parallel to the view direction; give an up vector that is not along at - from")
    upv = _unit(up_perp, "up")
    right = _unit(np.cross(fwd, upv), "right")
    if sampling not in SAMPLINGS:
        raise AdagridError(f"unknown sampling {sampling!r}: choose one of {', '.join(SAMPLINGS)}")
    n = min(w, h) + (1 if sampling == "corners" else 0)
    half = math.tan(math.radians(float(camera.angle)) / 2.0)
    # One traced column has no "first to last" span: give it the 2-point step.
    step = 2.0 * half / (n - 1) if n > 1 else 2.0 * half
    frame = np.zeros(FRAME_LEN)
    frame[F_EYE:F_EYE + 3] = eye
    frame[F_FWD:F_FWD + 3] = fwd
    frame[F_RIGHT:F_RIGHT + 3] = right
    frame[F_UP:F_UP + 3] = upv
    frame[F_STEP] = step
    frame[F_HITHER] = float(camera.hither)
    return CameraFrame(frame, w, h)


def lattice(width: int, height: int, x0: int, y0: int, x1: int, y1: int, sampling: str):
    """Lattice coordinates of the eye rays a tile needs.

    Returns ``(li, lj, nx, ny)``: float64 (ny * nx,) arrays, row-major over the
    tile's lattice points, of pixel offsets from the screen centre (i to the
    right, j downwards), and the lattice size.  For ``center`` the points are
    the tile's pixel centres (nx = x1 - x0); for ``corners`` they are its pixel
    corners (nx = x1 - x0 + 1), shared with the neighbouring tiles.  Values are
    exact (integers or halves), so a point's ray does not depend on the tile.
    """
    if sampling == "center":
        xs = np.arange(x0, x1, dtype=np.float64) - (width - 1) / 2.0
        ys = np.arange(y0, y1, dtype=np.float64) - (height - 1) / 2.0
    elif sampling == "corners":
        xs = np.arange(x0, x1 + 1, dtype=np.float64) - width / 2.0
        ys = np.arange(y0, y1 + 1, dtype=np.float64) - height / 2.0
    else:
        raise AdagridError(f"unknown sampling {sampling!r}: choose one of {', '.join(SAMPLINGS)}")
    return np.tile(xs, len(ys)), np.repeat(ys, len(xs)), len(xs), len(ys)


def eye_rays(camera: Camera, sampling: str = "center", tile: tuple[int, int, int, int] | None = None):
    """The eye rays of ``camera`` (or of one tile of it), in Python, for tests
    and debugging; the renderer computes the same rays inside its kernel.

    Returns ``(origins, directions, tmin)``: float64 (n, 3), float64 (n, 3)
    unit, float64 (n,), row-major over the lattice points (see ``lattice``).
    """
    cf = camera_frame(camera, sampling)
    x0, y0, x1, y1 = tile if tile is not None else (0, 0, cf.width, cf.height)
    li, lj, _, _ = lattice(cf.width, cf.height, x0, y0, x1, y1, sampling)
    f = cf.frame
    s = f[F_STEP]
    d = (f[F_FWD:F_FWD + 3][None, :]
         + (li * s)[:, None] * f[F_RIGHT:F_RIGHT + 3][None, :]
         - (lj * s)[:, None] * f[F_UP:F_UP + 3][None, :])
    d /= np.sqrt(np.sum(d * d, axis=1))[:, None]
    o = np.broadcast_to(f[F_EYE:F_EYE + 3], d.shape).copy()
    tmin = f[F_HITHER] / (d @ f[F_FWD:F_FWD + 3])
    return o, d, tmin


def framing_camera(scene, width: int = 512, height: int = 512, angle: float = 45.0) -> Camera:
    """A camera that sees the whole of ``scene``'s bounding box, for scenes
    without one (OBJ input): looking at the box centre from the (+x, -y, +z)
    diagonal with z up, far enough that the bounding sphere fits the view."""
    b = scene.bounds()
    lo, hi = b[:3], b[3:]
    centre = (lo + hi) / 2.0
    radius = max(float(np.linalg.norm(hi - lo)) / 2.0, 1e-6)
    dist = radius / math.sin(math.radians(angle) / 2.0) * 1.05
    view = np.array([1.0, -1.6, 0.9])
    view /= np.linalg.norm(view)
    eye = centre + dist * view
    return Camera(
        eye=tuple(map(float, eye)), at=tuple(map(float, centre)), up=(0.0, 0.0, 1.0),
        angle=float(angle), hither=radius * 1e-4, width=int(width), height=int(height),
    )


def orbit_cameras(base: Camera, frames: int, centre=None, radius: float | None = None,
                  elevation: float | None = None) -> list[Camera]:
    """``frames`` views on a circle about the axis ``base.up`` through
    ``centre``, each looking at ``centre`` with ``base``'s up, angle, hither
    and size: a turntable.

    Defaults come from ``base``: the centre is its ``at``, the radius its
    eye's distance from the centre, the elevation (degrees above the plane
    perpendicular to ``up``) its eye's, and frame 0 sits at its eye's azimuth
    (with all three defaults, frame 0 is exactly ``base``).
    Frame k is ``360 k / frames`` degrees further, counter-clockwise seen from
    ``up``.  AdagridError for a circle no camera can look from (zero radius,
    elevation at or beyond +-90 degrees)."""
    frames = int(frames)
    if frames < 1:
        raise AdagridError(f"orbit: {frames} frames; give at least 1")
    own = centre is None and radius is None and elevation is None  # the circle through base.eye
    c = np.asarray(base.at if centre is None else centre, dtype=np.float64).reshape(3)
    axis = _unit(np.asarray(base.up, dtype=np.float64).reshape(3), "up")
    v = np.asarray(base.eye, dtype=np.float64).reshape(3) - c
    r = float(np.sqrt(v @ v)) if radius is None else float(radius)
    if not (math.isfinite(r) and r > 0.0):
        raise AdagridError(f"orbit: radius {r} must be a finite distance > 0 (the eye sits on the centre)")
    height = float(v @ axis)
    flat = v - height * axis
    if elevation is None:
        elevation = math.degrees(math.atan2(height, float(np.sqrt(flat @ flat))))
    if not (-90.0 < float(elevation) < 90.0):
        raise AdagridError(f"orbit: elevation {elevation} must lie strictly between -90 and 90 degrees "
                           "(at the poles the view runs along up)")
    if float(np.sqrt(flat @ flat)) <= 1e-12 * max(r, 1.0):  # the eye above the centre: any azimuth 0
        flat = np.cross(axis, [1.0, 0.0, 0.0])
        if float(np.sqrt(flat @ flat)) < 1e-6:
            flat = np.cross(axis, [0.0, 1.0, 0.0])
    e1 = flat / float(np.sqrt(flat @ flat))
    e2 = np.cross(axis, e1)
    el = math.radians(float(elevation))
    cams = []
    for k in range(frames):
        az = 2.0 * math.pi * k / frames
        eye = c + r * (math.cos(el) * (math.cos(az) * e1 + math.sin(az) * e2) + math.sin(el) * axis)
        if k == 0 and own:  # exactly the camera's own view, not its rounding
            eye = base.eye
        cams.append(replace(base, eye=tuple(map(float, eye)), at=tuple(map(float, c))))
    return cams
