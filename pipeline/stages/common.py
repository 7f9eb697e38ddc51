"""Helpers the field stages share: device choice, images at training resolution, the trained model."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from rtrf.background import BACKGROUND_COLORS
from rtrf.cameras import Cameras, views_at
from rtrf.model import SceneModel, load_model

from ..handoffs import Scene


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        from ..errors import PipelineError

        raise PipelineError("train.device is 'cuda' but no CUDA device is available", "use --set train.device=auto")
    return torch.device(name)


def set_threads(n: int) -> None:
    if n > 0:
        torch.set_num_threads(n)


def read_rgba(path: Path, size: tuple[int, int]) -> np.ndarray:
    """Image as (H, W, 4) float32 in [0, 1] at size (W, H): colour premultiplied by alpha, and alpha
    (1 where the file has none). Premultiplied before resizing, so edges do not pick up the colour
    of transparent pixels."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise OSError(f"cannot read {path}")
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, -1)
    scale = 255.0 if img.dtype == np.uint8 else 65535.0
    img = img.astype(np.float32) / scale
    alpha = img[..., 3:4] if img.shape[-1] == 4 else np.ones_like(img[..., :1])
    rgba = np.concatenate([img[..., 2::-1] * alpha, alpha], -1)
    if (rgba.shape[1], rgba.shape[0]) != tuple(size):
        rgba = cv2.resize(rgba, tuple(size), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(rgba, dtype=np.float32)


def read_image(path: Path, size: tuple[int, int], background: str) -> np.ndarray:
    """Image as (H, W, 3) float32 in [0, 1] at size (W, H); alpha composited over the background colour."""
    rgba = read_rgba(path, size)
    bg = np.array(BACKGROUND_COLORS.get(background, (1.0, 1.0, 1.0)), np.float32)
    return np.ascontiguousarray(rgba[..., :3] + bg * (1 - rgba[..., 3:]), dtype=np.float32)


def load_views(
    scene: Scene, cams: Cameras, image_entry: Path, index: list[int], max_side: int, background: str | None
) -> tuple[Cameras, list[np.ndarray]]:
    """Cameras and images of `index` at longest side `max_side`: (H, W, 3) composited over
    `background`, or (H, W, 4) premultiplied colour and alpha with background None."""
    sub = views_at(cams, index, max_side)
    sizes = [(int(sub.width[k]), int(sub.height[k])) for k in range(len(index))]
    images = [
        read_rgba(image_entry / scene.files[i], size)
        if background is None
        else read_image(image_entry / scene.files[i], size, background)
        for i, size in zip(index, sizes)
    ]
    return sub, images


def load_trained(train_entry: Path, device: torch.device) -> tuple[SceneModel, dict]:
    model, extra = load_model(train_entry / "model.pt", device)
    model.eval()
    return model, extra
