"""End to end through `pipeline.cli.main`, small enough for CI on 2 CPU cores.

One session run on a 16-view Blender-layout capture (no structure from motion) feeds most checks;
the reruns work on copies of its output folder so the checks do not depend on their order. A
second, tiny run is interrupted during training and resumed; a photos-layout run goes through
structure from motion.
"""

from __future__ import annotations

import errno
import json
import math
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import TINY_SETS, as_sets, fast_run_argv

from pipeline.video import probe_video
from rtrf.model import load_model

ALL_POSED = ["ingest", "frame", "views", "train", "evaluate", "mesh", "video", "report"]
SECTIONS = ["capture", "cameras", "error-against-time", "held-out-views", "mesh", "videos", "stages", "left-out"]


def main_argv(cap: Path, out: Path) -> list[str]:
    # batch_rays and video.max_side only keep the run short on 2 shared CPU cores (about half the
    # time of the fast preset's 1024 rays and 96-pixel video); every stage still runs for real.
    return [
        "run",
        str(cap),
        "--out",
        str(out),
        "--preset",
        "fast",
        "--views",
        "6",
        "--set",
        "train.iters=60",
        "--set",
        "mesh.resolution=32",
        "--set",
        "video.frames=8",
        "--set",
        "train.batch_rays=256",
        "--set",
        "video.max_side=48",
    ]


TINY = as_sets(*TINY_SETS)


@pytest.fixture(scope="session")
def e2e(blender_capture, tmp_path_factory, helpers):
    """The main run: Blender capture, fast preset, 6 views, 60 steps."""
    out = tmp_path_factory.mktemp("e2e") / "out"
    res = helpers.run_main(main_argv(blender_capture, out))
    return {"out": out, "res": res, "cap": blender_capture}


def copy_out(src: Path, dst: Path) -> Path:
    """A copy of an output folder (cache entries, links, state): reruns there leave `src` alone."""
    shutil.copytree(src, dst, symlinks=True)
    return dst


def test_run_exits_zero_and_runs_every_stage(e2e, helpers):
    """The first run exits 0 and runs each stage of a posed dataset once, with no structure from motion."""
    res = e2e["res"]
    assert res.code == 0, res.err[-3000:]
    acts = helpers.stage_actions(res.out)
    assert list(acts) == ALL_POSED
    assert all(a == ("ran", "no cache entry") for a in acts.values())
    assert "no structure from motion" in res.out
    train = json.loads((e2e["out"] / "train" / "train.json").read_text())
    assert train["steps"] == 60 and train["stopped_by"] == "steps"
    # both limits are announced, and the one that ended training is named
    assert "60 steps or 1080 s of training, whichever comes first" in res.out
    assert "60 steps in" in res.out and "(ended by the 60-step limit)" in res.out
    assert "depth loss: none, the input has no sparse points of structure from motion in the box" in train["left_out"]
    # masked images trained over random colours: the plan leaves the distortion loss out and says why
    assert any(x.startswith("distortion loss: none, the masked images") for x in train["left_out"])
    # 6 views, more than train.sparse_views: the mixing MLP's o0 stays in the density, and the plan says why
    assert "the mixing MLP's density: 6 training views, more than train.sparse_views (4)" in " ".join(train["kept"])


def test_metrics_per_heldout_view(e2e):
    """metrics.json: a finite mean PSNR (and SSIM in [0, 1]); one entry per held-out view (the
    capture's 4-view test split); each view's render is saved as renders/r_<n>.png under the
    source image's stem."""
    out = e2e["out"]
    m = json.loads((out / "evaluate" / "metrics.json").read_text())
    views = json.loads((out / "views" / "views.json").read_text())
    test_split = json.loads((e2e["cap"] / "transforms_test.json").read_text())["frames"]
    assert math.isfinite(m["mean"]["psnr"]) and 0 <= m["mean"]["ssim"] <= 1
    assert m["n_views"] == len(m["views"]) == len(views["heldout"]) == len(test_split) == 4
    assert [v["name"] for v in m["views"]] == views["heldout"]
    stems = sorted(Path(f["file_path"]).name for f in test_split)
    assert sorted(Path(v["file"]).stem for v in m["views"]) == stems
    for v in m["views"]:
        assert re.fullmatch(r"renders/r_\d+\.png", v["file"])
        assert (out / "evaluate" / v["file"]).is_file()
        assert math.isfinite(v["psnr"])
    assert m["mean"]["psnr"] == pytest.approx(sum(v["psnr"] for v in m["views"]) / 4)  # the same float64 mean
    assert not set(views["train"]) & set(views["heldout"])


