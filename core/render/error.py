"""Image error against a reference render: the measure ``render_image``'s
``reference`` and ``adagrid render --reference`` report, and the reference
loader (a ``.npy`` or 8-bit PNG, read as core.render.image writes them).

- ``image_error(img, ref)``: RMSE, max abs error, PSNR and the fraction of
  pixels off by more than 1/255, in linear RGB clamped to [0, 1].
- ``load_reference(path)``: float64 (H, W, 3) linear RGB.

The benchmarks' error-against-run-time sweeps (core.bench.error) use the same
measure.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from core.errors import AdagridError


def _image(a, what: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] != 3:
        raise AdagridError(f"image_error: {what} must be an (H, W, 3) RGB image, got shape {a.shape}")
    return np.clip(np.nan_to_num(a, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)


def image_error(img, ref) -> dict:
    """Error of ``img`` against ``ref``, both (H, W, 3) linear RGB (any float
    dtype), clamped to [0, 1] first (NaN as 0) as the PNG writer does.

    Returns ``{"rmse", "max_abs", "psnr_db", "frac_over_1_255"}``: root mean
    square and largest absolute difference over all pixels and channels,
    ``10 log10(1 / mse)`` (peak 1; inf for identical images), and the
    fraction of pixels with some channel off by more than 1/255."""
    a, b = _image(img, "the image"), _image(ref, "the reference")
    if a.shape != b.shape:
        raise AdagridError(
            f"image_error: the image is {a.shape[1]}x{a.shape[0]} but the reference {b.shape[1]}x{b.shape[0]}; "
            "render the reference at the same size and view"
        )
    d = np.abs(a - b)
    mse = float(np.mean(d * d))
    return {
        "rmse": math.sqrt(mse),
        "max_abs": float(d.max()) if d.size else 0.0,
        "psnr_db": 10.0 * math.log10(1.0 / mse) if mse > 0 else math.inf,
        "frac_over_1_255": float(np.mean(d.max(axis=2) > 1.0 / 255.0)) if d.size else 0.0,
    }


def load_reference(path) -> np.ndarray:
    """A reference image: ``.npy`` float (H, W, 3) linear RGB, or an 8-bit
    PNG (values / 255, no gamma, as core.render.image writes them).  Returns
    float64 (H, W, 3)."""
    path = Path(path)
    if not path.exists():
        raise AdagridError(f"reference image {path} does not exist; give a .png or .npy render of the same view")
    if path.suffix.lower() == ".npy":
        a = np.load(path, allow_pickle=False)
    elif path.suffix.lower() == ".png":
        from PIL import Image

        with Image.open(path) as im:
            a = np.asarray(im.convert("RGB"), dtype=np.float64) / 255.0
    else:
        raise AdagridError(f"reference image {path}: give a .png or .npy file")
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] != 3:
        raise AdagridError(f"reference image {path} has shape {a.shape}; it must be an (H, W, 3) RGB image")
    return a
