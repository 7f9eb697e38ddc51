"""Image quality metrics, computed per image and then averaged over images.

Conventions: images are (H, W, 3) float arrays (numpy, or torch tensors on any device, which are
moved to the CPU) with values in 0..1. Every metric is computed on one image at a time; the score of
a set of views is the mean of the per-view scores (`mean_metrics`), never a metric of the pooled
error (pooling the squared error over a batch gives a different, lower PSNR).

LPIPS is deliberately absent: it needs AlexNet/VGG backbone weights that cannot be downloaded on
these machines, and a random backbone would give meaningless numbers.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import numpy as np

MSE_FLOOR = 1e-10
"""PSNR clamps the mean squared error at this value, so identical images give a finite 100 dB."""


def _as_image(x, name: str) -> np.ndarray:
    """(H, W, 3) float64 numpy array from a numpy array or torch tensor."""
    if hasattr(x, "detach"):  # torch tensor, any device
        x = x.detach().cpu().numpy()
    arr = np.asarray(x)
    if arr.ndim != 3 or arr.shape[-1] != 3:
        raise ValueError(f"{name} must be an (H, W, 3) image, got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise ValueError(f"{name} must be a float image with values in 0..1, got dtype {arr.dtype}")
    return arr.astype(np.float64, copy=False)


def _check_pair(pred, gt) -> tuple[np.ndarray, np.ndarray]:
    p, g = _as_image(pred, "pred"), _as_image(gt, "gt")
    if p.shape != g.shape:
        raise ValueError(f"pred and gt shapes differ: {p.shape} vs {g.shape}")
    return p, g


def psnr(pred, gt) -> float:
    """Peak signal-to-noise ratio of one image, in dB, for a peak value of 1.

    pred, gt: (H, W, 3) float images in 0..1. Returns -10 log10(max(MSE, 1e-10)): the MSE is
    clamped at `MSE_FLOOR` so identical images give 100 dB rather than infinity.
    """
    p, g = _check_pair(pred, gt)
    mse = float(np.mean((p - g) ** 2))
    return -10.0 * math.log10(max(mse, MSE_FLOOR))


def ssim(pred, gt) -> float:
    """Structural similarity of one image (mip-NeRF / TensoRF definition), in -1..1.

    pred, gt: (H, W, 3) float images in 0..1. Gaussian window sigma 1.5 (11 taps), k1 0.01,
    k2 0.03, population covariance, data range 1, per channel then averaged; this matches
    skimage's structural_similarity with the options below exactly.
    """
    from skimage.metrics import structural_similarity

    p, g = _check_pair(pred, gt)
    return float(
        structural_similarity(
            p, g, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=1.0, channel_axis=-1
        )
    )


def image_metrics(pred, gt) -> dict[str, float]:
    """{"psnr": dB, "ssim": -1..1} of one (H, W, 3) 0..1 image pair."""
    return {"psnr": psnr(pred, gt), "ssim": ssim(pred, gt)}


def mean_metrics(per_view: Iterable[Mapping[str, float]]) -> dict[str, float]:
    """Mean of each metric over views.

    per_view: one dict per view, e.g. [{"psnr": 30.1, "ssim": 0.93}, ...]. Each key is averaged
    over the views that have it (non-numeric values are ignored); "n_views" gives the number of
    views. An empty list gives {"n_views": 0}.
    """
    views = list(per_view)
    sums: dict[str, float] = {}
    counts: dict[str, int] = {}
    for view in views:
        for key, value in view.items():
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                continue
            sums[key] = sums.get(key, 0.0) + float(value)
            counts[key] = counts.get(key, 0) + 1
    out = {key: sums[key] / counts[key] for key in sums}
    out["n_views"] = len(views)
    return out