def test_mesh_has_vertex_colours(e2e):
    """mesh.ply loads with trimesh, has faces, and carries per-vertex colours (not the loader's
    default grey)."""
    import trimesh

    mesh = trimesh.load(e2e["out"] / "mesh" / "mesh.ply", process=False)
    assert len(mesh.vertices) > 0 and len(mesh.faces) > 0
    assert mesh.visual.kind == "vertex"
    colors = np.asarray(mesh.visual.vertex_colors)
    assert colors.shape == (len(mesh.vertices), 4)
    assert not (colors[:, :3] == 102).all()
    assert (e2e["out"] / "mesh" / "mesh.glb").is_file()
    # by default the training photos colour what they see, the field the rest
    counts = json.loads((e2e["out"] / "mesh" / "mesh.json").read_text())["colors"]
    assert counts["from_photos"] + counts["from_field"] == len(mesh.vertices) and counts["from_photos"] > 0
    assert re.search(
        r"\[mesh\] colours: [\d.]+% of the vertices from the 6 training photos that see them", e2e["res"].out
    )
    # and move the vertices they see to where they agree
    refined = json.loads((e2e["out"] / "mesh" / "mesh.json").read_text())["refined"]
    assert 0 < refined["moved"] <= counts["from_photos"] and 0 < refined["median_offset"] <= refined["max_offset"]
    assert re.search(r"\[mesh\] refinement: [\d.]+% of the vertices moved along their normals", e2e["res"].out)
    # and the finished mesh is checked against the held-out photos
    check = json.loads((e2e["out"] / "mesh" / "mesh.json").read_text())["heldout_check"]
    heldout = json.loads((e2e["out"] / "views" / "views.json").read_text())["heldout_index"]
    # a mean colour error below half the range: a requirement that the colours are the scene's
    assert check["views"] == heldout and check["pairs"] > 0 and 0 < check["mean_abs_error"] < 0.5
    assert re.search(r"\[mesh\] check: the mesh's colours differ from 4 held-out photos by 0\.\d{3}", e2e["res"].out)


def test_field_colors_rerun_only_the_mesh(e2e, tmp_path, capsys, helpers):
    """`--set mesh.colors=field` re-runs mesh (and report, downstream) and nothing else, on the same
    geometry: every vertex coloured by the field, and the colours differ from the photos'."""
    import trimesh

    from pipeline.cli import main

    out = copy_out(e2e["out"], tmp_path / "out")
    code = main(main_argv(e2e["cap"], out) + ["--set", "mesh.colors=field"])
    text = capsys.readouterr().out
    acts = helpers.stage_actions(text)
    assert code == 0
    assert "[mesh] colours: from the field for every vertex (mesh.colors=field)" in text
    assert {k for k, v in acts.items() if v[0] == "ran"} == {"mesh", "report"}
    assert "params.colors: photos -> field" in acts["mesh"][1]
    before = trimesh.load(e2e["out"] / "mesh" / "mesh.ply", process=False)
    after = trimesh.load(out / "mesh" / "mesh.ply", process=False)
    np.testing.assert_array_equal(after.vertices, before.vertices)
    assert not np.array_equal(after.visual.vertex_colors, before.visual.vertex_colors)
    counts = json.loads((out / "mesh" / "mesh.json").read_text())["colors"]
    assert counts == {"from_photos": 0, "from_field": len(after.vertices)}


