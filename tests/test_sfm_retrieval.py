"""Which photo pairs structure from motion matches with matcher "retrieval" (pipeline.sfm.retrieval):
the coarse score on designed descriptors, the choice of partners, and a procedural orbit matched
through it against its ground truth."""

from __future__ import annotations

import numpy as np
import torch

from pipeline.sfm import PosesConfig, run_sfm
from pipeline.sfm.retrieval import RETRIEVAL_FEATURES, coarse_scores, similar_pairs, strongest_descriptors


def _sift_like(rng, n: int) -> np.ndarray:
    """(n, 128) uint8 descriptors with SIFT's range: non-negative, unrelated to each other."""
    return rng.integers(0, 256, (n, 128)).astype(np.uint8)


def _keypoints(n: int, scale: np.ndarray | None = None) -> np.ndarray:
    """(n, 6) COLMAP keypoints x, y, a11, a12, a21, a22 with isotropic shapes of the given scales."""
    s = np.ones(n) if scale is None else scale
    kp = np.zeros((n, 6), np.float32)
    kp[:, 2], kp[:, 5] = s, s
    return kp


def test_photos_sharing_features_are_each_others_partners():
    """Three groups of four photos; the photos of a group share 60 descriptors (each photo's copy
    perturbed by a little noise) and each photo adds 100 of its own. With 3 neighbours every photo is
    paired with exactly its three group mates: the mutual nearest neighbours of shared features pass
    the ratio test, unrelated random ones almost never do."""
    rng = np.random.default_rng(0)
    keypoints, descriptors, group = [], [], []
    for g in range(3):
        shared = _sift_like(rng, 60).astype(np.int16)
        for _ in range(4):
            mine = np.clip(shared + rng.integers(-8, 9, shared.shape), 0, 255).astype(np.uint8)
            d = np.concatenate([mine, _sift_like(rng, 100)])
            descriptors.append(d[rng.permutation(len(d))])
            keypoints.append(_keypoints(len(d)))
            group.append(g)
    scores = coarse_scores(strongest_descriptors(keypoints, descriptors))
    same = torch.tensor(group)[:, None] == torch.tensor(group)[None]
    off_diagonal = ~torch.eye(12, dtype=torch.bool)
    assert scores[same & off_diagonal].min() >= 50  # most of the 60 shared descriptors match
    assert scores[~same].max() <= 5  # chance agreements among unrelated descriptors
    pairs = similar_pairs(scores, 3)
    assert sorted(pairs) == sorted((i, j) for i in range(12) for j in range(i + 1, 12) if group[i] == group[j])


def test_partners_are_the_best_by_the_smaller_direction_and_cover_everyone():
    """similar_pairs takes min(s_ij, s_ji), gives every photo at least min(k, n - 1) partners, lists
    each pair once with i < j, and lists every pair when k >= n - 1."""
    s = torch.tensor(
        [
            [-1.0, 9.0, 1.0, 0.0],
            [2.0, -1.0, 8.0, 0.0],  # 0-1: min(9, 2) = 2
            [1.0, 8.0, -1.0, 7.0],
            [0.0, 0.0, 7.0, -1.0],
        ]
    )
    assert similar_pairs(s, 1) == [(0, 1), (1, 2), (2, 3)]  # 0's best is 1 (2 > 1 > 0); 3's is 2
    for k in (1, 2, 3):
        pairs = similar_pairs(s, k)
        assert all(i < j for i, j in pairs) and len(set(pairs)) == len(pairs)
        partners = np.bincount(np.array(pairs).ravel(), minlength=4)
        assert partners.min() >= min(k, 3)
    assert similar_pairs(s, 3) == [(i, j) for i in range(4) for j in range(i + 1, 4)]
    assert similar_pairs(s, 10) == similar_pairs(s, 3)


def test_strongest_descriptors_keep_the_largest_scales_and_pad_with_nothing():
    """The RETRIEVAL_FEATURES largest-scale keypoints' descriptors, unit length; a photo with fewer
    (or no) keypoints has zero rows for the rest, and a photo without features scores 0 with
    everybody."""
    rng = np.random.default_rng(1)
    n = RETRIEVAL_FEATURES + 50
    desc = _sift_like(rng, n)
    scale = rng.permutation(n).astype(np.float32) + 1.0
    scale[:10] += n  # the ten photo 1 shares are among photo 0's largest
    out = strongest_descriptors(
        [_keypoints(n, scale), _keypoints(10), np.zeros((0, 6), np.float32)],
        [desc, desc[:10], np.zeros((0, 128), np.uint8)],
    )
    assert out.shape == (3, RETRIEVAL_FEATURES, 128)
    largest = np.argsort(-scale)[:RETRIEVAL_FEATURES]
    expect = torch.from_numpy(desc[largest].astype(np.float32))
    # float32 normalisation of 128 integers: a few ulp per entry
    assert torch.allclose(out[0], expect / expect.norm(dim=1, keepdim=True), atol=1e-6)
    assert torch.allclose(out[0].norm(dim=1), torch.ones(RETRIEVAL_FEATURES), atol=1e-6)
    assert out[1, 10:].abs().max() == 0 and out[2].abs().max() == 0
    scores = coarse_scores(out)
    assert scores[2, :2].eq(0).all() and scores[:2, 2].eq(0).all()
    assert scores[0, 1] == 10 and scores[1, 0] == 10  # the ten descriptors photo 1 shares with photo 0


def test_orbit_matched_through_retrieval_registers_every_photo_accurately(tmp_path):
    """20 procedural photos (320x240) matched with 4 neighbours each, a fraction of the 190 pairs:
    all 20 register, within 0.5 degrees (median) and 1 % of the camera extent of the truth, as the
    exhaustive match does on the same orbit (test_cli_poses)."""
    from examples.procedural import make_capture
    from pipeline.pose_eval import compare_poses
    from rtrf.cameras import load_cameras_json

    cap = make_capture(tmp_path / "capture", n_views=20, width=320, height=240)
    names = sorted(p.name for p in (cap / "images").iterdir())
    lines: list[str] = []
    options = PosesConfig(matcher="retrieval", retrieval_neighbours=4)
    result = run_sfm(cap / "images", names, tmp_path / "w", tmp_path / "u", options, log=lines.append)
    tried = next(line for line in lines if "default retrieval matching" in line)
    listed = int(tried.split("matching of ")[1].split(" of ")[0])
    assert 20 * 4 / 2 <= listed < 190, tried  # at least 4 partners each, far from every pair
    true_names, true_cams, _ = load_cameras_json(cap / "ground_truth" / "cameras.json")
    err = compare_poses(result.names, result.cameras, true_names, true_cams)
    assert err.n_shared == 20 and err.rotation_median_deg < 0.5 and err.position_median_frac < 0.01, err
