"""Inputs nobody prepared and faults mid-run (issue 20): each ends in one message naming the file
or key and the fix (exit 2, no traceback), or is read correctly, or is survived by the next run.

Calls `pipeline.cli.main([...])` in-process on small procedural captures.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from test_cli_bad_input import FAST, assert_clean_failure, photo

from pipeline.cli import main


def posed_copy(capture: Path, dest: Path) -> Path:
    shutil.copytree(capture, dest)
    return dest


def edit_json(path: Path, **changes) -> None:
    data = json.loads(path.read_text())
    data.update(changes)
    path.write_text(json.dumps(data))


def nerfstudio_capture(blender: Path, dest: Path, **changes) -> Path:
    """The Blender capture's training split as a nerfstudio transforms.json (fl_x, w, h ... at the
    top level), with `changes` applied to the top level."""
    dest.mkdir()
    shutil.copytree(blender / "train", dest / "train")
    data = json.loads((blender / "transforms_train.json").read_text())
    data.pop("camera_angle_x")
    data.update(changes)
    (dest / "transforms.json").write_text(json.dumps(data))
    return dest


# -- intrinsics -------------------------------------------------------------------------------


def test_camera_angle_x_zero_is_named(blender_capture, tmp_path, capsys, helpers):
    """`camera_angle_x: 0` (a zero field of view, an infinite focal length) names the key and the
    file instead of dividing by zero; nothing is committed."""
    src, out = posed_copy(blender_capture, tmp_path / "cap"), tmp_path / "out"
    edit_json(src / "transforms_train.json", camera_angle_x=0)
    code = main(["run", str(src), "--out", str(out), "--outputs", "ingest"] + FAST)
    assert_clean_failure(
        capsys, code, "camera_angle_x", "transforms_train.json", "radians", out=out, stage="ingest", helpers=helpers
    )


@pytest.mark.parametrize(
    "value, needle",
    [("abc", "'abc', not a number"), (float("nan"), "is nan"), (-300.0, "must be positive"), (0.0, "must be positive")],
)
def test_bad_nerfstudio_focal_is_named(blender_capture, tmp_path, capsys, helpers, value, needle):
    """`fl_x` that is text, NaN, negative or zero stops with a message naming fl_x and the file
    (text raised a ValueError; NaN and negative focal lengths were accepted)."""
    src = nerfstudio_capture(blender_capture, tmp_path / "ns", fl_x=value, fl_y=value)
    out = tmp_path / "out"
    code = main(["run", str(src), "--out", str(out), "--outputs", "ingest"] + FAST)
    assert_clean_failure(capsys, code, "'fl_x'", needle, "transforms.json", out=out, stage="ingest", helpers=helpers)


def test_good_nerfstudio_focal_still_loads(blender_capture, tmp_path, capsys):
    """The same nerfstudio capture with its own focal length ingests (the checks refuse only bad values)."""
    src, out = nerfstudio_capture(blender_capture, tmp_path / "ns"), tmp_path / "out"
    assert main(["run", str(src), "--out", str(out), "--outputs", "ingest"] + FAST) == 0, capsys.readouterr().err
    assert len(json.loads((out / "ingest" / "cameras.json").read_text())["frames"]) == 10


# -- configuration: refused before any stage runs -----------------------------------------------


@pytest.mark.parametrize(
    "setting, key",
    [
        ("train.log_every=0", "train.log_every"),
        ("train.eval_every=0", "train.eval_every"),
        ("train.checkpoint_every=0", "train.checkpoint_every"),
        ("frame.box_percentiles=5", "frame.box_percentiles"),
        ("frame.box_percentiles=[99,1]", "frame.box_percentiles"),
        ("ingest.max_side=0", "ingest.max_side"),
        ("ingest.max_side=-5", "ingest.max_side"),
    ],
)
def test_out_of_range_setting_is_refused_before_any_stage(blender_capture, tmp_path, capsys, setting, key):
    """Zero log / eval / checkpoint intervals (a ZeroDivisionError after the earlier stages ran),
    one box percentile, and a non-positive ingest.max_side (every photo shrunk to 1x1, or a
    crash) are refused by the config validation, naming the key: no output folder is made."""
    out = tmp_path / "out"
    code = main(["run", str(blender_capture), "--out", str(out), "--set", setting] + FAST)
    assert_clean_failure(capsys, code, f"'{key}'")
    assert not out.exists()


# -- image files ------------------------------------------------------------------------------


def ingest_large_photos(tmp_path: Path, fourth: str) -> tuple[int, Path]:
    """Three 160x120 JPEG photos and a fourth of the same size named `fourth`, ingested at
    ingest.max_side=40: (the exit status, the output folder)."""
    src, out = tmp_path / "big", tmp_path / "out"
    src.mkdir()
    for i in range(3):
        photo(src / f"p{i}.jpg", i, size=(160, 120))
    photo(src / fourth, 3, size=(160, 120))
    code = main(["run", str(src), "--out", str(out), "--outputs", "ingest", "--set", "ingest.max_side=40"] + FAST)
    return code, out


def test_photo_over_the_decompression_limit_is_read_downscaled(tmp_path, capsys, monkeypatch):
    """Photos above PIL's decompression-bomb limit (179 M pixels, twice Image.MAX_IMAGE_PIXELS;
    here the limit is lowered so 160x120 photos are above it) are real photos: a JPEG is decoded
    at a reduced scale and downscaled to ingest.max_side, a PNG is decoded whole, both recorded
    with their original size; before, PIL raised DecompressionBombError out of ingest."""
    from PIL import Image as PILImage

    monkeypatch.setattr(PILImage, "MAX_IMAGE_PIXELS", 4000)  # 2 x 4000 < 160 x 120 = 19200 pixels
    code, out = ingest_large_photos(tmp_path, "p3.png")
    assert code == 0, capsys.readouterr().err
    images = json.loads((out / "ingest" / "ingest.json").read_text())["images"]
    assert len(images) == 4
    for im in images:
        assert im["original_size"] == [160, 120] and (im["width"], im["height"]) == (40, 30), im
        with Image.open(out / "ingest" / im["file"]) as f:
            assert f.size == (40, 30)


def test_non_jpeg_above_the_decode_ceiling_is_rejected_by_name(tmp_path, capsys, helpers, monkeypatch):
    """A non-JPEG too large to decode whole (above image_files.MAX_DECODE_PIXELS, lowered here) is
    rejected, named with its size and the fix, and the other photos go on."""
    from PIL import Image as PILImage

    import pipeline.image_files as image_files

    monkeypatch.setattr(PILImage, "MAX_IMAGE_PIXELS", 4000)
    monkeypatch.setattr(image_files, "MAX_DECODE_PIXELS", 10000)
    code, out = ingest_large_photos(tmp_path, "huge.png")
    captured = capsys.readouterr()
    assert code == 0, captured.err
    line = next(x for x in captured.out.splitlines() if "rejected huge.png" in x)
    assert "160x120" in line and "downscale it or save it as JPEG" in line
    assert [r["file"] for r in json.loads((out / "ingest" / "ingest.json").read_text())["rejected"]] == ["huge.png"]


def test_posed_images_over_the_decompression_limit_load(blender_capture, tmp_path, capsys, monkeypatch):
    """A posed dataset whose images are above PIL's limit (lowered here) reads their headers and
    ingests them."""
    from PIL import Image as PILImage

    monkeypatch.setattr(PILImage, "MAX_IMAGE_PIXELS", 1000)  # 2 x 1000 < 100 x 75 = 7500 pixels
    out = tmp_path / "out"
    assert main(["run", str(blender_capture), "--out", str(out), "--outputs", "ingest"] + FAST) == 0, (
        capsys.readouterr().err
    )


def test_corrupt_image_in_a_posed_dataset_is_left_out_at_ingest(blender_capture, tmp_path, capsys, helpers):
    """A training image cut short inside a posed dataset (its header intact, so the loader passes
    it) is found at ingest, which decodes every image: it is named, left out of the cameras, and
    the rest ingests; before, ingest passed and training raised an OSError."""
    src, out = posed_copy(blender_capture, tmp_path / "cap"), tmp_path / "out"
    damaged = src / "train" / "r_3.png"
    data = damaged.read_bytes()
    damaged.write_bytes(data[: len(data) // 2])
    code = main(["run", str(src), "--out", str(out), "--outputs", "ingest"] + FAST)
    captured = capsys.readouterr()
    assert code == 0, captured.err
    line = next(x for x in captured.out.splitlines() if "rejected" in x)
    assert str(damaged) in line and "unreadable image" in line and "left out" in line
    cams = json.loads((out / "ingest" / "cameras.json").read_text())
    names = [f["name"] for f in cams["frames"]]
    assert "train/r_3" not in names and len(names) == 15
    assert len(cams["split"]) == len(cams["stems"]) == 15 and cams["split"].count("train") == 9
    ingest = json.loads((out / "ingest" / "ingest.json").read_text())
    assert [r["file"] for r in ingest["rejected"]] == [str(damaged)]


def test_sixteen_bit_grey_photos_keep_their_range(tmp_path, capsys):
    """16-bit greyscale PNG photos (PIL mode I;16) are scaled by 255 / 65535 into the 8-bit ingest
    images; before, PIL's conversion clipped every value above 255 to white. A ramp 0..65535 must
    come out as the ramp 0..255 within JPEG quality 95's error (a few grey levels; 6 allowed)."""
    src, out = tmp_path / "grey16", tmp_path / "out"
    src.mkdir()
    ramp = np.linspace(0, 65535, 96, dtype=np.float64)
    for i in range(3):
        rng = np.random.default_rng(i)
        img = np.tile(ramp, (64, 1)) + rng.integers(0, 2, (64, 96)) * 257  # distinct pixels per photo
        Image.fromarray(np.clip(img, 0, 65535).astype(np.uint16)).save(src / f"g{i}.png")
    assert Image.open(src / "g0.png").mode.startswith("I")
    assert main(["run", str(src), "--out", str(out), "--outputs", "ingest"] + FAST) == 0, capsys.readouterr().err
    for i in range(3):
        got = np.asarray(Image.open(out / "ingest" / "images" / f"g{i}.jpg").convert("L"), np.float64)
        want = np.asarray(Image.open(src / f"g{i}.png"), np.float64) * (255.0 / 65535.0)
        assert np.abs(got - want).max() <= 6, np.abs(got - want).max()