def test_refine_and_smooth_off_rerun_only_the_mesh_and_leave_the_marching_cubes_vertices(
    e2e, tmp_path, capsys, helpers
):
    """`--set mesh.refine=0 --set mesh.smooth=0` re-runs mesh (and report) only; the faces are the
    same, the vertices are where marching cubes put them (others than the default's), and neither
    the log nor mesh.json mentions a refinement or smoothing."""
    import trimesh

    from pipeline.cli import main

    out = copy_out(e2e["out"], tmp_path / "out")
    code = main(main_argv(e2e["cap"], out) + as_sets("mesh.refine=0", "mesh.smooth=0"))
    text = capsys.readouterr().out
    acts = helpers.stage_actions(text)
    assert code == 0 and {k for k, v in acts.items() if v[0] == "ran"} == {"mesh", "report"}
    assert "[mesh] refinement" not in text and "[mesh] smoothing" not in text
    assert "[mesh] smoothing: 3 Taubin passes" in e2e["res"].out
    assert json.loads((out / "mesh" / "mesh.json").read_text())["refined"] is None
    before = trimesh.load(e2e["out"] / "mesh" / "mesh.ply", process=False)
    after = trimesh.load(out / "mesh" / "mesh.ply", process=False)
    np.testing.assert_array_equal(after.faces, before.faces)
    assert not np.allclose(after.vertices, before.vertices)


def test_video_exists_with_the_requested_frames(e2e):
    """turntable.mp4 and flythrough.mp4 exist, are H.264 yuv420p and have the 8 frames asked for at
    the preset's fps; the Blender capture ships no render path, so there is no trajectory.mp4 and the
    log says so."""
    for name in ("turntable.mp4", "flythrough.mp4"):
        info = probe_video(e2e["out"] / "video" / name)
        assert info["codec"] == "h264" and info["pix_fmt"] == "yuv420p"
        assert info["frames"] == 8 and info["fps"] == pytest.approx(24)  # ffprobe's 24/1: exact
    assert not (e2e["out"] / "video" / "trajectory.mp4").exists()
    assert "no trajectory.mp4" in e2e["res"].out


def test_report_is_complete_and_self_contained(e2e):
    """report.html holds every section id and loads no external resource."""
    page = (e2e["out"] / "report" / "report.html").read_text()
    for s in SECTIONS:
        assert f'<section id="{s}">' in page, s
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", page)
    assert "url(http" not in page and "<script src" not in page and "<link" not in page
    # every video embedded: turntable, its depth and the fly-through (a Blender capture has no trajectory)
    assert page.count('src="data:video/mp4;base64,') == 3


def test_effective_config_written(e2e):
    """OUT/config.yaml holds the effective configuration, --set overrides included."""
    import yaml

    cfg = yaml.safe_load((e2e["out"] / "config.yaml").read_text())
    assert cfg["train"]["iters"] == 60 and cfg["mesh"]["resolution"] == 32 and cfg["video"]["frames"] == 8
    assert cfg["views"]["count"] == 6


def test_second_identical_run_reuses_every_stage(e2e, capsys, helpers):
    """Running the same command again reuses every stage (printed `reused`, nothing `running`) and
    the summary shows no stage as ran."""
    from pipeline.cli import main

    assert e2e["res"].code == 0
    code = main(main_argv(e2e["cap"], e2e["out"]))
    out = capsys.readouterr().out
    assert code == 0
    acts = helpers.stage_actions(out)
    assert list(acts) == ALL_POSED and all(a[0] == "reused" for a in acts.values())
    assert "running:" not in out
    summary = out.split("summary:")[1]
    assert len(re.findall(r"^\s+\w+\s+reused\s", summary, re.M)) == len(ALL_POSED)


def test_status_after_the_run(e2e, tmp_path, capsys):
    """`status OUT` lists every stage of the run as done (poses: missing, a posed dataset has none);
    after a file of the video entry is deleted, video shows as stale with the missing file named."""
    from pipeline.cli import main

    def status(out):
        assert main(["status", str(out)]) == 0
        rows = [line.split(None, 2) for line in capsys.readouterr().out.splitlines()[1:] if line.strip()]
        return {r[0]: r[1:] for r in rows}

    rows = status(e2e["out"])
    assert all(rows[s][0] == "done" for s in ALL_POSED)
    assert rows["poses"] == ["missing"]
    out = copy_out(e2e["out"], tmp_path / "out")
    (out / "video" / "turntable.mp4").unlink()
    rows = status(out)
    assert rows["video"][0] == "stale" and "file turntable.mp4 missing" in rows["video"][1]
    assert all(rows[s][0] == "done" for s in ALL_POSED if s != "video")


