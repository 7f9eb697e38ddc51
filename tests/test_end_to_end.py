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

from pipeline.video import probe_video
from rtrf.model import load_model

ALL_POSED = ["ingest", "frame", "views", "train", "evaluate", "mesh", "video", "report"]
SECTIONS = ["capture", "cameras", "error-against-time", "held-out-views", "mesh", "videos", "stages", "left-out"]


def main_argv(cap: Path, out: Path) -> list[str]:
    # batch_rays and video.max_side only keep the run short on 2 shared CPU cores (about half the
    # time of the fast preset's 1024 rays and 96-pixel video); every stage still runs for real.
    return ["run", str(cap), "--out", str(out), "--preset", "fast", "--views", "6", "--set", "train.iters=60",
            "--set", "mesh.resolution=32", "--set", "video.frames=8", "--set", "train.batch_rays=256",
            "--set", "video.max_side=48"]


# Tiny training for the runs whose point is not the field itself: no grid upsampling or occupancy
# updates (each costs seconds on a CPU), few rays with few samples, learning rates high enough that
# the density forms a surface within 20 steps, a coarse mesh, a two-frame low-resolution video.
TINY = ["--set", "train.batch_rays=256", "--set", "train.max_samples=24", "--set", "train.upsample_at=[]",
        "--set", "train.occupancy_at=[]", "--set", "train.voxels_init=13824", "--set", "train.voxels_final=13824",
        "--set", "train.lr_grid=0.1", "--set", "train.lr_net=0.01", "--set", "train.eval_views=1",
        "--set", "train.max_side=48", "--set", "mesh.resolution=16", "--set", "video.frames=2",
        "--set", "video.max_side=32", "--set", "video.depth=false"]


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
    assert m["mean"]["psnr"] == pytest.approx(sum(v["psnr"] for v in m["views"]) / 4)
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
    assert re.search(r"\[mesh\] colours: [\d.]+% of the vertices from the 6 training photos that see them", e2e["res"].out)
    # and move the vertices they see to where they agree
    refined = json.loads((e2e["out"] / "mesh" / "mesh.json").read_text())["refined"]
    assert 0 < refined["moved"] <= counts["from_photos"] and 0 < refined["median_offset"] <= refined["max_offset"]
    assert re.search(r"\[mesh\] refinement: [\d.]+% of the vertices moved along their normals", e2e["res"].out)
    # and the finished mesh is checked against the held-out photos
    check = json.loads((e2e["out"] / "mesh" / "mesh.json").read_text())["heldout_check"]
    heldout = json.loads((e2e["out"] / "views" / "views.json").read_text())["heldout_index"]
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


def test_refine_and_smooth_off_rerun_only_the_mesh_and_leave_the_marching_cubes_vertices(e2e, tmp_path, capsys,
                                                                                          helpers):
    """`--set mesh.refine=0 --set mesh.smooth=0` re-runs mesh (and report) only; the faces are the
    same, the vertices are where marching cubes put them (others than the default's), and neither
    the log nor mesh.json mentions a refinement or smoothing."""
    import trimesh
    from pipeline.cli import main

    out = copy_out(e2e["out"], tmp_path / "out")
    code = main(main_argv(e2e["cap"], out) + ["--set", "mesh.refine=0", "--set", "mesh.smooth=0"])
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