# -- the cache --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "manifest",
    [
        [],
        {"files": []},
        {"files": {"a": "b"}, "digest": "x"},
        {"files": {"a": {"sha256": "0"}}, "digest": "x"},
        {"files": {}},
        "text",
    ],
)
def test_manifest_with_the_wrong_structure_is_an_invalid_entry(tmp_path, manifest):
    """cache.verify reports a manifest of the wrong shape as an invalid entry instead of raising."""
    from pipeline import cache

    entry = tmp_path / "entry"
    entry.mkdir()
    (entry / "a").write_text("x")
    (entry / cache.MANIFEST).write_text(json.dumps(manifest))
    assert cache.verify(entry) == (None, "manifest malformed")


def test_rerun_over_a_malformed_manifest_rebuilds_the_stage(blender_capture, tmp_path, helpers):
    """A committed ingest entry whose manifest was replaced by a JSON list: the next run says the
    entry is invalid and rebuilds it (exit 0), `status` shows it as stale before that."""
    out = tmp_path / "out"
    argv = ["run", blender_capture, "--out", out, "--outputs", "ingest"] + FAST
    assert helpers.run_main(argv).code == 0
    (manifest,) = helpers.committed_entries(out, "ingest")
    manifest.write_text("[]")
    status = helpers.run_main(["status", out])
    assert status.code == 0 and "manifest malformed" in status.out, status.err
    again = helpers.run_main(argv)
    assert again.code == 0, again.err
    assert helpers.stage_actions(again.out)["ingest"] == ("ran", "cache entry invalid: manifest malformed")