def test_video_param_change_reruns_only_video_and_report(e2e, tmp_path, capsys, helpers):
    """`--set video.fps=12` re-runs video (the reason names video's fps, 24 -> 12) and report (its
    input changed) and reuses every other stage; the new video plays at 12 fps."""
    from pipeline.cli import main

    out = copy_out(e2e["out"], tmp_path / "out")
    code = main(main_argv(e2e["cap"], out) + ["--set", "video.fps=12"])
    text = capsys.readouterr().out
    assert code == 0
    acts = helpers.stage_actions(text)
    assert {k for k, v in acts.items() if v[0] == "ran"} == {"video", "report"}
    assert {k for k, v in acts.items() if v[0] == "reused"} == set(ALL_POSED) - {"video", "report"}
    assert "params.fps: 24 -> 12" in acts["video"][1]
    assert "inputs.video" in acts["report"][1]
    assert probe_video(out / "video" / "turntable.mp4")["fps"] == pytest.approx(12)


def test_deleted_file_in_cache_entry_reruns_that_stage(e2e, tmp_path, capsys, helpers):
    """Deleting a file inside the mesh stage's cache entry re-runs mesh (reason names the file) and
    nothing upstream or beside it; report, downstream, is reused exactly when the rebuilt mesh
    files are byte-identical to the old ones, run times aside (its input digest is then unchanged)."""
    from pipeline.cli import main

    out = copy_out(e2e["out"], tmp_path / "out")
    old_files = json.loads((out / "mesh" / "manifest.json").read_text())["files"]
    (out / "mesh" / "mesh.json").unlink()
    code = main(main_argv(e2e["cap"], out))
    acts = helpers.stage_actions(capsys.readouterr().out)
    assert code == 0
    assert acts["mesh"] == ("ran", "cache entry invalid: file mesh.json missing")
    assert all(acts[s][0] == "reused" for s in ALL_POSED if s not in ("mesh", "report"))
    new_files = json.loads((out / "mesh" / "manifest.json").read_text())["files"]

    def content(files):  # run times (timings.json) are not part of an entry's content digest
        return {k: v for k, v in files.items() if k != "timings.json"}

    assert acts["report"][0] == ("reused" if content(new_files) == content(old_files) else "ran")
    assert (out / "mesh" / "mesh.json").is_file()


def test_rebuilt_identical_mesh_reuses_report(e2e, tmp_path, capsys, helpers):
    """After a file of the mesh entry is deleted and the mesh rebuilt from the same trained field,
    the mesh files are the same, so report (downstream) is reused."""
    from pipeline.cli import main

    out = copy_out(e2e["out"], tmp_path / "out")
    (out / "mesh" / "mesh.ply").unlink()
    assert main(main_argv(e2e["cap"], out)) == 0
    acts = helpers.stage_actions(capsys.readouterr().out)
    assert acts["mesh"][0] == "ran"
    assert acts["report"][0] == "reused"


def test_outputs_mesh_on_a_fresh_folder_runs_no_video(blender_capture, tmp_path, helpers):
    """`--outputs mesh` on a fresh output folder runs exactly what the mesh needs (ingest, frame,
    views, train, mesh): no video, evaluate or report stage runs and none has a cache entry."""
    out = tmp_path / "out"
    # 60 steps, not 20: at these 4 views the density is the planes' sum alone (train.sparse_views),
    # which after 20 tiny steps has no surface for the mesh yet
    res = helpers.run_main(fast_run_argv(blender_capture, out, "mesh", "train.iters=60") + TINY)
    assert res.code == 0, res.err[-3000:]
    assert list(helpers.stage_actions(res.out)) == ["ingest", "frame", "views", "train", "mesh"]
    assert (out / "mesh" / "mesh.ply").is_file()
    for s in ("video", "evaluate", "report"):
        assert not (out / s).exists() and not (out / "cache" / s).exists()


def test_outputs_video_after_a_full_run_lists_no_mesh(e2e, tmp_path, capsys, helpers):
    """`--outputs video` in the folder of a full run reuses what the videos need, runs no mesh,
    evaluate or report stage, and its summary lists the videos only, not the earlier run's mesh."""
    from pipeline.cli import main

    out = copy_out(e2e["out"], tmp_path / "out")
    assert main(main_argv(e2e["cap"], out) + ["--outputs", "video"]) == 0
    printed = capsys.readouterr().out
    acts = helpers.stage_actions(printed)
    assert "video" in acts and not {"mesh", "evaluate", "report"} & set(acts)
    listed = re.findall(r"^\s+output: (\S+)$", printed.split("summary:")[1], re.M)
    assert listed and all("/video/" in f for f in listed)
    assert (out / "mesh" / "mesh.ply").is_file()  # the earlier run's mesh stays


