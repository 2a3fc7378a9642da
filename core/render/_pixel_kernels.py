"""Kernels (numba) of core.render.image, apart from it so that editing the
Python of images does not invalidate numba's caches (core._jit)."""

from __future__ import annotations

import numpy as np
from numba import njit

from core._jit import JIT


@njit(**JIT)
def quantize(src, out):
    """``out`` uint8 (n,) = ``src`` float (n,) clamped to [0, 1] (NaN and -inf
    to 0, +inf to 1), times 255, rounded half to even: the arithmetic of
    numpy's clip, multiply and rint in float64.  Serial, and it holds no
    interpreter lock, so tile threads convert their pixels side by side."""
    for k in range(src.shape[0]):
        v = np.float64(src[k])
        if not v >= 0.0:
            v = 0.0
        elif v > 1.0:
            v = 1.0
        out[k] = np.uint8(np.rint(v * 255.0))
