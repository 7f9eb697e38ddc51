"""Video input: `rtrf-pipeline run clip.mp4` keeps the sharpest frame of each 1 / ingest.video_fps
seconds and runs structure from motion on them with sequential matching.

The clip is built from the procedural renderer: 12 views on a 180-degree orbit (320x240, one ray per
pixel), each written as three video frames at 6 fps, one sharp and two Gaussian-blurred copies
(sigma 2.5 and 1.5 px), the sharp one first, second or third in turn. At the default 2 kept frames
per second each 0.5 s window holds exactly one view's three frames.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.cli import main
from pipeline.errors import PipelineError
from pipeline.frames import select_sharpest, sharpness, window_index
from pipeline.runs import input_kind

N_VIEWS, WIDTH, HEIGHT, ARC_DEG = 12, 320, 240, 180.0
CLIP_FPS = 6  # frames per second of the written clip
FRAMES_PER_VIEW = 3  # one sharp, two blurred: one 0.5 s window at ingest.video_fps 2
BLUR_SIGMAS_PX = (2.5, 1.5)


def blurred_run(image: np.ndarray, k: int) -> list[np.ndarray]:
    """The three frames of view k: two blurred copies with the sharp image at position k % 3."""
    frames = [cv2.GaussianBlur(image, (0, 0), s) for s in BLUR_SIGMAS_PX]
    frames.insert(k % FRAMES_PER_VIEW, image)
    return frames


def write_clip(path: Path, frames: list[np.ndarray], fps: float = CLIP_FPS) -> Path:
    import imageio

    writer = imageio.get_writer(path, fps=fps, codec="libx264", quality=None, pixelformat="yuv420p", macro_block_size=2)
    for f in frames:
        writer.append_data(f)
    writer.close()
    return path


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """(clip.mp4, folder with ground_truth cameras.json named after the sharp frames, their names)."""
    from examples.procedural import orbit_cameras, render_views
    from rtrf.cameras import save_cameras_json

    root = tmp_path_factory.mktemp("video")
    cams = orbit_cameras(N_VIEWS, WIDTH, HEIGHT, arc_deg=ARC_DEG)
    frames, names = [], []
    for k, view in enumerate(render_views(cams, supersample=1)):
        rgb = np.clip(np.round(view.rgb * 255.0), 0, 255).astype(np.uint8)
        frames += blurred_run(rgb, k)
        names.append(f"frame_{FRAMES_PER_VIEW * k + k % FRAMES_PER_VIEW:05d}")
    path = write_clip(root / "clip.mp4", frames)
    gt = root / "ground_truth"
    gt.mkdir()
    save_cameras_json(gt / "cameras.json", names, cams, [f"images/{n}.jpg" for n in names])
    return path, gt, names


# -- the frame selector on arrays -------------------------------------------------------------------
def test_window_index_boundaries():
    """Window k covers [k / fps, (k + 1) / fps) seconds: a frame exactly on a boundary opens the next
    window, also when its timestamp carries float error."""
    assert [window_index(t, 2.0) for t in (0.0, 0.49, 0.5, 0.999, 1.0)] == [0, 0, 1, 1, 2]
    assert window_index(5 * (1 / 6), 6.0) == 5 and window_index(0.1 * 3, 10.0) == 3
    with pytest.raises(ValueError):
        window_index(1.0, 0.0)


def test_selector_keeps_the_sharp_frame_of_each_window():
    """Texture frames at 6 fps, windows of 0.5 s: in each window one sharp frame among blurred copies
    (the sharp one at every position in turn); the Laplacian variance ranks the sharp frame first in
    every window and select_sharpest returns exactly those, in time order."""
    rng = np.random.default_rng(0)
    frames, sharp = [], []
    for k in range(6):
        base = cv2.GaussianBlur(rng.integers(0, 256, (60, 80, 3), dtype=np.uint8), (0, 0), 0.7)
        run = blurred_run(base, k)
        sharp.append(len(frames) + k % FRAMES_PER_VIEW)
        frames += run
    times = [i / CLIP_FPS for i in range(len(frames))]
    scores = [sharpness(f) for f in frames]
    assert select_sharpest(times, scores, 2.0) == sharp
    # the score itself: grey uint8 and float [0, 1] input agree, blur lowers it
    grey = cv2.cvtColor(frames[sharp[0]], cv2.COLOR_RGB2GRAY)
    # float input is rounded back to the same uint8 levels: the same numbers, so equal (rel 1e-6 default)
    assert sharpness(grey) == pytest.approx(sharpness(grey.astype(np.float64) / 255.0))
    assert sharpness(cv2.GaussianBlur(grey, (0, 0), 2.0)) < 0.2 * sharpness(grey)  # a requirement on the score
    # a rate at the clip's own frame rate keeps every frame; a low one keeps one per window
    assert select_sharpest(times, scores, CLIP_FPS) == list(range(len(frames)))
    assert len(select_sharpest(times, scores, 0.5)) == 2  # 3 s of clip in 2 s windows


# -- the command line ---------------------------------------------------------------------------------
def test_input_kind_recognises_video_extensions(tmp_path):
    """Files ending .mp4 .mov .avi .mkv .m4v .webm, any case, are kind "video"."""
    for name in ("a.mp4", "b.MOV", "c.avi", "d.mkv", "e.M4v", "f.webm"):
        (tmp_path / name).write_bytes(b"")
        assert input_kind(tmp_path / name) == "video"


def test_video_run_registers_the_sharp_frames(clip, tmp_path, helpers):
    """`run clip.mp4 --outputs poses`: ingest keeps the sharp frame of every window (after H.264),
    named frame_NNNNN by frame number with their timestamps; structure from motion matches them
    sequentially and registers all 12 with a sub-pixel reprojection error; eval-poses against the
    true cameras of those frames gives a median rotation error below 1 degree."""
    path, gt, names = clip
    out = tmp_path / "out"
    res = helpers.run_main(["run", path, "--out", out, "--outputs", "poses"])
    assert res.code == 0, res.err
    ingest = json.loads((out / "ingest" / "ingest.json").read_text())
    assert ingest["kind"] == "video"
    assert [im["name"] for im in ingest["images"]] == names
    first = ingest["images"][1]
    assert first["source"] == f"clip.mp4@{int(names[1][6:]) / CLIP_FPS:.2f}s"
    assert (first["width"], first["height"]) == (WIDTH, HEIGHT)
    assert ingest["video"]["frames_read"] == N_VIEWS * FRAMES_PER_VIEW
    assert sorted(p.name for p in (out / "ingest" / "images").iterdir()) == [n + ".jpg" for n in names]
    assert f"read {N_VIEWS * FRAMES_PER_VIEW} frames" in res.out and f"kept {N_VIEWS}" in res.out
    assert "sequential matching" in res.out and "exhaustive" not in res.out
    poses = json.loads((out / "poses" / "poses.json").read_text())
    assert poses["registered"] == poses["total"] == N_VIEWS
    assert poses["options"]["matcher"] == "sequential"
    # requirements on rendered frames with exact poses (here and below)
    assert poses["mean_reprojection_error_px"] < 1.0
    report = tmp_path / "err.json"
    assert main(["eval-poses", str(out), str(gt / "cameras.json"), "--json", str(report)]) == 0
    err = json.loads(report.read_text())
    assert err["n_shared"] == N_VIEWS
    assert err["rotation_median_deg"] < 1.0 and err["position_median_frac"] < 0.02
    # the ingest key holds the rate: another rate re-runs ingest
    state = json.loads((out / "state.json").read_text())
    assert state["ingest"]["material"]["params"]["video_fps"] == 2.0


def test_matcher_auto_and_cache_keys_follow_the_input_kind():
    """poses.matcher auto resolves to sequential for video and retrieval for photos in the poses
    stage's parameters (its cache key); an explicit value is kept for either kind; photo runs'
    ingest parameters do not carry the video-only rate, so their cache keys did not change."""
    from pipeline.config import load_config
    from pipeline.stages import Plan, build_stages

    def params(kind, *overrides):
        plan = Plan(load_config(overrides=list(overrides)), Path("x"), kind)
        stages = {s.name: s for s in build_stages(plan)}
        return stages["ingest"].params(plan), stages["poses"].params(plan)

    assert params("video")[1]["matcher"] == "sequential"
    assert params("photos")[1]["matcher"] == "retrieval"
    assert params("video", ("poses.matcher", "exhaustive"))[1]["matcher"] == "exhaustive"
    assert params("photos", ("poses.matcher", "sequential"))[1]["matcher"] == "sequential"
    assert "video_fps" not in params("photos")[0] and params("video")[0]["video_fps"] == 2.0


@pytest.mark.parametrize("value", [0, -1, ".nan", ".inf"])
def test_video_fps_must_be_positive(value):
    from pipeline.config import load_config, parse_set

    with pytest.raises(PipelineError, match="ingest.video_fps"):
        load_config(overrides=[parse_set(f"ingest.video_fps={value}")])


# -- bad video input ----------------------------------------------------------------------------------
def _assert_clean_failure(res, out, helpers, *needles) -> None:
    assert res.code == 2, res.err
    assert "error: " in res.err and "Traceback" not in res.err + res.out
    for n in needles:
        assert str(n) in res.err, f"{n!r} not in {res.err!r}"
    assert helpers.committed_entries(out, "ingest") == []
    assert helpers.tmp_leftovers(out) == []


@pytest.mark.parametrize("content", ["random", "empty"])
def test_corrupt_video_exits_2_naming_the_file(tmp_path, helpers, content):
    """Random bytes (or nothing) named .mp4: exit 2, the message names the file and says it cannot
    be read as a video, no ingest entry is committed and nothing is left in cache/.tmp."""
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(np.random.default_rng(0).bytes(4096) if content == "random" else b"")
    out = tmp_path / "out"
    res = helpers.run_main(["run", bad, "--out", out, "--outputs", "ingest"])
    _assert_clean_failure(res, out, helpers, bad, "cannot be read as a video", "fix:")


def test_too_short_video_names_the_rate_key(tmp_path, helpers):
    """A 1 s clip at 2 kept frames per second gives 2 frames, fewer than the 3 needed: the message
    says so and tells to raise ingest.video_fps or film longer; nothing is committed."""
    rng = np.random.default_rng(1)
    frames = [rng.integers(0, 256, (48, 64, 3), dtype=np.uint8) for _ in range(CLIP_FPS)]
    path = write_clip(tmp_path / "short.mp4", frames)
    out = tmp_path / "out"
    res = helpers.run_main(["run", path, "--out", out, "--outputs", "ingest"])
    _assert_clean_failure(
        res, out, helpers, path, "2 frame(s) kept", "at least 3", "ingest.video_fps", "film a longer video"
    )


@pytest.mark.parametrize("name", ["notes.txt", "one.jpg"])
def test_non_video_file_is_refused(tmp_path, helpers, name):
    """A file that is not a video as INPUT: exit 2, the message names it, says it is a file and that
    a folder of photos or a video file is accepted; no output folder is made."""
    f = tmp_path / name
    f.write_bytes(b"camera settings")
    out = tmp_path / "out"
    res = helpers.run_main(["run", f, "--out", out])
    assert res.code == 2 and "Traceback" not in res.err
    for needle in (str(f), "is a file", "video file", ".mp4"):
        assert needle in res.err, f"{needle!r} not in {res.err!r}"
    assert not out.exists()
