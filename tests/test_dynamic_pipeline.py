"""The pipeline through time: the D-NeRF sparse protocol of the views stage, the dynamic default
preset, and `demo --dynamic` end to end at a tiny size (per-frame metrics at each frame's time,
the time-sweep and orbit videos, a mesh at mesh.time), with video frames that change where the
scene moves and stay where it is static."""

from __future__ import annotations

import json

import numpy as np
import pytest

from examples import dynamic as D
from pipeline.config import load_config
from pipeline.runs import RunOptions, build_config, input_has_times
from pipeline.stages.views import choose, sequence_positions
from rtrf.cameras import Cameras


def test_sequence_positions_worked_example():
    """50 training frames, 25 kept: position k is k * 49 / 24 rounded half up, so 0, 2, ..., 22
    (k <= 11: 2.04k rounds down), 12 * 49 / 24 = 24.5 -> 25, then 27, ..., 47 and 49: the first and
    the last frame included, steps of 2 or 3."""
    got = sequence_positions(50, 25)
    assert got == [0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 25, 27, 29, 31, 33, 35, 37, 39, 41, 43, 45, 47, 49]
    assert sequence_positions(25, 25) == list(range(25)) and sequence_positions(10, 2) == [0, 9]


def test_sequence_strategy_follows_time_not_file_order():
    """The candidates are ordered by time before the evenly spaced pick (file order breaks ties);
    `--views N` keeps its meaning: N frames."""
    cams = Cameras(np.tile(np.eye(4), (6, 1, 1)), 10.0, 10.0, 5.0, 5.0, 10, 10)
    times = [1.0, -1.0, 0.0, -0.5, 0.5, 0.25]  # field times of cameras 0..5
    # in time order the cameras are 1, 3, 2, 5, 4, 0; 3 of 6 take positions 0, 2.5 -> 3, 5
    assert choose(cams, [0, 1, 2, 3, 4, 5], 3, "sequence", [], 0, times) == [1, 5, 0]
    assert choose(cams, [0, 1, 2, 3, 4, 5], 6, "sequence", [], 0, times) == [1, 3, 2, 5, 4, 0]
    assert choose(cams, [3, 4, 5], 2, "sequence", [], 0, None) == [3, 5]


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    return D.make_dynamic_capture(
        tmp_path_factory.mktemp("dyncap") / "cap", n_train=6, n_test=2, n_val=0, width=16, height=16
    )


def test_data_with_times_gets_the_dynamic_preset(capture, tmp_path):
    """No preset and no config: an input with times gets rtrf-dynamic (and says so), any other the
    static default; a preset given is kept; the static default builds no time planes."""
    lines = []
    cfg = build_config(RunOptions(), capture, lines.append)
    assert cfg.model.kind == "rtrf-dynamic" and cfg.views.strategy == "sequence" and cfg.views.count == 25
    assert lines and "rtrf-dynamic" in lines[0] and "carry times" in lines[0]
    assert build_config(RunOptions(preset="rtrf"), capture).model.kind == "rtrf"
    assert build_config(RunOptions(), tmp_path).model.kind == "rtrf" and not input_has_times(tmp_path)
    assert load_config().model.kind == "rtrf"
    for name in ("rtrf-dynamic", "rtrf-dynamic-paper", "hexplane", "rtrf-dynamic-no-curriculum"):
        c = load_config(name)
        assert c.model.kind in ("rtrf-dynamic", "hexplane") and c.video.paths == ["timesweep", "orbit"]
        assert c.mesh.colors == "field" and c.mesh.refine == 0 and c.model.time_cells_final < 25


TINY_SETS = [
    "train.iters=40",
    "train.time_budget_s=0",
    "train.batch_rays=256",
    "train.max_side=16",
    "train.occupancy_resolution=16",
    "train.log_every=20",
    "train.eval_every=40",
    "video.frames=5",
    "video.max_side=16",
    "mesh.resolution=24",
    "evaluate.every=1",
]


@pytest.fixture(scope="module")
def demo(tmp_path_factory, helpers):
    """`rtrf-pipeline demo --dynamic` at a tiny size: 6 training frames of 24 pixels, 2 test frames."""
    out = tmp_path_factory.mktemp("dyndemo") / "demo"
    argv = ["demo", "--dynamic", "--out", out, "--frames", 6, "--test-frames", 2, "--size", 24, "--views", 6]
    for s in TINY_SETS:
        argv += ["--set", s]
    res = helpers.run_main(argv)
    assert res.code == 0, res.out + res.err
    return out, res


def test_dynamic_demo_end_to_end(demo):
    """The chain runs with the dynamic preset: per-frame metrics with each test frame's time,
    H.264 yuv420p time-sweep and orbit videos whose frames carry times 0 -> 1, a mesh at time 0.5,
    the report, and the train log saying what the field kept of time."""
    out, res = demo
    run = out / "run"
    metrics = json.loads((run / "evaluate" / "metrics.json").read_text())
    assert metrics["n_views"] == 2 and all(np.isfinite(v["psnr"]) and 0 < v["time"] < 1 for v in metrics["views"])
    video = json.loads((run / "video" / "video.json").read_text())
    for path in ("timesweep", "orbit"):
        probe = video["videos"][f"{path}.mp4"]
        assert probe["codec"] == "h264" and probe["pix_fmt"] == "yuv420p" and probe["frames"] == 5
        assert video["paths"][path]["time"] == [0.0, 1.0]
    mesh = json.loads((run / "mesh" / "mesh.json").read_text())
    assert mesh["time"] == 0.5 and mesh["faces"] > 0
    report = (run / "report" / "report.html").read_text()
    assert "timesweep.mp4" in report and "orbit.mp4" in report and "<h2>Kept</h2>" in report
    train = json.loads((run / "train" / "train.json").read_text())
    assert train["kept"] and "time vertices" in train["kept"][0] and len(train["resolution"]) == 4
    assert "preset" not in res.out or "rtrf-dynamic" in res.out


def test_video_frames_change_where_the_scene_moves_and_stay_where_static(demo):
    """The trained demo model through its time-sweep camera at times a = 0.5 (the popper present, the
    body on one side, the pillar's hue at half turn) and b = 0.1: over the ground-truth static pixels
    (examples.dynamic.static_mask) the two frames differ less than over the moving ones.
    The model is tiny (40 steps), so the test compares the two regions against each other rather
    than against fixed tolerances: a model whose frames were frozen at one time would give equal
    (zero) differences in both, one that ignored time in static parts no more there than elsewhere."""
    import torch

    from pipeline.stages.video import timesweep_for
    from rtrf.model import load_model

    out, _ = demo
    run = out / "run"
    model, _ = load_model(run / "train" / "model.pt")
    scene = json.loads((run / "frame" / "scene.json").read_text())
    cams = Cameras.from_dicts(scene["cameras"])
    path, _ = timesweep_for(cams, np.asarray(scene["aabb"]), 2, 48)
    with torch.no_grad():
        a, b = (model.render_camera(path, 0, time=2 * t - 1)["rgb"] for t in (0.5, 0.1))
    static = D.static_mask(path, 0, 0.5, 0.1)
    assert static.any() and (~static).any()
    diff = np.abs(a - b).mean(-1)
    assert diff[~static].mean() > diff[static].mean()
