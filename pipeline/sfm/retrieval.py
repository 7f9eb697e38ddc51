"""Which photo pairs to match: each photo's most similar photos, found by a coarse match of its
strongest features (image retrieval without COLMAP's vocabulary tree, which would have to be
downloaded).

Exhaustive matching costs n(n-1)/2 full SIFT matches: 1225 pairs and 48 s for the fox's 50 photos
on 2 cores, 20 minutes for 300. The coarse match compares RETRIEVAL_FEATURES descriptors per photo
instead of thousands (under a second for the fox), ranks every photo's partners by it, and the full
match runs only on each photo's `neighbours` best (BENCHMARKS.md, twenty-sixth session,
"Structure from motion: each photo matched with its 20 most similar").
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

RETRIEVAL_FEATURES = 256
"""Descriptors per photo the coarse match compares: those of its largest-scale SIFT keypoints,
the most repeatable across viewpoints. On the fox, partners ranked by 256 kept 86 % of the
exhaustive match's inliers at 20 neighbours, by 512 87 %, at a fifth of the time."""
RATIO = 0.8
"""Lowe's ratio test on the coarse match (COLMAP's `max_ratio` default)."""


def strongest_descriptors(keypoints: list[np.ndarray], descriptors: list[np.ndarray]) -> torch.Tensor:
    """(n, K, 128) float32 unit descriptors of each photo's K = RETRIEVAL_FEATURES largest-scale
    keypoints (ranked by |det| of COLMAP's affine shape, the scale squared; keypoint columns x, y,
    a11, a12, a21, a22); a photo with fewer keypoints has zero rows for the rest (they match nothing).

    keypoints[i]: (N_i, 6) float32; descriptors[i]: (N_i, 128) uint8, as COLMAP's database holds them.
    """
    out = torch.zeros(len(keypoints), RETRIEVAL_FEATURES, 128)
    for i, (kp, desc) in enumerate(zip(keypoints, descriptors)):
        if len(kp) == 0:
            continue
        area = np.abs(kp[:, 2] * kp[:, 5] - kp[:, 3] * kp[:, 4])
        top = np.argsort(-area, kind="stable")[:RETRIEVAL_FEATURES]
        d = torch.from_numpy(desc[top].astype(np.float32))
        out[i, : len(top)] = d / d.norm(dim=1, keepdim=True).clamp(min=1e-12)
    return out


@torch.no_grad()
def coarse_scores(desc: torch.Tensor) -> torch.Tensor:
    """(n, n) float32: for photos i, j, how many of i's descriptors have a mutual nearest neighbour
    among j's that passes the ratio test (RATIO on Euclidean distances of unit vectors); -1 on the
    diagonal. Not symmetric in general (ties and zero rows); `similar_pairs` takes the smaller of the
    two directions.

    desc: (n, K, 128) unit rows or zero rows (`strongest_descriptors`). Cost: n^2 K^2 128 multiply-adds.
    """
    n, k, _ = desc.shape
    valid = desc.abs().sum(-1) > 0  # (n, K)
    flat = desc.reshape(n * k, -1)
    scores = torch.zeros(n, n)
    rows = torch.arange(k)
    for i in range(n):
        sim = (desc[i] @ flat.T).view(k, n, k).permute(1, 0, 2)  # (n, K_i, K_j): cosine of i's against j's
        sim = sim.masked_fill(~valid[:, None, :], -2.0)  # a zero row is nobody's neighbour
        best = sim.topk(min(2, k), dim=2)
        d = (2 - 2 * best.values.clamp(max=1.0)).clamp(min=0).sqrt()  # |a - b| of unit vectors
        ratio_ok = d[..., 0] < RATIO * d[..., -1]
        back = sim.argmax(dim=1)  # (n, K_j): for each of j's descriptors, its nearest among i's
        mutual = back.gather(1, best.indices[..., 0]) == rows
        scores[i] = (mutual & ratio_ok & valid[i]).sum(1).float()
    scores.fill_diagonal_(-1.0)
    return scores


def similar_pairs(scores: torch.Tensor, neighbours: int) -> list[tuple[int, int]]:
    """The pairs (i, j), i < j, where j is among i's `neighbours` best partners or i among j's, by the
    symmetric score min(scores[i, j], scores[j, i]); ties go to the lower index. Each photo has at
    least min(neighbours, n - 1) partners; with neighbours >= n - 1 every pair is listed."""
    n = scores.shape[0]
    sym = torch.minimum(scores, scores.T).numpy()
    np.fill_diagonal(sym, -np.inf)
    order = np.argsort(-sym, axis=1, kind="stable")[:, : min(neighbours, n - 1)]
    chosen = np.zeros((n, n), bool)
    chosen[np.arange(n)[:, None], order] = True
    chosen |= chosen.T
    i, j = np.nonzero(np.triu(chosen, 1))
    return list(zip(i.tolist(), j.tolist()))


def write_retrieval_pairs(pycolmap, db_path: Path, neighbours: int, pairs_path: Path) -> int:
    """Write to `pairs_path` (COLMAP's image-pair list: two names per line) each photo of the database
    `db_path` with its `neighbours` most similar photos (`similar_pairs`); returns how many pairs."""
    db = pycolmap.Database.open(str(db_path))
    try:
        images = sorted(db.read_all_images(), key=lambda im: im.name)
        keypoints = [db.read_keypoints(im.image_id) for im in images]
        descriptors = [db.read_descriptors(im.image_id).data for im in images]
    finally:
        db.close()
    pairs = similar_pairs(coarse_scores(strongest_descriptors(keypoints, descriptors)), neighbours)
    pairs_path.write_text("".join(f"{images[i].name} {images[j].name}\n" for i, j in pairs))
    return len(pairs)