def _cache_snapshot(out: Path) -> dict[str, str]:
    """Every committed file of the cache (relative path -> sha256) and where each stage link points."""
    import hashlib

    snap = {
        str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted((out / "cache").rglob("*"))
        if p.is_file() and ".work" not in p.parts
    }
    snap.update({f"link:{p.name}": os.readlink(p) for p in out.iterdir() if p.is_symlink()})
    return snap


FAILURES = {
    "ctrl-c": (KeyboardInterrupt, 130, "interrupted"),
    "disk-full": (lambda: OSError(errno.ENOSPC, "No space left on device", "out.bin"), 2, "disk is full"),
}


@pytest.mark.parametrize("failure", sorted(FAILURES))
@pytest.mark.parametrize("stage", ["ingest", "frame", "views", "train", "evaluate", "mesh", "video", "report"])
def test_failure_during_each_stage_keeps_the_previous_entry(e2e, tmp_path, monkeypatch, helpers, stage, failure):
    """Ctrl-C (KeyboardInterrupt) or a full disk (ENOSPC) in the middle of a stage's writing, when the
    stage re-runs over a good cache: the run exits non-zero with a message (130 and "interrupted", or
    2 and "disk is full" naming the stage), the half-written file is gone, nothing in cache/.tmp, and
    every committed cache file and stage link is exactly as before, and state.json still names the old
    entry of every stage (the failed stage's record untouched)."""
    import pipeline.stages as stages_mod

    make_error, code, message = FAILURES[failure]
    out = copy_out(e2e["out"], tmp_path / "out")
    before, state_before = _cache_snapshot(out), json.loads((out / "state.json").read_text())
    real_build = stages_mod.build_stages

    def failing_build(plan):
        built = real_build(plan)
        for s in built:
            if s.name == stage:

                def run(ctx):
                    (ctx.out / "half-written.bin").write_bytes(b"\0" * 1000)
                    raise make_error()

                s.run = run
        return built

    monkeypatch.setattr(stages_mod, "build_stages", failing_build)
    res = helpers.run_main(main_argv(e2e["cap"], out) + ["--force", stage])
    assert res.code == code, res.err[-2000:]
    assert message in res.err
    if failure == "disk-full":
        assert f"{stage}: the disk is full" in res.err and "free space" in res.err
    assert not list(out.rglob("half-written.bin"))
    assert not list((out / "cache" / ".tmp").glob("*")) if (out / "cache" / ".tmp").exists() else True
    assert _cache_snapshot(out) == before
    state = json.loads((out / "state.json").read_text())  # readable, and every stage at its old entry
    assert state[stage] == state_before[stage]
    assert {k: (v["key"], v["entry"]) for k, v in state.items()} == {
        k: (v["key"], v["entry"]) for k, v in state_before.items()
    }


ITERS, CHECKPOINT_EVERY, KILL_AT = 30, 10, 15
RESUME_AT = KILL_AT - KILL_AT % CHECKPOINT_EVERY  # the last checkpoint before the kill


@pytest.fixture(scope="session")
def resumed(blender_capture, tmp_path_factory, helpers):
    """A training run (30 steps, checkpoint every 10) killed after step 15 by a KeyboardInterrupt
    raised inside the Trainer (as Ctrl-C would), then the same command run again."""
    out = tmp_path_factory.mktemp("resume") / "out"
    sets = (f"train.iters={ITERS}", f"train.checkpoint_every={CHECKPOINT_EVERY}", "train.log_every=5")
    argv = fast_run_argv(blender_capture, out, "train", *sets) + TINY
    first = helpers.run_killed_at(argv, KILL_AT)
    after_kill = {
        "work": sorted(p.name for p in (out / "cache" / ".work").glob("train-*/*")),
        "train_entries": sorted((out / "cache" / "train").glob("*/manifest.json")),
        "tmp": sorted((out / "cache" / ".tmp").glob("*")) if (out / "cache" / ".tmp").exists() else [],
    }
    second = helpers.run_main(argv)
    return {"out": out, "argv": argv, "first": first, "second": second, "after_kill": after_kill}


