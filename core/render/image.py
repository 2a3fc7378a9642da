"""Images out: linear RGB float arrays to 8-bit PNG.

Values are clamped to [0, 1] and scaled to 0..255 with rounding, with no gamma
curve: the SPD shading model (Lambert plus Phong, light intensities summing
to about 1) was designed for direct display, and its reference pictures are
shown that way.  An sRGB curve would wash out the ambient-lit regions.
"""

from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path

import numpy as np
from PIL import Image


#: zlib level of the PNGs written: 1 encodes a 512 x 512 render 2-3x faster
#: than Pillow's default 6 (12 against 26 ms on the teapot) for files 10-30 %
#: larger; the encode is the one serial step of a parallel render's stitch
#: (which PngWriter lets overlap the tracing).
PNG_COMPRESS_LEVEL = 1


def to_8bit(rgb: np.ndarray) -> np.ndarray:
    """uint8 (H, W, 3) of a float (H, W, 3) linear RGB image, clamped to [0, 1]
    in float64 (core.render._pixel_kernels.quantize, which releases the
    interpreter lock); a uint8 image is already that and comes back as it
    is.  Elementwise, so tiles may be converted one by one (the embedded
    executor does)."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) RGB array, got shape {rgb.shape}")
    if rgb.dtype == np.uint8:
        return np.ascontiguousarray(rgb)
    from core.render._pixel_kernels import quantize

    if rgb.dtype not in (np.float32, np.float64):
        rgb = rgb.astype(np.float64)
    src = np.ascontiguousarray(rgb).reshape(-1)
    out = np.empty(rgb.shape, np.uint8)
    quantize(src, out.reshape(-1))
    return out


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
IDAT_BYTES = 1 << 20  #: most bytes of compressed pixels per IDAT chunk


def _png_chunk(tag: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)


class PngWriter:
    """An 8-bit RGB PNG of ``width`` x ``height`` pixels, encoded band by
    band from the top: ``add(rows)`` filters a band of rows (PNG's Sub
    filter, each row alone) and compresses it at once, so a render's encode
    can overlap its tracing (zlib releases the interpreter lock); ``data()``
    finishes the file.  zlib's stream does not depend on how its input is
    cut, so any banding of the same image gives the same bytes as
    ``png_bytes``."""

    def __init__(self, width: int, height: int):
        self.width, self.height = int(width), int(height)
        if self.width < 1 or self.height < 1:
            raise ValueError(f"a PNG needs at least 1 x 1 pixels, got {self.width} x {self.height}")
        self._z = zlib.compressobj(PNG_COMPRESS_LEVEL)
        self._parts: list[bytes] = []
        self.rows = 0  #: rows added so far

    def add(self, rows: np.ndarray) -> None:
        """Append the next band: float (h, width, 3) linear RGB or its uint8 ``to_8bit``."""
        band = to_8bit(rows)
        h, w = band.shape[:2]
        if w != self.width or self.rows + h > self.height:
            raise ValueError(f"a band of {w} x {h} pixels does not fit rows {self.rows}.. of a "
                             f"{self.width} x {self.height} PNG")
        flat = band.reshape(h, 3 * w)
        out = np.empty((h, 3 * w + 1), np.uint8)
        out[:, 0] = 1  # Sub: each byte minus the same channel of the pixel to its left
        out[:, 1:4] = flat[:, :3]
        np.subtract(flat[:, 3:], flat[:, :-3], out=out[:, 4:])  # uint8: modulo 256, as PNG wants
        self._parts.append(self._z.compress(out))
        self.rows += h

    def data(self) -> bytes:
        """The PNG file; every row must have been added."""
        if self.rows != self.height:
            raise ValueError(f"the PNG has {self.rows} of its {self.height} rows")
        idat = b"".join(self._parts) + self._z.flush()
        head = _png_chunk(b"IHDR", struct.pack(">IIBBBBB", self.width, self.height, 8, 2, 0, 0, 0))
        body = b"".join(_png_chunk(b"IDAT", idat[i:i + IDAT_BYTES]) for i in range(0, len(idat), IDAT_BYTES))
        return PNG_SIGNATURE + head + body + _png_chunk(b"IEND", b"")


def png_bytes(rgb: np.ndarray) -> bytes:
    """The PNG file of a float (H, W, 3) linear RGB image, or of its uint8
    ``to_8bit`` (``PngWriter`` with the whole image as one band)."""
    image = to_8bit(rgb)
    writer = PngWriter(image.shape[1], image.shape[0])
    writer.add(image)
    return writer.data()


def to_png(rgb: np.ndarray, path) -> Path:
    """Write a float (H, W, 3) linear RGB image to ``path`` as PNG; returns the path."""
    path = Path(path)
    path.write_bytes(png_bytes(rgb))
    return path


#: Animation formats by file suffix: an animated PNG (lossless, every frame's
#: pixels exactly the single render's) or a GIF (256 colours a frame).
ANIMATION_FORMATS = {".png": "PNG", ".apng": "PNG", ".gif": "GIF"}


def animation_bytes(frames, fmt: str = "png", fps: float = 12.0) -> bytes:
    """One looping animation of ``frames`` (uint8 (H, W, 3) arrays, e.g.
    ``to_8bit`` of renders, all one size): ``fmt`` "png" (APNG) or "gif"."""
    kind = ANIMATION_FORMATS.get("." + fmt.lower().lstrip("."))
    if kind is None:
        raise ValueError(f"animation format {fmt!r}: choose png or gif")
    if not frames:
        raise ValueError("an animation needs at least one frame")
    if not (fps > 0):
        raise ValueError(f"fps {fps}: give a positive frame rate")
    images = [Image.fromarray(np.ascontiguousarray(f, dtype=np.uint8), "RGB") for f in frames]
    if len({im.size for im in images}) != 1:
        raise ValueError("the frames of an animation must all have one size")
    buf = io.BytesIO()
    extra = {"compress_level": PNG_COMPRESS_LEVEL} if kind == "PNG" else {}
    images[0].save(buf, format=kind, save_all=True, append_images=images[1:], duration=round(1000.0 / fps),
                   loop=0, **extra)
    return buf.getvalue()
