"""Bad input on the command line: each case exits with code 2, prints one message (no traceback)
naming the file or key, and leaves nothing half-written in the cache.

Calls `pipeline.cli.main([...])` in-process; stdout/stderr through capsys.
"""
from __future__ import annotations

import json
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


def assert_clean_failure(capsys, code, *needles, out: Path | None = None, stage: str | None = None,
                         helpers=None) -> str:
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
    err = assert_clean_failure(capsys, code, "0 usable", "4 rejected", "unreadable", out=out, stage="ingest",
                               helpers=helpers)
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
    assert_clean_failure(capsys, code, f"--views {views}", "10 posed candidate views", "2..10",
                         out=out, stage="views", helpers=helpers)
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


def test_unknown_preset(blender_capture, tmp_path, capsys):
    """An unknown preset names it and lists the valid presets."""
    out = tmp_path / "out"
    code = main(["run", str(blender_capture), "--out", str(out), "--preset", "turbo"])
    assert_clean_failure(capsys, code, "'turbo'", "default", "fast", "paper")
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

    out = tmp_path / "out"
    out.mkdir()
    with OutputLock(out):
        code = main(["run", str(blender_capture), "--out", str(out), "--outputs", "ingest"] + FAST)
    assert_clean_failure(capsys, code, "another run", out=out, stage="ingest", helpers=helpers)


def test_refused_second_run_leaves_config_yaml_alone(blender_capture, tmp_path, capsys):
    """A second run refused by the lock must not change anything in the folder the first run is
    writing, including the effective configuration OUT/config.yaml."""
    from pipeline.dag import OutputLock

    out = tmp_path / "out"
    out.mkdir()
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
    err = assert_clean_failure(capsys, code, "structure from motion failed", "0 of 4", "fix:",
                               out=out, stage="poses", helpers=helpers)
    for n in names:
        assert n in err
    assert len(helpers.committed_entries(out, "ingest")) == 1
