"""The procedural scene in the NSVF / Tanks and Temples layout: the loader reads what the writer
wrote, and `rtrf-pipeline run ... --outputs video` on it gives the turntable, the fly-through and the
dataset's own trajectory (test_traj.txt) as H.264 yuv420p MP4s. Small enough for 2 CPU cores."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import TINY_TRAINING, as_sets

from pipeline.video import probe_video

N_VIEWS, TRAJ_POSES = 10, 6
# fast preset, then only what keeps the run short: tiny training (no upsampling or occupancy
# updates), a 4-frame low-resolution turntable and fly-through, no depth video
TINY = ["--preset", "fast", "--views", "4", "--outputs", "video"] + as_sets(
    "train.iters=20",
    *TINY_TRAINING,
    "train.eval_views=1",
    "train.max_side=48",
    "video.frames=4",
    "video.max_side=32",
    "video.depth=false",
)


@pytest.fixture(scope="module")
def nsvf_capture(tmp_path_factory) -> Path:
    from examples.procedural import make_capture

    return make_capture(
        tmp_path_factory.mktemp("nsvf") / "tnt",
        n_views=N_VIEWS,
        width=64,
        height=36,
        layout="nsvf",
        trajectory_poses=TRAJ_POSES,
    )


def test_loader_reads_the_written_layout(nsvf_capture):
    """detect_format says nsvf; cameras (by image file), splits, box and trajectory are the ones written."""
    from examples.procedural import NSVF_BOX_PADDING, SCENE_BOUNDS, blender_split, nsvf_trajectory
    from pipeline.formats import detect_format, load_posed
    from rtrf.cameras import load_cameras_json

    cap = nsvf_capture
    assert detect_format(cap) == "nsvf"
    assert sorted(p.stem for p in (cap / "rgb").iterdir()) == sorted(p.stem for p in (cap / "pose").iterdir())
    ds = load_posed(cap)
    _, gt, data = load_cameras_json(cap / "ground_truth" / "cameras.json")
    gt_index = {(cap / f["file"]).resolve(): i for i, f in enumerate(data["frames"])}
    order = [gt_index[f] for f in ds.files]
    # the layout's text keeps float64 (savetxt %.18e): a few eps after the axis conversion, so 1e-12;
    # the intrinsics and the box are read back as written (assert_allclose's rtol 1e-7)
    np.testing.assert_allclose(ds.cameras.c2w, gt.c2w[order], atol=1e-12)
    for key in ("fx", "fy", "cx", "cy", "width", "height"):
        np.testing.assert_allclose(getattr(ds.cameras, key), getattr(gt, key)[order], err_msg=key)
    split = blender_split(N_VIEWS)
    assert sorted(ds.indices("train").tolist()) == sorted(order.index(i) for i in split["train"])
    assert {s: ds.split.count(s) for s in ("train", "val", "test")} == {s: len(v) for s, v in split.items()}
    assert all(n.startswith({"train": "0_", "val": "1_", "test": "2_"}[s]) for n, s in zip(ds.names, ds.split))
    np.testing.assert_allclose(ds.aabb, SCENE_BOUNDS + np.array([[-1.0], [1.0]]) * NSVF_BOX_PADDING)
    assert ds.background == "white"
    np.testing.assert_allclose(ds.trajectory.c2w, nsvf_trajectory(TRAJ_POSES), atol=1e-12)
    assert np.all(ds.trajectory.width == 64) and np.all(ds.trajectory.fx == ds.cameras.fx[0])
    # every camera and trajectory pose outside the box, looking at it
    for c in (ds.cameras, ds.trajectory):
        assert not np.any(np.all((c.centers > ds.aabb[0]) & (c.centers < ds.aabb[1]), axis=1))
        assert np.all(np.sum(c.forward * (ds.aabb.mean(0) - c.centers), axis=1) > 0)


def test_nsvf_run_writes_turntable_flythrough_and_trajectory(nsvf_capture, tmp_path, helpers):
    """`run CAPTURE --outputs video` runs ingest .. video and writes turntable.mp4, flythrough.mp4 and
    trajectory.mp4 (one frame per test_traj.txt pose), each H.264 yuv420p at an even size."""
    out = tmp_path / "out"
    res = helpers.run_main(["run", nsvf_capture, "--out", out] + TINY)
    assert res.code == 0, res.err[-3000:]
    assert list(helpers.stage_actions(res.out)) == ["ingest", "frame", "views", "train", "video"]
    assert "no trajectory.mp4" not in res.out
    frames = {"turntable.mp4": 4, "flythrough.mp4": 4, "trajectory.mp4": TRAJ_POSES}
    for name, n in frames.items():
        info = probe_video(out / "video" / name)
        assert info["codec"] == "h264" and info["pix_fmt"] == "yuv420p", name
        assert info["width"] % 2 == 0 and info["height"] % 2 == 0, name
        assert info["frames"] == n, name
    summary = json.loads((out / "video" / "video.json").read_text())
    assert sorted(summary["videos"]) == sorted(frames)
    assert summary["paths"]["trajectory"]["poses"] == TRAJ_POSES
    assert summary["paths"]["flythrough"]["keys"] == 4
    traj = json.loads((out / "ingest" / "trajectory.json").read_text())
    assert len(traj["frames"]) == TRAJ_POSES

    # without test_traj.txt the trajectory is left out and the log says so (only ingest's input changed)
    cap2 = tmp_path / "no_traj"
    shutil.copytree(nsvf_capture, cap2)
    (cap2 / "test_traj.txt").unlink()
    res = helpers.run_main(
        ["run", cap2, "--out", tmp_path / "out2"] + TINY + ["--set", "video.paths=[trajectory,turntable]"]
    )
    assert res.code == 0, res.err[-3000:]
    assert "the dataset ships no render path" in res.out
    assert sorted(p.name for p in (tmp_path / "out2" / "video").glob("*.mp4")) == ["turntable.mp4"]


def test_a_capture_from_one_side_gets_no_turntable_and_the_fly_throughs_depth(tmp_path, helpers):
    """Cameras over 60 degrees leave 300 unseen: the video stage leaves the turntable out, says why,
    and writes the fly-through's depth video instead of the turntable's."""
    from examples.procedural import make_capture

    cap = make_capture(tmp_path / "side", n_views=N_VIEWS, width=64, height=36, arc_deg=60.0, layout="nsvf")
    out = tmp_path / "out"
    res = helpers.run_main(["run", cap, "--out", out] + TINY + ["--set", "video.depth=true"])
    assert res.code == 0, res.err[-3000:]
    assert "turntable: left out, the photos leave" in res.out
    written = sorted(p.name for p in (out / "video").glob("*.mp4"))
    assert written == ["flythrough.mp4", "flythrough_depth.mp4", "trajectory.mp4"]
    summary = json.loads((out / "video" / "video.json").read_text())
    assert summary["paths"]["turntable"] == {"absent": True} and "moved_cameras" not in summary


def test_trajectory_is_moved_into_the_scene_frame(tmp_path):
    """The video stage takes ingest's trajectory.json (dataset frame) through the frame stage's
    similarity and renders it at video resolution, even sized."""
    from types import SimpleNamespace

    from pipeline.stages.video import trajectory_for
    from rtrf.camera_paths import look_at
    from rtrf.cameras import Cameras, save_cameras_json

    c2w = np.stack([look_at([4.0 * np.cos(a), 4.0 * np.sin(a), 1.0], [0, 0, 0], [0, 0, 1]) for a in (0.0, 1.0, 2.0)])
    cams = Cameras(c2w, 80.0, 80.0, 50.0, 25.5, 101, 51)
    save_cameras_json(tmp_path / "trajectory.json", ["a", "b", "c"], cams)
    c, s = np.cos(0.5), np.sin(0.5)
    t = np.eye(4)
    t[:3, :3] = 0.5 * np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    t[:3, 3] = [0.1, -0.2, 0.3]
    scene = SimpleNamespace(normalized_from_capture=t.tolist(), format="nsvf")  # the Scene fields it reads
    traj, info = trajectory_for(scene, tmp_path, max_side=50)
    # one float64 similarity on unit-scale poses: a few eps, so 1e-12 (here and for the rotations)
    np.testing.assert_allclose(traj.centers, cams.centers @ t[:3, :3].T + t[:3, 3], atol=1e-12)
    np.testing.assert_allclose(traj.c2w[:, :3, :3], (t[:3, :3] / 0.5) @ cams.c2w[:, :3, :3], atol=1e-12)
    assert (int(traj.width[0]), int(traj.height[0])) == (50, 24)  # 101x51 -> 50x25 -> even
    assert traj.fx[0] == pytest.approx(80.0 * 50 / 101) and info["poses"] == 3  # the same float64 product
    assert trajectory_for(scene, tmp_path / "none", 50)[0] is None


def test_unknown_video_path_stops_before_any_stage(nsvf_capture, tmp_path, helpers):
    res = helpers.run_main(["run", nsvf_capture, "--out", tmp_path / "out", "--set", "video.paths=[turntable,spiral]"])
    assert res.code != 0
    assert "video.paths" in res.out + res.err and "flythrough" in res.out + res.err
    assert not (tmp_path / "out" / "cache").exists()
