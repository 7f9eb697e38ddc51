"""Writing a rendered capture to disk, shared by the static (examples/procedural.py) and the
animated (examples/dynamic.py) captures: 8-bit and RGBA images, the NeRF-synthetic
transforms_*.json, the ground-truth cameras.json and the command line common to both."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
from PIL import Image

from rtrf.cameras import Cameras, save_cameras_json


def to_uint8(x: np.ndarray) -> np.ndarray:
    """Float image in [0, 1] -> uint8: round(clip(x) * 255)."""
    return np.round(np.clip(x, 0.0, 1.0) * 255.0).astype(np.uint8)


def save_rgba(path: Path, fg: np.ndarray, alpha: np.ndarray) -> None:
    """fg (H, W, 3) colour and alpha (H, W) coverage, both in [0, 1], as an 8-bit RGBA PNG."""
    rgba = np.concatenate([fg, alpha[..., None]], axis=-1)
    Image.fromarray(to_uint8(rgba), mode="RGBA").save(path)


def write_transforms(path: Path, cameras: Cameras, frames: list[dict]) -> None:
    """A NeRF-synthetic transforms_*.json: camera_angle_x (radians, the horizontal field of view),
    fl_x, fl_y, cx, cy in pixels and w, h of the first camera (every camera shares them), then
    `frames` (file_path, transform_matrix with OpenGL axes, and any extra keys)."""
    w, h = int(cameras.width[0]), int(cameras.height[0])
    meta = {
        "camera_angle_x": 2.0 * math.atan(w / (2.0 * cameras.fx[0])),
        "fl_x": float(cameras.fx[0]),
        "fl_y": float(cameras.fy[0]),
        "cx": float(cameras.cx[0]),
        "cy": float(cameras.cy[0]),
        "w": w,
        "h": h,
        "frames": frames,
    }
    path.write_text(json.dumps(meta, indent=1))


def write_ground_truth_cameras(
    out_dir: Path, names: list[str], cameras: Cameras, files: list[str], scene: str, look_at, seed: int, **extra
) -> Path:
    """out_dir/ground_truth/cameras.json (rtrf.cameras format: the exact cameras, each frame's image
    file) with the scene's name, its up direction (+z), the point the cameras look at, the seed
    and the `extra` keys at the top level; returns the ground_truth folder."""
    gt = out_dir / "ground_truth"
    gt.mkdir(exist_ok=True)
    keys = {"scene": scene, "up": [0.0, 0.0, 1.0], "look_at": list(look_at), "seed": seed, **extra}
    save_cameras_json(gt / "cameras.json", names, cameras, files, extra=keys)
    return gt


def capture_parser(prog: str, doc: str, width: int, height: int, seed_help: str) -> argparse.ArgumentParser:
    """The command line both captures share: the output folder, the image size and the seed."""
    ap = argparse.ArgumentParser(prog=prog, description=doc.splitlines()[0])
    ap.add_argument("out", type=Path, help="output folder")
    ap.add_argument("--width", type=int, default=width)
    ap.add_argument("--height", type=int, default=height)
    ap.add_argument("--seed", type=int, default=0, help=seed_help)
    return ap