def test_kill_during_training_leaves_a_checkpoint_and_no_entry(resumed):
    """The interrupted run exits 130 with the "interrupted" message; train has no cache entry and
    nothing in cache/.tmp, but its work folder holds the checkpoint (and the log so far)."""
    first, ak = resumed["first"], resumed["after_kill"]
    assert first.code == 130
    assert "interrupted" in first.err
    assert ak["train_entries"] == [] and ak["tmp"] == []
    assert "checkpoint.pt" in ak["work"] and "train_log.jsonl" in ak["work"]


def test_rerun_resumes_from_the_checkpoint(resumed, helpers):
    """The second run resumes: its training log has the event "resumed at step K" with K = 10 (the
    last checkpoint before the kill after step 15, so 0 < K < iters); the killed run's records up to
    K are kept, those after it continue from K, and training ends at exactly train.iters = 30 steps."""
    second, out = resumed["second"], resumed["out"]
    assert second.code == 0, second.err[-3000:]
    assert helpers.stage_actions(second.out)["train"][0] == "ran"
    records = [json.loads(line) for line in (out / "train" / "train_log.jsonl").read_text().splitlines()]
    resumed_at = [
        int(m.group(1))
        for r in records
        if "event" in r
        for m in [re.fullmatch(r"resumed at step (\d+)", r["event"])]
        if m
    ]
    assert resumed_at == [RESUME_AT] and 0 < RESUME_AT < ITERS
    k = next(i for i, r in enumerate(records) if r.get("event") == f"resumed at step {RESUME_AT}")
    before = [r["step"] for r in records[:k] if "loss" in r]
    after = [r["step"] for r in records[k + 1 :] if "loss" in r]
    assert before == list(range(5, RESUME_AT + 1, 5))  # the killed run's log up to its checkpoint is kept
    assert after == list(range(RESUME_AT + 5, ITERS + 1, 5))  # ... and continues from the checkpoint
    assert records[k]["step"] == RESUME_AT
    assert json.loads((out / "train" / "train.json").read_text())["steps"] == ITERS
    assert f"resumed from checkpoint at step {RESUME_AT}" in second.out
    assert not list((out / "cache" / ".work").glob("train-*"))  # the work folder goes once committed


def test_resumed_run_ends_where_the_uninterrupted_run_ends(resumed, tmp_path, helpers):
    """The same command run without the kill (same seed) ends with the same model: every parameter
    within 1e-5 of the resumed run's, and the held-out PSNR of the log subset within 0.1 dB (issue 4's
    resume criterion; with an exact resume the difference is rounding only)."""
    out = tmp_path / "straight"
    argv = [str(a) for a in resumed["argv"]]
    argv[argv.index("--out") + 1] = str(out)
    assert helpers.run_main(argv).code == 0
    straight, _ = load_model(out / "train" / "model.pt")
    again, _ = load_model(resumed["out"] / "train" / "model.pt")
    assert straight.resolution == again.resolution
    sa, sb = straight.state_dict(), again.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        # float32 training replayed from the checkpoint: threaded-reduction rounding (~1e-7 relative a
        # step) through Adam's steps (lr <= 0.02) stays far below 1e-5; 0.1 dB is issue 4's criterion
        assert torch.allclose(sa[k].float(), sb[k].float(), atol=1e-5), k
    pa = json.loads((out / "train" / "train.json").read_text())["final_heldout_psnr"]
    pb = json.loads((resumed["out"] / "train" / "train.json").read_text())["final_heldout_psnr"]
    assert pa is not None and abs(pa - pb) < 0.1


def test_resumed_log_has_each_step_once_and_time_increasing(resumed):
    """After a resume the training log (what the report plots as error against time) holds each
    step at most once, in increasing order, with non-decreasing wall time."""
    out = resumed["out"]
    records = [json.loads(line) for line in (out / "train" / "train_log.jsonl").read_text().splitlines()]
    steps = [r["step"] for r in records if "loss" in r]
    walls = [r["wall_s"] for r in records if "loss" in r]
    assert steps == sorted(set(steps))
    assert walls == sorted(walls)


