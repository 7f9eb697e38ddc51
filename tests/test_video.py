import numpy as np
import pytest

from pipeline.video import colorize_depth, probe_video, write_video


def _frames(n, h=49, w=65, dtype="uint8"):
    rng = np.random.default_rng(0)
    for i in range(n):
        img = np.zeros((h, w, 3), np.float32)
        img[:, : (i * 3) % w] = 1.0
        img += 0.2 * rng.random((h, w, 3), dtype=np.float32)
        img = np.clip(img, 0, 1)
        yield (img * 255).astype(np.uint8) if dtype == "uint8" else img


@pytest.mark.parametrize("dtype", ["uint8", "float"])
def test_write_and_probe_odd_size(tmp_path, dtype):
    path = tmp_path / "v.mp4"
    assert write_video(path, _frames(20, dtype=dtype), fps=30) == path
    info = probe_video(path)
    assert info["codec"] == "h264"
    assert info["pix_fmt"] == "yuv420p"
    assert (info["width"], info["height"]) == (64, 48)
    assert info["frames"] == 20
    assert info["fps"] == pytest.approx(30.0)  # ffprobe's r_frame_rate 30/1: exact
    assert [p.name for p in tmp_path.iterdir()] == ["v.mp4"]


def test_error_midway_leaves_no_file(tmp_path):
    path = tmp_path / "v.mp4"

    def frames():
        yield from _frames(5)
        raise RuntimeError("renderer failed")

    with pytest.raises(RuntimeError, match="renderer failed"):
        write_video(path, frames())
    assert list(tmp_path.iterdir()) == []


def test_mismatched_and_missing_frames(tmp_path):
    def frames():
        yield np.zeros((48, 64, 3), np.uint8)
        yield np.zeros((32, 64, 3), np.uint8)

    with pytest.raises(ValueError, match="one size"):
        write_video(tmp_path / "a.mp4", frames())
    with pytest.raises(ValueError, match="no frames"):
        write_video(tmp_path / "b.mp4", [])
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(FileNotFoundError):
        probe_video(tmp_path / "a.mp4")


def test_colorize_depth():
    from matplotlib import colormaps

    depth = np.array([[1.0, 2.0, 3.0], [np.inf, np.nan, 0.0], [0.5, 9.0, 2.0]])
    img = colorize_depth(depth, near=1.0, far=3.0)
    assert img.shape == (3, 3, 3) and img.dtype == np.uint8
    first = np.round(np.array(colormaps["turbo"](0.0)[:3]) * 255)
    last = np.round(np.array(colormaps["turbo"](1.0)[:3]) * 255)
    assert np.array_equal(img[0, 0], first)  # near -> start of the map
    assert np.array_equal(img[0, 2], last)  # far -> end of the map
    assert np.array_equal(img[2, 0], first) and np.array_equal(img[2, 1], last)  # clipped
    assert np.all(img[1] == 0)  # inf, nan and 0 are black
    assert not np.array_equal(img[0, 1], img[0, 0])
    assert np.array_equal(
        colorize_depth(depth, 1.0, 3.0, cmap="viridis")[0, 0], np.round(np.array(colormaps["viridis"](0.0)[:3]) * 255)
    )