# -- a full disk while the run's own files are written -------------------------------------------


@pytest.mark.parametrize("name", ["state.json", "config.yaml"])
def test_full_disk_writing_the_runs_own_files(blender_capture, tmp_path, helpers, name):
    """A real ENOSPC from the kernel while OUT/state.json or OUT/config.yaml is written: their
    temporary file is made a link to /dev/full (every write to it fails with ENOSPC). The run stops
    with the stages' disk-full message naming the file, the previous file is intact, the link
    is gone; the same command then works."""
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full on this system to produce a real ENOSPC")
    out = tmp_path / "out"
    argv = ["run", blender_capture, "--out", out, "--outputs", "ingest"] + FAST
    assert helpers.run_main(argv).code == 0
    before = (out / name).read_text()
    (out / f"{name}.tmp").symlink_to("/dev/full")
    res = helpers.run_main(argv + ["--force", "ingest"])
    assert res.code == 2 and "Traceback" not in res.err
    assert f"{out / name}: the disk is full" in res.err and "free space" in res.err, res.err
    assert (out / name).read_text() == before
    assert not (out / f"{name}.tmp").is_symlink()
    assert helpers.run_main(argv).code == 0


# -- a torn training log or checkpoint (a full disk or a power cut mid-write) ----------------------

ITERS, CHECKPOINT_EVERY, KILL_AT = 30, 10, 25
LAST, PREVIOUS = 20, 10  # the checkpoints on disk after the kill: the last one and the one before it


