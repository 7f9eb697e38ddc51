"""Pinhole cameras, the one camera type every dataset format is converted to.

Convention (fixed here and converted only at the format boundary):
camera-to-world 4x4 matrices with OpenCV camera axes (x right, y down, z forward),
intrinsics in pixels, pixel centres at integer + 0.5.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])
"""Right-multiply an OpenGL/NeRF camera-to-world matrix by this to get OpenCV axes (and back)."""


@dataclass
class Cameras:
    """A set of N pinhole cameras.

    c2w: (N, 4, 4) float64 camera-to-world, OpenCV axes, world units.
    fx, fy, cx, cy: (N,) float64, pixels.
    width, height: (N,) int64, pixels.
    near, far: (N,) float64, world units along each ray: the part of the scene a camera sees
        (0 and inf when unknown). Renderers start rays at `near` and stop them at `far`.
    """

    c2w: np.ndarray
    fx: np.ndarray
    fy: np.ndarray
    cx: np.ndarray
    cy: np.ndarray
    width: np.ndarray
    height: np.ndarray
    near: np.ndarray | float = 0.0
    far: np.ndarray | float = np.inf

    def __post_init__(self) -> None:
        self.c2w = np.asarray(self.c2w, dtype=np.float64).reshape(-1, 4, 4)
        n = len(self.c2w)
        for name in ("fx", "fy", "cx", "cy", "near", "far"):
            setattr(self, name, np.broadcast_to(np.asarray(getattr(self, name), np.float64), (n,)).copy())
        for name in ("width", "height"):
            setattr(self, name, np.broadcast_to(np.asarray(getattr(self, name), np.int64), (n,)).copy())

    def __len__(self) -> int:
        return len(self.c2w)

    @property
    def centers(self) -> np.ndarray:
        """(N, 3) camera centres in world units."""
        return self.c2w[:, :3, 3]

    @property
    def forward(self) -> np.ndarray:
        """(N, 3) unit viewing directions (camera +z) in world axes."""
        return self.c2w[:, :3, 2]

    def subset(self, index) -> Cameras:
        index = np.asarray(index)
        return Cameras(
            self.c2w[index],
            self.fx[index],
            self.fy[index],
            self.cx[index],
            self.cy[index],
            self.width[index],
            self.height[index],
            self.near[index],
            self.far[index],
        )

    def resized(self, scale: float | np.ndarray) -> Cameras:
        """Cameras for images resized by `scale`, one value or (N,) per camera
        (new size = round(old size * scale))."""
        w = np.maximum(1, np.round(self.width * scale)).astype(np.int64)
        h = np.maximum(1, np.round(self.height * scale)).astype(np.int64)
        sx, sy = w / self.width, h / self.height
        return Cameras(self.c2w, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, w, h, self.near, self.far)

    def strided(self, stride: int) -> Cameras:
        """Cameras whose pixels are every `stride`-th pixel of each row and column of these: pixel
        (u, v) is pixel (stride u, stride v) here, its ray unchanged, so an image's [::stride,
        ::stride] is what they see. Size ceil(W / stride) x ceil(H / stride), focal lengths / stride,
        principal point (c - 1/2) / stride + 1/2 (pixel centres at +1/2)."""
        if stride < 1:
            raise ValueError(f"a pixel stride must be at least 1, got {stride}")
        w, h = -(-self.width // stride), -(-self.height // stride)
        cx, cy = (self.cx - 0.5) / stride + 0.5, (self.cy - 0.5) / stride + 0.5
        return Cameras(self.c2w, self.fx / stride, self.fy / stride, cx, cy, w, h, self.near, self.far)

    def transformed(self, world_from_old: np.ndarray) -> Cameras:
        """Apply a similarity transform (4x4, rotation times uniform scale plus translation).

        Camera axes stay orthonormal: the scale acts on positions (and near/far) only.
        """
        t = np.asarray(world_from_old, np.float64)
        scale = np.cbrt(np.linalg.det(t[:3, :3]))
        rot = t[:3, :3] / scale
        c2w = self.c2w.copy()
        c2w[:, :3, :3] = rot @ self.c2w[:, :3, :3]
        c2w[:, :3, 3] = self.centers @ t[:3, :3].T + t[:3, 3]
        return Cameras(
            c2w, self.fx, self.fy, self.cx, self.cy, self.width, self.height, self.near * scale, self.far * scale
        )

    def with_bounds(self, near: np.ndarray | float, far: np.ndarray | float) -> Cameras:
        """The same cameras with new near/far ((N,) or one value, world units)."""
        return Cameras(self.c2w, self.fx, self.fy, self.cx, self.cy, self.width, self.height, near, far)

    def rays(self, i: int, device: torch.device | str = "cpu") -> tuple[torch.Tensor, torch.Tensor]:
        """Rays through every pixel centre of camera i, row-major.

        Returns origins (H*W, 3) and unit directions (H*W, 3), float32 on `device`.
        """
        w, h = int(self.width[i]), int(self.height[i])
        v, u = torch.meshgrid(
            torch.arange(h, dtype=torch.float64) + 0.5, torch.arange(w, dtype=torch.float64) + 0.5, indexing="ij"
        )
        return self.rays_at(i, u.reshape(-1), v.reshape(-1), device)

    def rays_at(
        self, i: int, u: torch.Tensor, v: torch.Tensor, device: torch.device | str = "cpu"
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Rays through pixel coordinates (u, v) (each (M,), pixels) of camera i."""
        dirs_cam = torch.stack(
            [(u - self.cx[i]) / self.fx[i], (v - self.cy[i]) / self.fy[i], torch.ones_like(u, dtype=torch.float64)], -1
        )
        rot = torch.from_numpy(self.c2w[i, :3, :3])
        dirs = dirs_cam.to(torch.float64) @ rot.T
        dirs = dirs / dirs.norm(dim=-1, keepdim=True)
        origins = torch.from_numpy(self.c2w[i, :3, 3]).expand_as(dirs)
        return origins.to(device, torch.float32), dirs.to(device, torch.float32)

    def project(self, i: int, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World points (N, 3) in camera i: pixel coordinates u, v (N,) each (pixel k spans [k, k + 1),
        its centre at k + 0.5, where `rays` casts it) and depth z (N,) along the camera's viewing
        axis (world units; u and v mean nothing where z <= 0, behind the camera)."""
        cam = (np.asarray(points, np.float64) - self.centers[i]) @ self.c2w[i, :3, :3]
        z = cam[:, 2]
        safe = np.maximum(z, 1e-12)
        return self.fx[i] * cam[:, 0] / safe + self.cx[i], self.fy[i] * cam[:, 1] / safe + self.cy[i], z

    # -- serialisation -------------------------------------------------------------------
    def to_dicts(self) -> list[dict]:
        return [
            {
                "width": int(self.width[i]),
                "height": int(self.height[i]),
                "fx": float(self.fx[i]),
                "fy": float(self.fy[i]),
                "cx": float(self.cx[i]),
                "cy": float(self.cy[i]),
                "c2w": self.c2w[i].tolist(),
            }
            | ({"near": float(self.near[i])} if self.near[i] > 0 else {})
            | ({"far": float(self.far[i])} if np.isfinite(self.far[i]) else {})
            for i in range(len(self))
        ]

    @staticmethod
    def from_dicts(items: list[dict]) -> Cameras:
        def col(key):
            return np.array([it[key] for it in items])

        return Cameras(
            np.array([it["c2w"] for it in items], np.float64).reshape(-1, 4, 4),
            col("fx"),
            col("fy"),
            col("cx"),
            col("cy"),
            col("width"),
            col("height"),
            np.array([it.get("near", 0.0) for it in items]),
            np.array([it.get("far", np.inf) for it in items]),
        )


def pixel_count(cams: Cameras) -> int:
    """The pixels of all of `cams`' images: the rays that rendering them all casts."""
    return int(np.sum(cams.width.astype(np.int64) * cams.height))


def views_at(cams: Cameras, index: list[int], max_side: int) -> Cameras:
    """Cameras `index` resized so that each image's longest side is at most `max_side` pixels."""
    sub = cams.subset(index)
    return sub.resized(np.minimum(1.0, max_side / np.maximum(sub.width, sub.height)))


def save_cameras_json(
    path: Path, names: list[str], cameras: Cameras, files: list[str] | None = None, extra: dict | None = None
) -> None:
    """Write the project's camera file: {"frames": [{"name", "file", width, height, fx, fy, cx, cy, c2w}]}."""
    frames = []
    for k, (name, cam) in enumerate(zip(names, cameras.to_dicts())):
        frame = {"name": name}
        if files is not None:
            frame["file"] = files[k]
        frame.update(cam)
        frames.append(frame)
    data = {"convention": "c2w 4x4, OpenCV camera axes (x right, y down, z forward)", "frames": frames}
    data.update(extra or {})
    Path(path).write_text(json.dumps(data, indent=1))


def load_cameras_json(path: Path) -> tuple[list[str], Cameras, dict]:
    """Read a file written by `save_cameras_json`: (names, cameras, the whole JSON object)."""
    data = json.loads(Path(path).read_text())
    frames = data["frames"]
    return [f["name"] for f in frames], Cameras.from_dicts(frames), data
