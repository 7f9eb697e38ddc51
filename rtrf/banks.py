"""The training data of a Trainer: the bank of pixel rays (with times for dynamic scenes) and the
bank of rays through the sparse points of structure from motion, with the depth loss on them."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .cameras import Cameras
from .rays import Rays


@dataclass
class RayBank:
    """All training rays: origins, dirs (N, 3) float32; rgb (N, 3) in [0, 1]; near, far (N,)
    float32, the ray's camera's bounds (world units); alpha (N,) in [0, 1] or None; times (N,)
    float32 in [-1, 1], the field time of the ray's image (dynamic scenes), or None.

    With alpha (masked images given as RGBA), rgb is premultiplied by alpha and every training
    batch composites it over a random colour per ray, which the model's render uses as its background:
    the field cannot fake a constant background with floaters, so empty space stays empty.
    """

    origins: torch.Tensor
    dirs: torch.Tensor
    rgb: torch.Tensor
    near: torch.Tensor
    far: torch.Tensor
    alpha: torch.Tensor | None = None
    times: torch.Tensor | None = None

    @staticmethod
    def from_images(cameras: Cameras, images: list[np.ndarray], times: np.ndarray | None = None) -> RayBank:
        """Rays of every pixel; images (H, W, 3) colour, or all (H, W, 4) premultiplied colour and
        alpha; times (N_images,) field times in [-1, 1] of the images, or None (static)."""
        o, d, c, counts = [], [], [], []
        for i, img in enumerate(images):
            oi, di = cameras.rays(i)
            o.append(oi)
            d.append(di)
            c.append(torch.from_numpy(np.ascontiguousarray(img, dtype=np.float32)).reshape(oi.shape[0], -1))
            counts.append(oi.shape[0])
        counts = torch.tensor(counts)
        near = torch.from_numpy(cameras.near.astype(np.float32)).repeat_interleave(counts)
        far = torch.from_numpy(cameras.far.astype(np.float32)).repeat_interleave(counts)
        pixels = torch.cat(c)
        alpha = pixels[:, 3].contiguous() if pixels.shape[1] == 4 else None
        if times is not None:
            times = np.asarray(times, np.float32).reshape(-1)
            if len(times) != len(images):
                raise ValueError(f"RayBank.from_images: {len(times)} times for {len(images)} images")
            times = torch.from_numpy(times).repeat_interleave(counts)
        return RayBank(torch.cat(o), torch.cat(d), pixels[:, :3].contiguous(), near, far, alpha, times)

    def batch(self, idx: torch.Tensor) -> Rays:
        """The rays at indices idx (B,) as a Rays batch, with their times when the bank has them."""
        return Rays(self.origins, self.dirs, self.near, self.far, self.times)[idx]

    def to(self, device) -> RayBank:
        return RayBank(
            *(t.to(device) for t in (self.origins, self.dirs, self.rgb, self.near, self.far)),
            *(None if t is None else t.to(device) for t in (self.alpha, self.times)),
        )


@dataclass
class DepthBank:
    """Rays through the sparse points of structure from motion: origins, dirs (M, 3) float32 (unit
    dirs), depth (M,) float32, the point's distance along its ray, and near, far (M,) float32, the
    ray's camera's bounds (world units). Each ray starts at a training camera that observed the point."""

    origins: torch.Tensor
    dirs: torch.Tensor
    depth: torch.Tensor
    near: torch.Tensor
    far: torch.Tensor

    @staticmethod
    def from_points(
        cameras: Cameras, points: np.ndarray, observations: np.ndarray, aabb: np.ndarray
    ) -> DepthBank | None:
        """cameras: the training cameras; points (P, 3) world units; observations (K, 2): (index into
        `cameras`, row of `points`). Points outside the box (2, 3) and behind their camera's near
        bound are left out; None when no observation remains."""
        if len(observations) == 0:
            return None
        cam, row = observations[:, 0], observations[:, 1]
        p = points[row]
        o = cameras.centers[cam]
        d = p - o
        depth = np.linalg.norm(d, axis=1)
        near, far = np.asarray(cameras.near, np.float64)[cam], np.asarray(cameras.far, np.float64)[cam]
        keep = np.all((p > aabb[0]) & (p < aabb[1]), axis=1) & (depth > np.maximum(near, 1e-6))
        if not keep.any():
            return None
        t = lambda x: torch.from_numpy(np.ascontiguousarray(x[keep], dtype=np.float32))
        return DepthBank(t(o), t(d / depth[:, None]), t(depth), t(near), t(np.maximum(far, depth * 1.01)))

    def batch(self, idx: torch.Tensor) -> Rays:
        """The rays at indices idx (B,) as a Rays batch."""
        return Rays(self.origins[idx], self.dirs[idx], self.near[idx], self.far[idx])

    def to(self, device) -> DepthBank:
        return DepthBank(*(x.to(device) for x in (self.origins, self.dirs, self.depth, self.near, self.far)))


DEPTH_EPS = 1e-5
"""Added to the weights inside the depth loss's log (DS-NeRF's value)."""


def depth_loss(
    weights: torch.Tensor, t: torch.Tensor, delta: torch.Tensor, depth: torch.Tensor, sigma: float
) -> torch.Tensor:
    """DS-NeRF's depth loss: the cross-entropy of each ray's termination weights against a Gaussian
    of std `sigma` (world units) about the distance `depth` (R,) of its sparse point.

    weights, t, delta: (R, S) from `ray_weights`. Returns the mean over rays of
    sum_i -log(w_i + eps) g(t_i) delta_i with g the normalised Gaussian: about -log of the weight
    the ray puts within sigma of its point, >= 0; it falls as the ray's opacity gathers at the
    point, so fog in front of the point and a surface behind it both cost.
    """
    g = torch.exp(-0.5 * ((t - depth[:, None]) / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi))
    return (-torch.log(weights + DEPTH_EPS) * g * delta).sum(-1).mean()