@pytest.fixture(scope="session")
def photos_run(tmp_path_factory, helpers):
    """A 12-photo capture (200x150, photos layout: structure from motion runs), fast preset, 6 views."""
    from examples.procedural import make_capture

    root = tmp_path_factory.mktemp("photos")
    cap = make_capture(root / "capture", n_views=12, width=200, height=150)
    out = root / "out"
    res = helpers.run_main(
        ["run", str(cap / "images"), "--out", str(out), "--preset", "fast", "--views", "6", "--set", "train.iters=20"]
        + TINY
    )
    return {"out": out, "res": res}


def test_photos_end_to_end_with_sfm(photos_run, helpers):
    """Photos: structure from motion registers at least 11 of the 12 photos (in well under 60 s),
    and the run completes through the report, with 6 training and the rest held out."""
    res, out = photos_run["res"], photos_run["out"]
    assert res.code == 0, res.err[-3000:]
    acts = helpers.stage_actions(res.out)
    assert list(acts) == ["ingest", "poses", "frame", "views", "train", "evaluate", "mesh", "video", "report"]
    poses = json.loads((out / "poses" / "poses.json").read_text())
    assert poses["total"] == 12 and poses["registered"] >= 11  # a requirement: at most one photo lost
    state = json.loads((out / "state.json").read_text())
    # a requirement: structure from motion of 12 small photos must not take minutes (a ladder that
    # retried every rung would)
    assert state["poses"]["seconds"] < 60, f"structure from motion took {state['poses']['seconds']} s"
    views = json.loads((out / "views" / "views.json").read_text())
    assert len(views["train"]) == 6 and len(views["heldout"]) == poses["registered"] - 6
    metrics = json.loads((out / "evaluate" / "metrics.json").read_text())
    assert metrics["n_views"] == len(views["heldout"]) and math.isfinite(metrics["mean"]["psnr"])
    page = (out / "report" / "report.html").read_text()
    assert f"registered <b>{poses['registered']} of 12</b>" in page
    # the tracks of structure from motion reach the depth loss: (camera, point) pairs that index the
    # registered cameras and the sparse points, a few per point
    obs, points = np.load(out / "frame" / "observations.npy"), np.load(out / "frame" / "points.npy")
    assert obs.shape[1] == 2 and len(obs) >= 2 * len(points) > 0
    assert obs[:, 0].max() < poses["registered"] and obs[:, 1].max() < len(points)
    assert "depth loss:" in res.out and "rays through the sparse points" in res.out
    assert not any(
        x.startswith("depth loss") for x in json.loads((out / "train" / "train.json").read_text())["left_out"]
    )
    # unmasked photos keep the distortion loss, and the log says why
    assert "kept: distortion loss: weight 0.05, the images are unmasked" in res.out


@pytest.mark.parametrize("run", ["e2e", "photos_run"])
def test_handoff_files_read_back_to_the_same_bytes(run, request, tmp_path):
    """Every file one stage hands another, read into its dataclass and written again, is the file
    the stage wrote, byte for byte (so the dataclasses lose nothing a reader could need)."""
    from pipeline.handoffs import (
        CamerasFile,
        Ingest,
        MeshSummary,
        Metrics,
        Poses,
        Scene,
        TrainSummary,
        VideoSummary,
        Views,
    )

    out = request.getfixturevalue(run)["out"]
    files = {
        ("ingest", Ingest),
        ("ingest", CamerasFile),
        ("poses", CamerasFile),
        ("poses", Poses),
        ("frame", Scene),
        ("views", Views),
        ("train", TrainSummary),
        ("evaluate", Metrics),
        ("mesh", MeshSummary),
        ("video", VideoSummary),
    }
    checked = []
    for stage, cls in sorted(files, key=lambda f: (f[0], f[1].__name__)):
        path = out / stage / cls.FILE
        if path.is_file():
            again = cls.load(path).save(tmp_path / f"{stage}-{cls.FILE}")
            assert again.read_bytes() == path.read_bytes(), f"{stage}/{cls.FILE}"
            checked.append(f"{stage}/{cls.FILE}")
    assert len(checked) >= 8, checked


