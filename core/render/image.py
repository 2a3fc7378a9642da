"""Images out: linear RGB float arrays to 8-bit PNG.

Values are clamped to [0, 1] and scaled to 0..255 with rounding, with no gamma
curve: the SPD shading model (Lambert plus Phong, light intensities summing
to about 1) was designed for direct display, and its reference pictures are
shown that way.  An sRGB curve would wash out the ambient-lit regions.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image


#: zlib level of the PNGs written: 1 encodes a 512 x 512 render 2-3x faster
#: than Pillow's default 6 (12 against 26 ms on the teapot) for files 10-30 %
#: larger; the encode is the one serial step of a parallel render's stitch.
PNG_COMPRESS_LEVEL = 1


def to_8bit(rgb: np.ndarray) -> np.ndarray:
    """uint8 (H, W, 3) of a float (H, W, 3) linear RGB image, clamped to [0, 1]
    (in float64, in place on one working copy)."""
    a = np.array(rgb, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) RGB array, got shape {a.shape}")
    np.nan_to_num(a, copy=False, nan=0.0, posinf=1.0, neginf=0.0)
    np.clip(a, 0.0, 1.0, out=a)
    a *= 255.0
    np.rint(a, out=a)
    return a.astype(np.uint8)


def png_bytes(rgb: np.ndarray) -> bytes:
    """The PNG file of a float (H, W, 3) linear RGB image."""
    buf = io.BytesIO()
    Image.fromarray(to_8bit(rgb), "RGB").save(buf, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
    return buf.getvalue()


def to_png(rgb: np.ndarray, path) -> Path:
    """Write a float (H, W, 3) linear RGB image to ``path`` as PNG; returns the path."""
    path = Path(path)
    path.write_bytes(png_bytes(rgb))
    return path
