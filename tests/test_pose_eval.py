"""Tests for pipeline.pose_eval: Umeyama alignment, pose comparison, reference loading."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.pose_eval import compare_poses, load_reference, umeyama
from rtrf.cameras import OPENGL_TO_OPENCV, Cameras

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def _orbit(n: int = 8, seed: int = 0) -> Cameras:
    """n cameras on a noisy circle, each looking at the origin (OpenCV axes)."""
    rng = np.random.default_rng(seed)
    c2w = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        a = 2 * np.pi * i / n
        centre = np.array([3 * np.cos(a), 3 * np.sin(a), 0.5]) + 0.1 * rng.normal(size=3)
        z = -centre / np.linalg.norm(centre)
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        c2w[i, :3, :3] = np.stack([x, y, z], 1)
        c2w[i, :3, 3] = centre
    return Cameras(c2w, 500.0, 500.0, 320.0, 240.0, 640, 480)


F64_FIT = 1e-9
"""Float64 fits on these orbits (Umeyama's SVD of a 3x3 covariance with well-separated singular
values, a few hundred operations): eps 2.2e-16 times ~1e3 -> ~1e-13 relative, so 1e-9 holds with a
margin of 1e4."""

ARCCOS_SAFE_DEG = 1e-5
"""A rotation error that should be zero: even an arccos-of-trace angle carries sqrt(2 eps) = 2.1e-8
rad = 1.2e-6 degrees of float64 rounding near 0, so 1e-5 degrees holds for any angle formula."""


def _similarity(seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.eye(4)
    t[:3, :3] = 2.7 * Rotation.random(random_state=seed).as_matrix()
    t[:3, 3] = rng.normal(size=3) * 5
    return t


def test_umeyama_recovers_similarity():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(20, 3))
    rot = Rotation.random(random_state=3).as_matrix()
    s, t = 0.37, np.array([1.0, -2.0, 3.5])
    dst = s * src @ rot.T + t
    s_hat, rot_hat, t_hat = umeyama(src, dst)
    assert abs(s_hat - s) < F64_FIT
    assert np.abs(rot_hat - rot).max() < F64_FIT
    assert np.abs(t_hat - t).max() < F64_FIT
    # rel 1e-6 (default): an orthonormal float64 matrix, det 1 to a few eps
    assert np.linalg.det(rot_hat) == pytest.approx(1.0)


def test_umeyama_rejects_too_few_points():
    with pytest.raises(ValueError):
        umeyama(np.zeros((2, 3)), np.zeros((2, 3)))


def test_compare_poses_similarity_gives_zero_error():
    cams = _orbit()
    names = [f"img{i:02d}.jpg" for i in range(len(cams))]
    moved = cams.transformed(_similarity())
    # reference names are stems, the other set keeps extensions: matched by stem
    err = compare_poses(names, cams, [n[:-4] for n in names], moved)
    assert err.n_shared == len(cams) and err.n_reference == len(cams)
    assert err.rotation_max_deg < ARCCOS_SAFE_DEG
    assert err.position_median_frac < F64_FIT


def test_compare_poses_perturbed_camera():
    cams = _orbit()
    names = [f"img{i:02d}" for i in range(len(cams))]
    ref = cams.transformed(_similarity())
    perturbed = Cameras(cams.c2w.copy(), cams.fx, cams.fy, cams.cx, cams.cy, cams.width, cams.height)
    # rotate camera 3 by 7 degrees about its own centre: alignment (on centres) is unchanged
    perturbed.c2w[3, :3, :3] = (
        Rotation.from_rotvec(np.radians(7.0) * np.array([0.6, 0.0, 0.8])).as_matrix() @ perturbed.c2w[3, :3, :3]
    )
    err = compare_poses(names, perturbed, names, ref)
    # the 7 degrees come back through the same float64 alignment and an atan2 angle (a few eps): 1e-6 is loose
    assert err.rotation_max_deg == pytest.approx(7.0, abs=1e-6)
    assert err.rotation_median_deg < ARCCOS_SAFE_DEG
    assert err.position_median_frac < F64_FIT


def test_compare_poses_subset_and_position_error():
    cams = _orbit(10)
    names = [f"v{i}" for i in range(10)]
    ref = cams.transformed(_similarity())
    err = compare_poses(names[:6], cams.subset(np.arange(6)), names, ref)
    assert err.n_shared == 6 and err.n_reference == 10
    assert err.position_median_frac < F64_FIT
    # centres jittered by 1 % of the extent: the median position error is of that order
    rng = np.random.default_rng(5)
    jittered = Cameras(cams.c2w.copy(), cams.fx, cams.fy, cams.cx, cams.cy, cams.width, cams.height)
    extent = np.max(np.linalg.norm(cams.centers[:, None] - cams.centers[None], axis=-1))
    step = rng.normal(size=(10, 3))
    jittered.c2w[:, :3, 3] += 0.01 * extent * step / np.linalg.norm(step, axis=1, keepdims=True)
    err = compare_poses(names, jittered, names, ref)
    # each centre moved by exactly 0.01 extent; the alignment (7 dof over 10 centres) absorbs part of it,
    # so the median residual is below 0.01 and of its order: 0.2x .. 1.2x of the jitter (fixed seed)
    assert 0.002 < err.position_median_frac < 0.012
    with pytest.raises(ValueError):
        compare_poses(names[:2], cams.subset([0, 1]), names, ref)


def test_load_reference_transforms_json(tmp_path):
    cams = _orbit(3)
    (tmp_path / "images").mkdir()
    for i in (0, 1):
        (tmp_path / "images" / f"{i:04d}.jpg").write_bytes(b"")  # only existence is checked
    frames = [
        {"file_path": f"images/{i:04d}.jpg", "transform_matrix": (cams.c2w[i] @ OPENGL_TO_OPENCV).tolist()}
        for i in range(3)
    ]  # frame 2's file is missing
    (tmp_path / "transforms.json").write_text(
        json.dumps({"fl_x": 500.0, "fl_y": 501.0, "cx": 320.0, "cy": 240.0, "w": 640, "h": 480, "frames": frames})
    )
    names, ref = load_reference(tmp_path / "transforms.json")
    assert names == ["0000", "0001"]
    # defaults (rtol 1e-5, atol 1e-8): JSON keeps float64 exactly, the axis flip is exact
    assert np.allclose(ref.c2w, cams.c2w[:2])
    assert ref.fy[0] == 501.0 and ref.width[0] == 640
    names_dir, _ = load_reference(tmp_path)  # a folder holding transforms.json works too
    assert names_dir == names


@pytest.mark.skipif(
    not (DATA / "lund_door" / "colmap_ground_truth").is_dir(),
    reason=f"shared test data not found at {DATA} (a fresh clone has no ../shared)",
)
def test_load_reference_colmap_model():
    names, cams = load_reference(DATA / "lund_door" / "colmap_ground_truth")
    assert names == [f"DSC_{i:04d}" for i in range(1, 13)]
    assert cams.fx[0] == pytest.approx(2435.38) and cams.width[0] == 1296  # rel 1e-6: the model stores this focal
    rot = cams.c2w[:, :3, :3]
    # rotations from unit quaternions: orthonormal to a few eps; 1e-6 would even hold for quaternions
    # stored with 7 digits and not renormalised (a norm off by 5e-8 gives R^T R - I ~ 1e-7)
    assert np.abs(np.swapaxes(rot, 1, 2) @ rot - np.eye(3)).max() < 1e-6
    # cameras face the door: viewing directions roughly agree
    assert (cams.forward @ cams.forward.mean(0)).min() > 0.5  # within 60 degrees of the mean: a door's frontal arc


@pytest.mark.skipif(
    not (DATA / "instant_ngp_fox" / "transforms.json").is_file(),
    reason=f"shared test data not found at {DATA} (a fresh clone has no ../shared)",
)
def test_load_reference_fox_skips_missing_frames():
    names, cams = load_reference(DATA / "instant_ngp_fox" / "transforms.json")
    assert len(names) == 50 and len(cams) == 50
    assert "0005" not in names


def test_camera_disagreement_flags_only_the_misplaced_camera():
    """A copy of an orbit under a similarity, with camera 3 turned 40 degrees: only camera 3's
    disagreement is large (about 40), every other camera's median stays below 1e-6 degrees."""
    from pipeline.pose_eval import camera_disagreement_deg

    cams = _orbit(8)
    names = [f"v{i}.jpg" for i in range(8)]
    moved = cams.transformed(_similarity())
    moved.c2w[3, :3, :3] = moved.c2w[3, :3, :3] @ Rotation.from_euler("y", 40, degrees=True).as_matrix()
    d = camera_disagreement_deg(names, cams, [f"v{i}" for i in range(8)], moved)
    assert sorted(d) == sorted(f"v{i}" for i in range(8))
    # The rotations pass through about four 3x3 products (the similarity, R_i^T R_j, then the
    # comparison), each entry carrying a few eps (2.2e-16) of rounding; the atan2 angle inherits that:
    # ~1e-14 rad, 1e-12 degrees. 1e-9 degrees leaves a margin of a thousand on any IEEE machine.
    assert d["v3"] == pytest.approx(40.0, abs=1e-9)
    assert max(v for k, v in d.items() if k != "v3") < 1e-9


def test_rotation_angle_is_accurate_near_zero_and_pi():
    """A rotation of 1e-8 rad comes back to a relative 1e-9, where arccos of the trace alone is off
    by 10 % or more (the cosine 1 - 5e-17 rounds to 1 or to 1 - 1.1e-16); and pi stays pi."""
    from pipeline.pose_eval import rotation_angle_deg

    eye = np.eye(3)
    for angle in (1e-8, 1e-4, 0.5, np.pi - 1e-6, np.pi):
        rot = Rotation.from_rotvec([0.0, angle, 0.0]).as_matrix()
        # each entry of rot is within ~eps of the truth, so the angle is good to a few eps absolute
        assert rotation_angle_deg(eye, rot) == pytest.approx(np.degrees(angle), rel=1e-9, abs=1e-12)