def test_heldout_psnr_beats_the_best_constant_image_by_1_5_db(e2e):
    """A quality level, not finiteness: the held-out PSNR exceeds by 1.5 dB that of the best image
    carrying no scene at all, each held-out photo's own mean colour (its PSNR is -10 log10 of the
    photo's variance, computed here from the photos); 1.5 dB is an error of at most 71 % of that
    image's. A field that learned only the average colour, or nothing (a blank white render
    scores lower still), fails."""
    # The level is a requirement, not a measured figure: 1.5 dB above the constant image is an error
    # of at most 10^-0.15 = 71 % of that image's, which a field that learned where the scene's
    # colours lie meets and one that learned only their mean cannot.
    from pipeline.handoffs import Views
    from pipeline.stages.common import load_views
    from pipeline.stages.frame import load_scene

    out = e2e["out"]
    m = json.loads((out / "evaluate" / "metrics.json").read_text())
    scene, cams = load_scene(out / "frame")
    index = Views.load(out / "views").heldout_index[:: m["every"]]
    _, photos = load_views(scene, cams, out / "ingest", index, max(m["image_size"]), m["background"])
    constant = np.mean([-10 * np.log10(np.mean((p - p.mean((0, 1))) ** 2)) for p in photos])
    assert m["mean"]["psnr"] > constant + 1.5, (m["mean"]["psnr"], constant)


def _chroma_420(rgb: np.ndarray) -> np.ndarray:
    """`rgb` (H, W, 3) in 0..1 with its chroma averaged over 2x2 blocks, as yuv420p stores it
    (BT.601 YCbCr, the matrix ffmpeg uses for rgb24 <-> yuv420p by default); H and W even."""
    m = np.array([[0.299, 0.587, 0.114], [-0.168736, -0.331264, 0.5], [0.5, -0.418688, -0.081312]])
    ycc = rgb @ m.T
    h, w = rgb.shape[:2]
    c = ycc[..., 1:].reshape(h // 2, 2, w // 2, 2, 2).mean((1, 3))
    ycc[..., 1:] = np.repeat(np.repeat(c, 2, 0), 2, 1)
    return np.clip(ycc @ np.linalg.inv(m).T, 0, 1)


def test_decoded_video_frame_matches_a_render_of_its_camera(e2e):
    """The turntable MP4's first frame, decoded, against the trained model's render of the first
    turntable camera (rebuilt here as the video stage builds it). yuv420p loses what 2x2 chroma
    averaging loses, computed here from the render itself; H.264 at video.crf then quantises: the
    first frame is an I-frame, coded at a QP of at most the CRF, 18, whose quantiser step is
    0.625 * 2^(18/6) = 5 levels; a uniform quantiser errs by at most half a step per coefficient
    and the transform is orthonormal, so the mean absolute error stays within a step, 5/255, and
    8-bit YCbCr rounding adds at most one level each way: the bound is chroma + 7/255. The next
    turntable camera's render (45 degrees round) is farther off than that bound."""
    import imageio.v2 as imageio

    from pipeline.stages.common import load_trained
    from pipeline.stages.frame import load_scene
    from pipeline.stages.video import orbit_for
    from rtrf.camera_paths import push_outside_box

    out = e2e["out"]
    info = json.loads((out / "video" / "video.json").read_text())["paths"]["turntable"]
    scene, cams = load_scene(out / "frame")
    aabb = np.asarray(scene.aabb)
    path, meta = orbit_for(cams, aabb, info["frames"], 48)  # video.max_side=48, as main_argv sets
    path, _ = push_outside_box(path, aabb, margin=0.0)
    assert meta["size"] == info["size"]
    model, _ = load_trained(out / "train", torch.device("cpu"))
    render = np.clip(model.render_camera(path, 0)["rgb"], 0, 1)
    with imageio.get_reader(str(out / "video" / "turntable.mp4"), format="FFMPEG") as reader:
        decoded = reader.get_data(0).astype(np.float64) / 255
    assert decoded.shape == render.shape
    bound = np.abs(_chroma_420(render) - render).mean() + 7 / 255
    assert np.abs(decoded - render).mean() < bound
    other = np.clip(model.render_camera(path, 1)["rgb"], 0, 1)
    assert np.abs(decoded - other).mean() > bound
