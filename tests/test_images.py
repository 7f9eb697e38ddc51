"""Reading training and evaluation images: premultiplied alpha, compositing and resizing."""

from __future__ import annotations

import cv2
import numpy as np

from pipeline.stages.common import read_image, read_rgba


def _write(path, bgra):
    assert cv2.imwrite(str(path), bgra)
    return path


def test_rgb_file_reads_with_alpha_one_and_composites_to_itself(tmp_path):
    """An image without alpha: read_rgba gives its colour (RGB order) and alpha 1; read_image over any
    background is that colour."""
    bgr = np.zeros((4, 6, 3), np.uint8)
    bgr[..., 0] = 255  # blue in OpenCV's BGR
    p = _write(tmp_path / "blue.png", bgr)
    rgba = read_rgba(p, (6, 4))
    assert rgba.shape == (4, 6, 4) and np.all(rgba[..., 3] == 1)
    # 8-bit images read as k / 255 in float32: the defaults (rtol 1e-5, atol 1e-8) hold for exact
    # values and the compositing of two such values (a few ulp), here and below
    assert np.allclose(rgba[..., :3], [0, 0, 1])
    assert np.allclose(read_image(p, (6, 4), "black"), [0, 0, 1])


def test_transparent_colour_does_not_leak_into_a_resized_edge(tmp_path):
    """Left half opaque white, right half fully transparent but red underneath (as masked renders
    often are): downscaled 2x, the colour is premultiplied before resizing, so the composite over
    black is grey-white at the edge, never red; over white the transparent half is white."""
    bgra = np.zeros((8, 8, 4), np.uint8)
    bgra[:, :4] = (255, 255, 255, 255)
    bgra[:, 4:] = (0, 0, 255, 0)  # red, alpha 0
    p = _write(tmp_path / "edge.png", bgra)
    rgba = read_rgba(p, (4, 4))
    assert np.allclose(rgba[..., :3], rgba[..., 3:] * np.ones(3))  # premultiplied white: colour == alpha
    over_black = read_image(p, (4, 4), "black")
    assert np.allclose(over_black[..., 0], over_black[..., 1]) and np.allclose(over_black[..., 1], over_black[..., 2])
    assert np.allclose(read_image(p, (8, 8), "white")[:, 4:], 1.0)
