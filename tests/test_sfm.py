"""Tests for pipeline.sfm on real photos (skipped where ../shared/data is absent) and bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pipeline.errors import PipelineError
from pipeline.sfm import PosesConfig, SfmResult, run_sfm

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
KERMIT = DATA / "bundler_kermit_et" / "kermit"
SFM_OPTIONS = PosesConfig(max_image_size=1600, matcher="exhaustive")
"""The settings these tests are written for: SIFT on images of at most 1600 pixels, every pair matched."""
ET = DATA / "bundler_kermit_et" / "ET"
needs_data = pytest.mark.skipif(
    not (KERMIT.is_dir() and ET.is_dir()),
    reason=f"shared test photos not found at {DATA} (a fresh clone has no ../shared/data)",
)


def _link(folder: Path, sources: list[Path]) -> list[str]:
    """Symlink photos into one folder (the data set is never copied)."""
    folder.mkdir(parents=True, exist_ok=True)
    for src in sources:
        (folder / src.name).symlink_to(src)
    return [s.name for s in sources]


@pytest.fixture(scope="module")
def kermit(tmp_path_factory) -> tuple[SfmResult, Path, list[str]]:
    root = tmp_path_factory.mktemp("kermit")
    names = sorted(p.name for p in KERMIT.glob("*.jpg"))
    lines: list[str] = []
    result = run_sfm(KERMIT, names, root / "work", root / "undistorted", SFM_OPTIONS, log=lines.append)
    return result, root / "undistorted", lines


@needs_data
def test_kermit_registers_and_passes_checks(kermit):
    result, undistorted, lines = kermit
    assert len(result.names) >= 10, result.unregistered
    assert set(result.names) | set(result.unregistered) == {f"kermit{i:03d}.jpg" for i in range(11)}
    kept = next(a for a in result.attempts if a["name"] == result.rung)
    assert kept["passed"] and kept["why_not"] == []
    # the ladder's own pass criteria (PosesConfig's max_mean_reprojection_px 2.0): requirements
    assert kept["min_fraction_in_front"] > 0.5 and kept["fraction_looking_at_centroid"] == 1.0
    assert result.mean_reprojection_error < 2.0
    assert len(result.warnings) == 0
    # one log line per step
    assert any("features" in line for line in lines) and any("attempt" in line for line in lines)
    assert {"total", "undistort"} <= set(result.timings)


@needs_data
def test_kermit_cameras_and_outputs(kermit):
    result, undistorted, _ = kermit
    cams = result.cameras
    assert len(cams) == len(result.names)
    rot = cams.c2w[:, :3, :3]
    # float64 rotations from COLMAP's unit quaternions: orthonormal to a few eps (1e-15); 1e-9 is loose
    assert np.abs(np.swapaxes(rot, 1, 2) @ rot - np.eye(3)).max() < 1e-9
    assert np.allclose(np.linalg.det(rot), 1.0)
    assert np.allclose(cams.c2w[:, 3], [0, 0, 0, 1])
    for k, name in enumerate(result.names):  # undistorted images exist with the cameras' sizes
        with Image.open(undistorted / name) as im:
            assert im.size == (cams.width[k], cams.height[k])
    # undistortion crops a few %
    assert np.all(np.abs(cams.width - 640) <= 40) and np.all(np.abs(cams.height - 480) <= 40)
    assert result.points.ndim == 2 and result.points.shape[1] == 3 and len(result.points) > 100
    assert result.points.dtype == np.float64 and result.point_colors.dtype == np.uint8
    assert result.point_colors.shape == result.points.shape
    # the sparse points are in front of the cameras that see them (same world frame)
    centroid = np.median(result.points, axis=0)
    assert np.all(np.einsum("ij,ij->i", cams.forward, centroid - cams.centers) > 0)


def test_fewer_than_three_photos(tmp_path):
    with pytest.raises(PipelineError, match=r"at least 3 photos.*got 2"):
        run_sfm(tmp_path, ["a.jpg", "b.jpg"], tmp_path / "w", tmp_path / "u", SFM_OPTIONS, log=lambda s: None)


def test_missing_photo_and_bad_options(tmp_path):
    with pytest.raises(PipelineError, match="not found"):
        run_sfm(tmp_path, ["a.jpg", "b.jpg", "c.jpg"], tmp_path / "w", tmp_path / "u", SFM_OPTIONS, log=lambda s: None)
    with pytest.raises(PipelineError, match="matcher"):
        PosesConfig(matcher="vocab_tree")
    with pytest.raises(PipelineError, match="poses.retrieval_neighbours"):
        PosesConfig(retrieval_neighbours=1)


@needs_data
def test_unrelated_photos_named_in_unregistered(tmp_path):
    """kermit + one noise image + one blank image: kermit registers, the others get reasons."""
    folder = tmp_path / "photos"
    names = _link(folder, sorted(KERMIT.glob("*.jpg")))
    rng = np.random.default_rng(0)
    Image.fromarray(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)).save(folder / "noise.png")
    Image.fromarray(np.full((480, 640, 3), 128, np.uint8)).save(folder / "blank.png")
    names += ["noise.png", "blank.png"]
    result = run_sfm(folder, names, tmp_path / "w", tmp_path / "u", SFM_OPTIONS, log=lambda s: None)
    assert len(result.names) >= 10
    assert result.unregistered["noise.png"] == "no matches"
    assert result.unregistered["blank.png"] == "no features"


@needs_data
def test_two_unrelated_scenes_raise(tmp_path):
    """3 kermit + 3 ET photos never form one model: the error names the photos that did not connect."""
    folder = tmp_path / "photos"
    names = _link(folder, sorted(KERMIT.glob("*.jpg"))[:3] + sorted(ET.glob("*.jpg"))[:3])
    with pytest.raises(PipelineError) as info:
        run_sfm(
            folder,
            names,
            tmp_path / "w",
            tmp_path / "u",
            PosesConfig(max_image_size=320, matcher="exhaustive"),
            log=lambda s: None,
        )
    message = info.value.message
    assert "3 of 6" in message
    assert all(n in message for n in names)  # one group registered, the other did not connect
    assert "did not connect" in message.lower()
    assert info.value.hint