@pytest.fixture
def killed(blender_capture, tmp_path, helpers):
    """A training run (30 steps, checkpoint every 10) interrupted after step 25 (a KeyboardInterrupt
    raised inside the Trainer): (OUT, argv, the train work folder holding the checkpoints and log)."""
    from conftest import fast_run_argv
    from test_end_to_end import TINY

    out = tmp_path / "out"
    sets = (f"train.iters={ITERS}", f"train.checkpoint_every={CHECKPOINT_EVERY}", "train.log_every=5")
    argv = fast_run_argv(blender_capture, out, "train", *sets) + TINY
    assert helpers.run_killed_at(argv, KILL_AT).code == 130
    (work,) = (out / "cache" / ".work").glob("train-*")
    assert (work / "checkpoint.pt").exists() and (work / "train_log.jsonl").exists()
    return out, argv, work


def resumed_steps(out: Path) -> list[int]:
    """The steps the committed training log says it resumed at."""
    records = [json.loads(x) for x in (out / "train" / "train_log.jsonl").read_text().splitlines()]
    return [r["step"] for r in records if str(r.get("event", "")).startswith("resumed at step")]


def rerun(helpers, argv):
    """The killed command run again: it must finish (exit 0)."""
    res = helpers.run_main(argv)
    assert res.code == 0, res.err[-3000:]
    return res


def assert_resumed_and_finished(res, out: Path, step: int) -> None:
    """The rerun resumed from the checkpoint of `step`, logged that resume only, and trained to the end."""
    assert f"resumed from checkpoint at step {step}" in res.out and resumed_steps(out) == [step]
    assert json.loads((out / "train" / "train.json").read_text())["steps"] == ITERS


def test_torn_last_log_line_does_not_stop_the_resume(killed, helpers):
    """The training log's last line cut in half (a record written partly): the resume drops it, says
    so, continues from the last checkpoint and finishes; before, json.loads failed on every resume."""
    out, argv, work = killed
    log = work / "train_log.jsonl"
    full = log.read_text()
    log.write_text(full + full.splitlines()[-1][:17])  # a record cut short, no newline
    res = rerun(helpers, argv)
    assert "train_log.jsonl: its last line" in res.out and "dropped" in res.out
    assert_resumed_and_finished(res, out, LAST)


def test_torn_checkpoint_falls_back_to_the_previous_one(killed, helpers):
    """The last checkpoint cut short: the resume names it as unusable and resumes from the one before
    it (step 10), then finishes; before, training silently started over from step 0."""
    out, argv, work = killed
    ckpt = work / "checkpoint.pt"
    assert (work / "checkpoint.prev.pt").exists()  # kept when the step-20 checkpoint replaced it
    data = ckpt.read_bytes()
    ckpt.write_bytes(data[: len(data) // 2])
    res = rerun(helpers, argv)
    assert "checkpoint checkpoint.pt: unreadable" in res.out and "not used" in res.out
    assert_resumed_and_finished(res, out, PREVIOUS)


def test_every_checkpoint_torn_starts_over_with_a_message(killed, helpers):
    """Both checkpoints damaged: the run says neither is usable and that training starts over, and
    finishes from step 0 (no crash, no record of the killed run kept in the log)."""
    out, argv, work = killed
    for name in ("checkpoint.pt", "checkpoint.prev.pt"):
        (work / name).write_bytes(b"\x00" * 64)
    res = rerun(helpers, argv)
    assert "checkpoint checkpoint.pt: unreadable" in res.out and "checkpoint checkpoint.prev.pt: unreadable" in res.out
    assert "no usable checkpoint: training starts over from step 0" in res.out
    assert resumed_steps(out) == []
    records = [json.loads(x) for x in (out / "train" / "train_log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records if "loss" in r] == list(range(5, ITERS + 1, 5))
