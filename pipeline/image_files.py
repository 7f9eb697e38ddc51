"""Opening users' image files: photos above PIL's decompression-bomb limit, 16-bit and integer
modes, damaged files.

A photo of 200 megapixels (phone cameras make them) is a real photo, not an attack, and the
pipeline downscales every photo to `ingest.max_side` anyway, so such photos are read, not refused:
a JPEG above PIL's limit (`PIL.Image.MAX_IMAGE_PIXELS`, 89 M pixels) is decoded at a reduced DCT
scale (1/2, 1/4 or 1/8, never below the size it is downscaled to), so it needs at most four times
the output's pixels, or 1/64 of its own; other formats are decoded whole up to MAX_DECODE_PIXELS and refused above it,
naming the file and its size.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from PIL import Image

MAX_DECODE_PIXELS = 1 << 29
"""Largest non-JPEG image decoded at full size: 537 M pixels, 1.6 GB as 8-bit RGB (the memory the
decode needs). JPEGs have no such limit: they decode at a reduced scale."""

SIXTEEN_BIT_MODES = ("I;16", "I;16L", "I;16B", "I;16N", "I")
"""PIL modes of one-channel 16-bit files (PNG, TIFF): values 0..65535 ("I" is how older PIL
versions open 16-bit PNGs)."""

JPEG_FORMATS = ("JPEG", "MPO")
"""PIL formats that can decode at a reduced scale."""


class ImageTooLarge(ValueError):
    """A non-JPEG image above MAX_DECODE_PIXELS; the message names its size and the fix."""


@contextlib.contextmanager
def open_image(path: Path) -> Iterator[Image.Image]:
    """`PIL.Image.open(path)` without PIL's decompression-bomb error; a non-JPEG image above
    MAX_DECODE_PIXELS raises ImageTooLarge (JPEGs decode at a reduced scale: `reduce_decode`)."""
    limit = Image.MAX_IMAGE_PIXELS
    Image.MAX_IMAGE_PIXELS = None  # this function checks the size itself, below
    try:
        img = Image.open(path)
    finally:
        Image.MAX_IMAGE_PIXELS = limit
    try:
        w, h = img.size
        if w * h > MAX_DECODE_PIXELS and img.format not in JPEG_FORMATS:
            raise ImageTooLarge(
                f"{w}x{h} pixels ({w * h / 1e6:.0f} megapixels) is above the "
                f"{MAX_DECODE_PIXELS / 1e6:.0f} megapixels decoded whole for non-JPEG files; "
                "downscale it or save it as JPEG"
            )
        yield img
    finally:
        img.close()


def reduce_decode(img: Image.Image, max_side: int) -> None:
    """Before `img.load()`: a JPEG above PIL's pixel limit decodes at the smallest DCT scale that
    keeps at least `max_side` pixels along its longest side (`Image.draft`, which changes
    `img.size`); any other image is left as it is."""
    w, h = img.size
    limit = Image.MAX_IMAGE_PIXELS
    if img.format in JPEG_FORMATS and limit is not None and w * h > limit:
        s = min(1.0, max_side / max(w, h))
        img.draft(img.mode, (max(1, math.ceil(w * s)), max(1, math.ceil(h * s))))


def to_8bit(img: Image.Image) -> Image.Image:
    """An 8-bit PIL image of `img`: 16-bit one-channel modes scaled by 255 / 65535 (PIL's own
    conversion clips them at 255, which turns a 16-bit photo white); 32-bit float ("F") taken as
    [0, 1]; every other mode unchanged (PIL already opens 16-bit RGB(A) PNGs as 8-bit RGB(A))."""
    if img.mode in SIXTEEN_BIT_MODES:
        a = np.asarray(img, dtype=np.float64)
        return Image.fromarray(np.clip(np.rint(a * (255.0 / 65535.0)), 0, 255).astype(np.uint8), "L")
    if img.mode == "F":
        a = np.asarray(img, dtype=np.float64)
        return Image.fromarray(np.clip(np.rint(a * 255.0), 0, 255).astype(np.uint8), "L")
    return img
