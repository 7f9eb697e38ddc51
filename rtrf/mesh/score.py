"""Measures of a mesh: surface precision / recall / F-score, and colour agreement with photos."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING

import numpy as np
import trimesh

from ..cameras import Cameras
from .color import _photo_weights, _unit_rows, bilinear
from .views import render_depth

if TYPE_CHECKING:
    from ..model import SceneModel

HELDOUT_CHECK_VIEWS = 10
"""`heldout_check` compares the mesh's colours with at most this many held-out photos, evenly spaced
among them."""


def fscore(
    pred: trimesh.Trimesh, gt: trimesh.Trimesh, threshold: float, n_samples: int = 100000, seed: int = 0
) -> dict[str, float]:
    """Surface precision, recall and F-score at a distance threshold.

    n_samples points are sampled uniformly (by area) on each surface; precision is the fraction of
    pred points within `threshold` (world units) of the nearest gt point, recall the fraction of
    gt points within `threshold` of the nearest pred point, fscore = 2PR / (P + R) (0 when both
    are 0). Both surfaces are sampled with the same `seed`, so a mesh against itself scores 1.
    Returns {"precision", "recall", "fscore", "threshold", "n_samples"}.
    """
    if len(pred.faces) == 0 or len(gt.faces) == 0:
        raise ValueError("fscore needs two meshes with faces")
    p, _ = trimesh.sample.sample_surface(pred, int(n_samples), seed=seed)
    g, _ = trimesh.sample.sample_surface(gt, int(n_samples), seed=seed)
    return dict(point_fscore(p, g, threshold), threshold=float(threshold), n_samples=int(n_samples))


def point_fscore(
    pred: np.ndarray, truth: np.ndarray, threshold: float, truth_tree=None, checked: np.ndarray | None = None
) -> dict[str, float]:
    """Precision (pred points within `threshold` of a truth point), recall (truth points within
    `threshold` of a pred point) and their harmonic mean, of two (N, 3) point sets in world units.
    truth_tree: a cKDTree of `truth` to reuse. checked: (N,) bool, the pred points precision is
    taken over (None: all; none checked: precision 1). Returns {"precision", "recall", "fscore"}."""
    from scipy.spatial import cKDTree

    tree = cKDTree(truth) if truth_tree is None else truth_tree
    judged = pred if checked is None else pred[checked]
    precision = float(np.mean(tree.query(judged)[0] <= threshold)) if len(judged) else 1.0
    recall = float(np.mean(cKDTree(pred).query(truth)[0] <= threshold))
    f = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
    return {"precision": precision, "recall": recall, "fscore": float(f)}


def photo_agreement(
    points: np.ndarray,
    normals: np.ndarray,
    colors: np.ndarray,
    cameras,
    images: Iterable[np.ndarray],
    visible: Callable[[int, np.ndarray], np.ndarray],
) -> dict:
    """How well the colours of surface points match photos that did not make them (a check against
    held-out views, which needs no ground truth).

    points, normals: (M, 3); colors: (M, 3) in 0..1; cameras, images, visible: as in `photo_colors`.
    Over every (point, photo) pair where the photo sees the point from its front, inside the image
    and unblocked (`_photo_weights` > 0): the mean absolute difference between the point's colour
    and the photo's (bilinear) over rgb, each pair weighted by the pixel's alpha (a transparent
    pixel shows nothing to compare with).
    Returns {"mean_abs_error": 0..1, None without a pair; "pairs": pairs of nonzero weight;
    "photos": K}.
    """
    p, n = np.asarray(points, np.float64).reshape(-1, 3), _unit_rows(normals)
    c = np.asarray(colors, np.float64).reshape(-1, 3)
    total, weight, pairs = 0.0, 0.0, 0
    for k, image in enumerate(images):
        ok = _photo_weights(p, n, cameras, k, visible) > 0
        if not ok.any():
            continue
        u, v, _ = cameras.project(k, p[ok])
        rgba = bilinear(image, u, v)
        a = rgba[:, 3]
        total += float(np.abs(rgba[:, :3] - a[:, None] * c[ok]).mean(1).sum())  # premultiplied: alpha |photo - c|
        weight += float(a.sum())
        pairs += int((a > 0).sum())
    return {"mean_abs_error": total / weight if weight > 0 else None, "pairs": pairs, "photos": len(cameras)}


def heldout_check(
    mesh: trimesh.Trimesh,
    model: SceneModel,
    cams: Cameras,
    heldout: list[int],
    read: Callable[[int, tuple[int, int]], np.ndarray],
    tolerance: float,
) -> dict:
    """`photo_agreement` of the mesh's vertex colours (model frame) with up to `HELDOUT_CHECK_VIEWS`
    of the held-out views `heldout` (indices into `cams`), evenly spaced: photos that neither shaped
    nor coloured the mesh, so a measure of it that needs no ground truth (a surface in the wrong
    place shows another part of the texture in a new view). read(i, (W, H)) -> photo i as
    `photo_colors` takes it; visibility from their rendered depth (`render_depth`) with `tolerance`
    (world units). Returns its dict plus "views": the camera indices compared with."""
    pick = [heldout[j] for j in np.unique(np.linspace(0, len(heldout) - 1, HELDOUT_CHECK_VIEWS).round().astype(int))]
    views = render_depth(model, cams, pick)
    full = cams.subset(pick)
    images = (read(i, (int(full.width[k]), int(full.height[k]))) for k, i in enumerate(pick))
    colors = np.asarray(mesh.visual.vertex_colors)[:, :3] / 255.0
    check = photo_agreement(
        np.asarray(mesh.vertices),
        np.asarray(mesh.vertex_normals),
        colors,
        full,
        images,
        lambda k, p: views.sees(k, p, tolerance),
    )
    return dict(check, views=pick)
