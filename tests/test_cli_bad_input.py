"""Bad input on the command line: each case exits with code 2, prints one message (no traceback)
naming the file or key, and leaves nothing half-written in the cache.

Calls `pipeline.cli.main([...])` in-process; stdout/stderr through capsys.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pipeline.cli import main

FAST = ["--preset", "fast"]


def photo(path: Path, seed: int, size=(64, 48)) -> Path:
    rng = np.random.default_rng(seed)
    Image.fromarray(rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)).save(path, quality=90)
    return path


def assert_clean_failure(
    capsys, code, *needles, out: Path | None = None, stage: str | None = None, helpers=None
) -> str:
    """Exit code 2, an `error:` message on stderr holding every needle, no traceback; and, when
    given, no committed entry of `stage` and nothing left in cache/.tmp under `out`."""
    captured = capsys.readouterr()
    assert code == 2, captured.err
    err = captured.err
    assert "error: " in err
    assert "Traceback" not in err and "Traceback" not in captured.out
    for n in needles:
        assert str(n) in err, f"{n!r} not in {err!r}"
    if out is not None:
        assert helpers.tmp_leftovers(out) == []
        if stage is not None:
            assert helpers.committed_entries(out, stage) == []
    return err


def test_input_missing(tmp_path, capsys, helpers):
    """A missing INPUT names the path, says it does not exist, and creates no output folder."""
    missing, out = tmp_path / "no-such-folder", tmp_path / "out"
    code = main(["run", str(missing), "--out", str(out)] + FAST)
    assert_clean_failure(capsys, code, missing, "does not exist")
    assert not out.exists()


def test_input_is_a_file(tmp_path, capsys):
    """A file as INPUT names it and says to pass the folder."""
    f = photo(tmp_path / "one.jpg", 0)
    out = tmp_path / "out"
    code = main(["run", str(f), "--out", str(out)] + FAST)
    assert_clean_failure(capsys, code, f, "is a file")
    assert not out.exists()


def test_input_empty_folder(tmp_path, capsys, helpers):
    """An empty INPUT folder names the folder, says it is empty, and commits no ingest entry."""
    src, out = tmp_path / "empty", tmp_path / "out"
    src.mkdir()
    code = main(["run", str(src), "--out", str(out)] + FAST)
    assert_clean_failure(capsys, code, src, "empty", out=out, stage="ingest", helpers=helpers)


def test_fewer_than_three_images(tmp_path, capsys, helpers):
    """Two photos: the message names the folder, says 2 usable and that at least 3 are needed."""
    src, out = tmp_path / "two", tmp_path / "out"
    src.mkdir()
    for i in range(2):
        photo(src / f"p{i}.jpg", i)
    code = main(["run", str(src), "--out", str(out)] + FAST)
    assert_clean_failure(capsys, code, src, "2 usable", "at least 3", out=out, stage="ingest", helpers=helpers)


def test_only_corrupt_images(tmp_path, capsys, helpers):
    """Files named .jpg holding garbage are rejected as unreadable, each named in the message;
    nothing is committed."""
    src, out = tmp_path / "corrupt", tmp_path / "out"
    src.mkdir()
    rng = np.random.default_rng(0)
    names = [f"bad{i}.jpg" for i in range(4)]
    for i, n in enumerate(names):
        (src / n).write_bytes(rng.integers(0, 256, 2000 + i, dtype=np.uint8).tobytes())
    code = main(["run", str(src), "--out", str(out)] + FAST)
    err = assert_clean_failure(
        capsys, code, "0 usable", "4 rejected", "unreadable", out=out, stage="ingest", helpers=helpers
    )
    for n in names[:4]:
        assert n in err


def test_truncated_jpeg_is_rejected_not_crashing(tmp_path, capsys, helpers):
    """A JPEG cut in half is rejected as unreadable (named), the good photos are kept; with too few
    left the run stops cleanly."""
    src, out = tmp_path / "trunc", tmp_path / "out"
    src.mkdir()
    photo(src / "good0.jpg", 0)
    photo(src / "good1.jpg", 1)
    data = photo(tmp_path / "full.jpg", 2, size=(200, 150)).read_bytes()
    (src / "cut.jpg").write_bytes(data[: len(data) // 2])
    code = main(["run", str(src), "--out", str(out)] + FAST)
    assert_clean_failure(capsys, code, "cut.jpg", "2 usable", out=out, stage="ingest", helpers=helpers)


def test_mixed_folder_skips_and_lists_the_other_files(tmp_path, capsys, helpers):
    """Images mixed with other files: `--outputs ingest` succeeds, the non-image files are skipped and
    listed (in the printed log and in ingest.json), corrupt images are listed as rejected, and only
    the real photos are ingested."""
    src, out = tmp_path / "mixed", tmp_path / "out"
    src.mkdir()
    for i in range(4):
        photo(src / f"p{i}.jpg", i)
    photo(src / "p4.png", 4)
    (src / "notes.txt").write_text("camera settings")
    (src / "data.csv").write_text("a,b\n1,2\n")
    (src / "clip.mov").write_bytes(b"\x00" * 100)
    (src / "broken.jpg").write_bytes(b"not a jpeg at all")
    (src / ".hidden").write_text("x")
    code = main(["run", str(src), "--out", str(out), "--outputs", "ingest"] + FAST)
    captured = capsys.readouterr()
    assert code == 0, captured.err
    ingest = json.loads((out / "ingest" / "ingest.json").read_text())
    assert sorted(ingest["skipped_non_images"]) == ["clip.mov", "data.csv", "notes.txt"]
    assert [r["file"] for r in ingest["rejected"]] == ["broken.jpg"]
    assert sorted(im["source"] for im in ingest["images"]) == ["p0.jpg", "p1.jpg", "p2.jpg", "p3.jpg", "p4.png"]
    assert sorted(p.name for p in (out / "ingest" / "images").iterdir()) == [f"p{i}.jpg" for i in range(5)]
    skipped_line = next(line for line in captured.out.splitlines() if "skipped 3 non-image" in line)
    for n in ("clip.mov", "data.csv", "notes.txt"):
        assert n in skipped_line
    assert "rejected broken.jpg" in captured.out
    assert len(helpers.committed_entries(out, "ingest")) == 1
    assert helpers.committed_entries(out, "poses") == []  # --outputs ingest runs nothing after it


@pytest.mark.parametrize("views", ["1", "0", "11"])
def test_views_out_of_range(blender_capture, tmp_path, capsys, helpers, views):
    """`--views` below 2 or above the 10 training candidates of the Blender capture names --views,
    the number of candidates and the valid range; no views entry is committed."""
    out = tmp_path / "out"
    code = main(["run", str(blender_capture), "--out", str(out), "--views", views] + FAST)
    assert_clean_failure(
        capsys, code, f"--views {views}", "10 posed candidate views", "2..10", out=out, stage="views", helpers=helpers
    )
    assert helpers.committed_entries(out, "train") == []


def test_view_indices_out_of_range(blender_capture, tmp_path, capsys, helpers):
    """`--view-indices` with an index past the candidates names the bad index and the valid range."""
    out = tmp_path / "out"
    code = main(["run", str(blender_capture), "--out", str(out), "--view-indices", "0,3,99"] + FAST)
    assert_clean_failure(capsys, code, "--view-indices", "[99]", "0..9", out=out, stage="views", helpers=helpers)


def test_view_indices_not_integers(blender_capture, tmp_path, capsys):
    """`--view-indices a,b` is refused before anything runs, quoting the value."""
    out = tmp_path / "out"
    code = main(["run", str(blender_capture), "--out", str(out), "--view-indices", "1,x"] + FAST)
    assert_clean_failure(capsys, code, "--view-indices '1,x'", "integers")
    assert not out.exists()


def test_view_indices_twice(blender_capture, tmp_path, capsys, helpers):
    """`--view-indices 1,1` names the problem (a view listed twice); no views entry."""
    out = tmp_path / "out"
    code = main(["run", str(blender_capture), "--out", str(out), "--view-indices", "1,1,2"] + FAST)
    assert_clean_failure(capsys, code, "--view-indices", "twice", out=out, stage="views", helpers=helpers)


def test_views_not_a_number(blender_capture, tmp_path, capsys):
    """`--views ten` is refused by the argument parser (exit 2) naming --views."""
    with pytest.raises(SystemExit) as e:
        main(["run", str(blender_capture), "--out", str(tmp_path / "out"), "--views", "ten"])
    assert e.value.code == 2
    assert "--views" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_outputs_poses_on_a_posed_dataset_does_not_train(blender_capture, tmp_path, capsys, monkeypatch):
    """A posed dataset has no poses stage (its cameras come from ingest): `--outputs poses` must not
    run training and everything after it (either only ingest runs, or a clear error names 'poses')."""
    from pipeline import dag

    needed = []

    def fake_run(self, targets, force=frozenset(), **kwargs):
        needed.extend(self.needed(targets))
        return []

    monkeypatch.setattr(dag.Engine, "run", fake_run)
    code = main(["run", str(blender_capture), "--out", str(tmp_path / "out"), "--outputs", "poses"] + FAST)
    err = capsys.readouterr().err
    if code == 2:
        assert "poses" in err
    else:
        assert code == 0 and "train" not in needed, needed


def test_unknown_set_key(blender_capture, tmp_path, capsys):
    """An unknown `--set` key names the key and suggests the close one; nothing is written."""
    out = tmp_path / "out"
    code = main(["run", str(blender_capture), "--out", str(out), "--set", "train.itres=5"] + FAST)
    assert_clean_failure(capsys, code, "train.itres", "iters")
    assert not out.exists()


def test_wrong_type_set_value(blender_capture, tmp_path, capsys):
    """`--set train.iters=abc` names the key and the value."""
    out = tmp_path / "out"
    code = main(["run", str(blender_capture), "--out", str(out), "--set", "train.iters=abc"] + FAST)
    assert_clean_failure(capsys, code, "train.iters", "abc")
    assert not out.exists()


def test_out_is_an_existing_file(blender_capture, tmp_path, capsys):
    """`--out` naming an existing file is refused, naming it; the file is left untouched."""
    out = tmp_path / "results.txt"
    out.write_text("keep me")
    code = main(["run", str(blender_capture), "--out", str(out)] + FAST)
    assert_clean_failure(capsys, code, "--out", str(out), "is a file")
    assert out.read_text() == "keep me"


def test_out_with_the_users_files_is_refused_and_left_alone(blender_capture, tmp_path, capsys):
    """`--out` at a folder of the user's own (here a `report/` of theirs, whose name is a stage's) is
    refused before any stage runs, naming what it holds; every file stays as it was."""
    out = tmp_path / "mine"
    (out / "report").mkdir(parents=True)
    (out / "report" / "thesis.tex").write_text("keep me")
    code = main(["run", str(blender_capture), "--out", str(out)] + FAST)
    assert_clean_failure(capsys, code, "--out", str(out), "did not make", "report")
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*")) == ["report", "report/thesis.tex"]
    assert (out / "report" / "thesis.tex").read_text() == "keep me"


def test_a_real_folder_at_a_stage_link_is_never_removed(blender_capture, tmp_path, capsys, helpers):
    """In a folder this tool made, a user's folder where a stage link goes (OUT/ingest) stops the run
    before any stage runs, with a message; the folder and its file are kept, nothing is committed."""
    from pipeline.runs import claim_output_folder

    out = tmp_path / "out"
    claim_output_folder(out)
    (out / "ingest").mkdir()
    (out / "ingest" / "notes.txt").write_text("keep me")
    code = main(["run", str(blender_capture), "--out", str(out), "--outputs", "ingest"] + FAST)
    assert_clean_failure(
        capsys, code, str(out / "ingest"), "left as it is", "move it out", out=out, stage="ingest", helpers=helpers
    )
    assert (out / "ingest" / "notes.txt").read_text() == "keep me"


def test_empty_out_folder_and_a_second_run_are_accepted(blender_capture, tmp_path, capsys):
    """An empty folder is claimed (marked as this tool's), and the same folder takes a second run."""
    out = tmp_path / "empty"
    out.mkdir()
    assert main(["run", str(blender_capture), "--out", str(out), "--outputs", "ingest"] + FAST) == 0
    assert (out / ".rtrf-pipeline").is_file() and (out / "ingest").is_symlink()
    assert main(["run", str(blender_capture), "--out", str(out), "--outputs", "ingest"] + FAST) == 0


def test_unknown_preset(blender_capture, tmp_path, capsys):
    """An unknown preset names it and lists the valid presets."""
    out = tmp_path / "out"
    code = main(["run", str(blender_capture), "--out", str(out), "--preset", "turbo"])
    assert_clean_failure(capsys, code, "'turbo'", "rtrf", "fast", "rtrf-paper")
    assert not out.exists()


def test_config_file_not_yaml(blender_capture, tmp_path, capsys):
    """A --config file with broken YAML names the file."""
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("train:\n  iters: [1, 2\n mesh: {\n")
    out = tmp_path / "out"
    code = main(["run", str(blender_capture), "--out", str(out), "--config", str(cfg)])
    assert_clean_failure(capsys, code, str(cfg), "YAML")
    assert not out.exists()


def test_unknown_stage_in_outputs(blender_capture, tmp_path, capsys):
    """`--outputs` with a stage that does not exist names it and lists the stages."""
    out = tmp_path / "out"
    code = main(["run", str(blender_capture), "--out", str(out), "--outputs", "mesh,vidoe"] + FAST)
    assert_clean_failure(capsys, code, "'vidoe'", "video")


def test_status_without_a_run(tmp_path, capsys):
    """`status` on a folder no run wrote names the folder and the missing state.json."""
    code = main(["status", str(tmp_path)])
    assert_clean_failure(capsys, code, str(tmp_path), "state.json")


def test_second_run_on_a_locked_folder(blender_capture, tmp_path, capsys, helpers):
    """While another run holds OUT/.lock, `run` exits 2 with "another run" and commits nothing."""
    from pipeline.dag import OutputLock
    from pipeline.runs import claim_output_folder

    out = tmp_path / "out"
    claim_output_folder(out)
    with OutputLock(out):
        code = main(["run", str(blender_capture), "--out", str(out), "--outputs", "ingest"] + FAST)
    assert_clean_failure(capsys, code, "another run", out=out, stage="ingest", helpers=helpers)


def test_refused_second_run_leaves_config_yaml_alone(blender_capture, tmp_path, capsys):
    """A second run refused by the lock must not change anything in the folder the first run is
    writing, including the effective configuration OUT/config.yaml."""
    from pipeline.dag import OutputLock
    from pipeline.runs import claim_output_folder

    out = tmp_path / "out"
    claim_output_folder(out)
    (out / "config.yaml").write_text("seed: 0\n")
    with OutputLock(out):
        code = main(["run", str(blender_capture), "--out", str(out), "--outputs", "ingest", "--seed", "5"] + FAST)
    assert code == 2
    assert (out / "config.yaml").read_text() == "seed: 0\n"


def test_sfm_registering_too_few_images(tmp_path, capsys, helpers):
    """Four photos of unrelated random noise: structure from motion fails with a message saying how
    many registered (0 of 4), naming the photos that did not connect and what to try; no poses entry
    is committed (the ingest entry is complete and kept)."""
    src, out = tmp_path / "noise", tmp_path / "out"
    src.mkdir()
    names = [f"noise{i}.jpg" for i in range(4)]
    for i, n in enumerate(names):
        photo(src / n, 100 + i, size=(160, 120))
    code = main(["run", str(src), "--out", str(out), "--outputs", "poses"] + FAST)
    err = assert_clean_failure(
        capsys, code, "structure from motion failed", "0 of 4", "fix:", out=out, stage="poses", helpers=helpers
    )
    for n in names:
        assert n in err
    assert_says_what_was_tried(err)
    assert len(helpers.committed_entries(out, "ingest")) == 1


# ---------------------------------------------------------------------------------------------
# photo sets that structure from motion cannot (fully) use: other scenes, duplicates, mixed
# sizes, nothing to match. Small procedural captures; each run takes a few seconds.

LADDER = ("incremental", "sparse", "global")


def assert_says_what_was_tried(err: str) -> None:
    """The failure lists every rung of the ladder with why it failed, and the fix says what to
    change: more photos, more overlap, or a video."""
    for rung in LADDER:
        assert f"{rung}: " in err, f"rung {rung!r} not in {err!r}"
    hint = err.split("fix:", 1)[1]
    for n in ("more photos", "overlap", "video"):
        assert n in hint, f"{n!r} not in the fix {hint!r}"


def copy_photos(folder: Path, *groups: tuple[Path, list[int], str]) -> list[str]:
    """Copy view_<i>.jpg of each (images dir, indices, prefix) group into `folder` as
    <prefix><i:02d>.jpg; returns the new names in order."""
    folder.mkdir(parents=True, exist_ok=True)
    names = []
    for images, indices, prefix in groups:
        for i in indices:
            shutil.copyfile(images / f"view_{i:03d}.jpg", folder / f"{prefix}{i:02d}.jpg")
            names.append(f"{prefix}{i:02d}.jpg")
    return names


def poses_run(src: Path, out: Path, capsys) -> tuple[int, str, str]:
    """`run SRC --out OUT --outputs poses --preset fast`: (exit code, stdout, stderr)."""
    code = main(["run", str(src), "--out", str(out), "--outputs", "poses"] + FAST)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def assert_clean_rerun(out: Path, text: str, names: list[str], helpers) -> dict:
    """A rerun after a failure: exit 0 checked by the caller; ingest and poses ran (nothing of the
    failed run reused), one committed poses entry that OUT/poses links to, registering exactly
    `names`, and nothing left in cache/.tmp. Returns poses.json."""
    from rtrf.cameras import load_cameras_json

    actions = helpers.stage_actions(text)
    assert actions["ingest"][0] == "ran" and actions["poses"] == ("ran", "no cache entry"), actions
    entries = helpers.committed_entries(out, "poses")
    assert len(entries) == 1
    assert (out / "poses").resolve() == entries[0].parent.resolve()
    assert helpers.tmp_leftovers(out) == []
    report = json.loads((out / "poses" / "poses.json").read_text())
    assert report["registered"] == report["total"] == len(names) and report["unregistered"] == {}
    cam_names, _, _ = load_cameras_json(out / "poses" / "cameras.json")
    assert sorted(cam_names) == sorted(Path(n).stem for n in names)
    return report


@pytest.fixture(scope="module")
def two_scenes(tmp_path_factory) -> tuple[Path, Path]:
    """(images of scene A, images of scene B), 320x240 JPEGs.

    A: the procedural scene, 10 views 15 degrees apart on an arc (each overlaps its neighbours).
    B: a visibly different scene rendered by the same ray caster with other shapes (smaller slab,
    a big sphere, a thin box and a cylinder elsewhere) and another texture (the solid texture
    sampled at shifted points, channels swapped), 6 views 15 degrees apart on a jittered arc. A
    and B share no geometry and no texture, so no photo of one matches a photo of the other.
    """
    import examples.procedural as proc

    root = tmp_path_factory.mktemp("scenes")
    a = proc.make_capture(root / "a", n_views=10, width=320, height=240, arc_deg=135.0)
    other = (
        proc._Box((0.1, -0.2, -0.05), (1.0, 0.7, 0.05)),
        proc._Sphere((-0.4, 0.1, 0.35), 0.35),
        proc._Box((0.5, -0.3, 0.15), (0.15, 0.3, 0.15), yaw=math.radians(-20.0)),
        proc._Cylinder((0.3, 0.35), 0.12, 0.0, 0.5),
    )
    texture = proc._texture_xyz

    def other_texture(x, y, z):
        return texture(x + 7.31, y - 4.17, z + 2.93)[:, ::-1]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(proc, "_PRIMITIVES", other)
        mp.setattr(proc, "_texture_xyz", other_texture)
        b = proc.make_capture(root / "b", n_views=6, width=320, height=240, arc_deg=75.0, seed=3)
    return a / "images", b / "images"


@pytest.mark.parametrize("n_a, n_b", [(8, 4), (6, 6)])
def test_photos_of_two_scenes_fail_naming_both_groups(two_scenes, tmp_path, capsys, helpers, n_a, n_b):
    """Photos of two scenes where neither has the 80 % needed: exit 2; the message says how many
    registered together, names the photos of that group and, after it, the photos that did not
    connect to them (here the other scene's photos form a separate model of their own), and the fix says to remove photos of other scenes. No poses entry, nothing in cache/.tmp.
    Rerun with the other scene's photos removed: it works, ingest and poses run again (nothing of
    the failed run is reused) and every remaining photo registers."""
    a_dir, b_dir = two_scenes
    src, out = tmp_path / "photos", tmp_path / "out"
    a_names = copy_photos(src, (a_dir, list(range(n_a)), "a"))
    b_names = copy_photos(src, (b_dir, list(range(n_b)), "b"))
    code, _, err = poses_run(src, out, capsys)
    assert code == 2, err
    assert "Traceback" not in err
    assert helpers.tmp_leftovers(out) == [] and helpers.committed_entries(out, "poses") == []
    assert len(helpers.committed_entries(out, "ingest")) == 1
    assert "structure from motion failed" in err and f"{max(n_a, n_b)} of {n_a + n_b} photos" in err
    assert "remove photos of other scenes" in err
    assert_says_what_was_tried(err)
    together = err.split("Registered together: ", 1)[1].split(". ", 1)
    assert sorted(together[0].split(", ")) in (sorted(a_names), sorted(b_names)), together[0]
    kept = a_names if together[0].startswith("a") else b_names
    left = b_names if kept is a_names else a_names
    not_connected = together[1].split("fix:")[0]
    assert not_connected.startswith("Did not connect"), not_connected  # as a separate model or one by one
    for n in left:
        assert n in not_connected
    # the fix: keep one scene
    for n in left:
        (src / n).unlink()
    code, text, err = poses_run(src, out, capsys)
    assert code == 0, err
    assert_clean_rerun(out, text, kept, helpers)


def test_few_photos_of_another_scene_are_left_out_and_named(two_scenes, tmp_path, capsys, helpers):
    """10 photos of one scene and 2 of another: the 10 are the 80 % needed, so the run succeeds
    with them; the log line and poses.json name the two that did not connect, and the log says what
    to do about them."""
    from rtrf.cameras import load_cameras_json

    a_dir, b_dir = two_scenes
    src, out = tmp_path / "photos", tmp_path / "out"
    a_names = copy_photos(src, (a_dir, list(range(10)), "a"))
    b_names = copy_photos(src, (b_dir, [0, 1], "b"))
    code, text, err = poses_run(src, out, capsys)
    assert code == 0, err
    report = json.loads((out / "poses" / "poses.json").read_text())
    assert (report["registered"], report["total"]) == (10, 12)
    assert sorted(report["unregistered"]) == ["b00", "b01"]
    names, _, _ = load_cameras_json(out / "poses" / "cameras.json")
    assert sorted(names) == [Path(n).stem for n in a_names]
    line = next(x for x in text.splitlines() if "left out" in x)
    assert "2 of 12 photos" in line and "did not connect" in line and "remove them" in line
    for n in b_names:
        assert n in line
    assert "registered 10 of 12 photos" in text
    assert len(helpers.committed_entries(out, "poses")) == 1 and helpers.tmp_leftovers(out) == []


def test_byte_identical_duplicate_is_dropped(two_scenes, tmp_path, capsys, helpers):
    """Two byte-identical copies under different names: ingest keeps the first (file-name order),
    says "duplicate of X (kept that one)" for the other (printed and in ingest.json), and poses
    registers every remaining photo."""
    a_dir, _ = two_scenes
    src, out = tmp_path / "photos", tmp_path / "out"
    names = copy_photos(src, (a_dir, list(range(8)), "a"))
    shutil.copyfile(src / "a03.jpg", src / "copy_of_a03.jpg")
    code, text, err = poses_run(src, out, capsys)
    assert code == 0, err
    assert "rejected copy_of_a03.jpg: duplicate of a03.jpg (kept that one)" in text
    ingest = json.loads((out / "ingest" / "ingest.json").read_text())
    assert ingest["rejected"] == [{"file": "copy_of_a03.jpg", "reason": "duplicate of a03.jpg (kept that one)"}]
    assert sorted(im["source"] for im in ingest["images"]) == names
    report = json.loads((out / "poses" / "poses.json").read_text())
    assert (report["registered"], report["total"], report["unregistered"]) == (8, 8, {})
    assert len(helpers.committed_entries(out, "poses")) == 1 and helpers.tmp_leftovers(out) == []


def test_same_picture_resaved_as_png_is_a_duplicate(two_scenes, tmp_path, capsys, helpers):
    """The same photo re-saved as PNG (other bytes, same pixels) is caught by its pixels: ingest keeps
    the first in file-name order, names the other as its duplicate, and poses registers the rest."""
    a_dir, _ = two_scenes
    src, out = tmp_path / "photos", tmp_path / "out"
    copy_photos(src, (a_dir, list(range(8)), "a"))
    with Image.open(src / "a05.jpg") as im:
        im.save(src / "a05.png")
    with Image.open(src / "a06.jpg") as im:
        im.save(src / "resaved_a06.png")
    code, text, err = poses_run(src, out, capsys)
    assert code == 0, err
    assert "rejected a05.png: duplicate of a05.jpg (kept that one)" in text
    assert "rejected resaved_a06.png: duplicate of a06.jpg (kept that one)" in text
    ingest = json.loads((out / "ingest" / "ingest.json").read_text())
    assert sorted(r["file"] for r in ingest["rejected"]) == ["a05.png", "resaved_a06.png"]
    assert sorted((out / "ingest" / "images").iterdir()) == sorted(
        out / "ingest" / im["file"] for im in ingest["images"]
    )  # no file left of a rejected duplicate
    report = json.loads((out / "poses" / "poses.json").read_text())
    assert (report["registered"], report["total"], report["unregistered"]) == (8, 8, {})
    assert len(helpers.committed_entries(out, "poses")) == 1 and helpers.tmp_leftovers(out) == []


@pytest.fixture(scope="module")
def mixed_sizes_run(two_scenes, tmp_path_factory, helpers):
    """Scene A's 10 photos with every other one downsized from 320x240 to 240x180, run to poses:
    (photo sizes by frame name, OUT, printed log, ground-truth cameras.json)."""
    a_dir, _ = two_scenes
    root = tmp_path_factory.mktemp("sizes")
    src, out = root / "photos", root / "out"
    src.mkdir()
    sizes = {}
    for i in range(10):
        name = f"view_{i:03d}"
        with Image.open(a_dir / f"{name}.jpg") as im:
            if i % 2:
                im = im.resize((240, 180), Image.Resampling.LANCZOS)
            im.save(src / f"{name}.jpg", quality=95)
            sizes[name] = im.size
    result = helpers.run_main(["run", src, "--out", out, "--outputs", "poses"] + FAST)
    assert result.code == 0, result.err
    return sizes, out, result.out, a_dir.parent / "ground_truth" / "cameras.json"


def test_mixed_image_sizes_all_register(mixed_sizes_run, helpers):
    """Photos of two sizes: ingest notes the two sizes, poses registers all 10 with one camera per
    photo size (the sfm log says so), each camera sized like its own photo (undistortion trims a few
    pixels) with a focal length in proportion to it, and the poses agree with the truth (median
    rotation error below 2 degrees)."""
    from pipeline.pose_eval import compare_poses
    from rtrf.cameras import load_cameras_json

    sizes, out, log, truth = mixed_sizes_run
    assert "note: 2 different image sizes" in log
    assert "2 cameras, one per photo size and EXIF camera" in log
    report = json.loads((out / "poses" / "poses.json").read_text())
    assert (report["registered"], report["total"], report["unregistered"]) == (10, 10, {})
    names, cams, _ = load_cameras_json(out / "poses" / "cameras.json")
    assert sorted(names) == sorted(sizes)
    for i, n in enumerate(names):
        w, h = sizes[n]
        # undistortion crops a few % of each side (a requirement: at most 5 %)
        assert abs(cams.width[i] - w) <= 0.05 * w and abs(cams.height[i] - h) <= 0.05 * h, (n, w, h)
        assert 1.0 < cams.fx[i] / w < 1.3, (n, cams.fx[i], w)  # true focal: 1.2 * width
    true_names, true_cams, _ = load_cameras_json(truth)
    err = compare_poses(names, cams, true_names, true_cams)
    assert err.n_shared == 10 and err.rotation_median_deg < 2.0, err  # a requirement (issue 20's 2 degrees)
    assert len(helpers.committed_entries(out, "poses")) == 1 and helpers.tmp_leftovers(out) == []


def test_mixed_image_sizes_share_one_camera_per_size(mixed_sizes_run):
    """The photos of one size share one camera (one focal length), in proportion across sizes."""
    from rtrf.cameras import load_cameras_json

    sizes, out, _, _ = mixed_sizes_run
    names, cams, _ = load_cameras_json(out / "poses" / "cameras.json")
    for size in set(sizes.values()):
        fx = [cams.fx[i] for i, n in enumerate(names) if sizes[n] == size]
        assert max(fx) - min(fx) < 1e-6 * max(fx), (size, fx)  # one shared camera: the same double (0 apart)


def test_featureless_and_noise_photos_every_rung_fails(two_scenes, tmp_path, capsys, helpers):
    """Flat-colour photos (no features) and random noise (features that match nothing): exit 2, the
    message lists every rung of the ladder with why it failed, names each photo with what was wrong
    with it, and says what to change. Rerun unchanged: it fails the same way again (poses runs
    again, nothing cached from the failure). Rerun with real overlapping photos instead: it works."""
    src, out = tmp_path / "photos", tmp_path / "out"
    src.mkdir()
    rng = np.random.default_rng(7)
    for i in range(3):
        Image.fromarray(np.full((180, 240, 3), (90 + 40 * i, 120, 150), np.uint8)).save(src / f"flat{i}.jpg")
        Image.fromarray(rng.integers(0, 256, (180, 240, 3), dtype=np.uint8)).save(src / f"noise{i}.jpg")
    code, _, err = poses_run(src, out, capsys)
    assert code == 2, err
    assert "Traceback" not in err and "structure from motion failed" in err and "0 of 6" in err
    assert helpers.tmp_leftovers(out) == [] and helpers.committed_entries(out, "poses") == []
    assert_says_what_was_tried(err)
    for i in range(3):
        assert f"flat{i}.jpg (no features: blank, blurred or without texture)" in err
        assert f"noise{i}.jpg (matched no other photo)" in err
    first = err
    code, text, err = poses_run(src, out, capsys)
    assert code == 2 and err == first
    assert helpers.stage_actions(text) == {"ingest": ("reused", ""), "poses": ("ran", "no cache entry")}
    assert helpers.tmp_leftovers(out) == [] and helpers.committed_entries(out, "poses") == []
    # the fix: photos of a textured scene, each overlapping its neighbours
    for f in src.iterdir():
        f.unlink()
    names = copy_photos(src, (two_scenes[0], list(range(8)), "a"))
    code, text, err = poses_run(src, out, capsys)
    assert code == 0, err
    assert_clean_rerun(out, text, names, helpers)


def test_photos_too_far_apart_every_rung_fails(two_scenes, tmp_path, capsys, helpers):
    """Three photos of a textured scene 60 degrees apart: every rung fails; the message names all
    three (none for lack of features) and says what to change. Rerun with the photos in between
    added (15 degree steps): it works."""
    a_dir, _ = two_scenes
    src, out = tmp_path / "photos", tmp_path / "out"
    names = copy_photos(src, (a_dir, [0, 4, 8], "a"))
    code, _, err = poses_run(src, out, capsys)
    assert code == 2, err
    assert "Traceback" not in err and "structure from motion failed" in err and "of 3 photos" in err
    assert helpers.tmp_leftovers(out) == [] and helpers.committed_entries(out, "poses") == []
    assert_says_what_was_tried(err)
    for n in names:
        assert n in err
    assert "no features" not in err
    names = copy_photos(src, (a_dir, list(range(9)), "a"))
    code, text, err = poses_run(src, out, capsys)
    assert code == 0, err
    assert_clean_rerun(out, text, names, helpers)


def test_sfm_failure_names_the_users_files(tmp_path, capsys, helpers):
    """PNG photos that structure from motion cannot use are named as the user named them."""
    src, out = tmp_path / "png", tmp_path / "out"
    src.mkdir()
    for i in range(4):
        photo(src / f"noise{i}.png", 200 + i, size=(160, 120))
    code, _, err = poses_run(src, out, capsys)
    assert code == 2 and "structure from motion failed" in err, err
    for i in range(4):
        assert f"noise{i}.png" in err
