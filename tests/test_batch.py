"""`rtrf-pipeline batch`: scenes as Ray tasks (or serially), a failing scene listed while the others
finish, a second call reusing every stage, the summary files, and the shared-storage check."""

from __future__ import annotations

import csv
import json
import sys
from html.parser import HTMLParser
from pathlib import Path

import pytest
import yaml
from conftest import TINY_SETS

from pipeline import batch
from pipeline.cli import main

pytestmark = pytest.mark.usefixtures("one_torch_thread")

# Tiny scenes: every stage runs for real, at sizes that take seconds.
TINY = ["train.iters=20", *TINY_SETS, "evaluate.every=4"]


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> Path:
    """SCENES.yaml: one Blender-layout capture at 4 and at 5 views, and a photo folder with no photos
    (it fails: the folder is empty)."""
    from examples.procedural import make_capture

    root = tmp_path_factory.mktemp("batch")
    make_capture(root / "cap", n_views=10, width=64, height=48, layout="blender")
    (root / "empty").mkdir()
    spec = {
        "batch": {"num_cpus": 1},
        "scenes": [
            {"input": "cap", "name": "four", "views": 4},
            {"input": "empty", "name": "broken"},
            {"input": "cap", "name": "five", "views": 5, "set": ["seed=1"]},
        ],
    }
    (root / "SCENES.yaml").write_text(yaml.safe_dump(spec))
    return root / "SCENES.yaml"


def _argv(spec: Path, out: Path, *extra: str) -> list[str]:
    return (
        ["batch", str(spec), "--out", str(out), "--preset", "fast"]
        + [a for s in TINY for a in ("--set", s)]
        + list(extra)
    )


class _Page(HTMLParser):
    """The rows (the text of each <td>) and the links of a page; raises on an unclosed cell or row."""

    def __init__(self) -> None:
        super().__init__()
        self.rows, self.links, self.open = [], [], []

    def handle_starttag(self, tag, attrs):
        if tag in ("tr", "td", "pre", "a", "table"):
            self.open.append(tag)
        if tag == "tr":
            self.rows.append([])
        if tag == "td":
            self.rows[-1].append("")
        if tag == "a":
            self.links.append(dict(attrs)["href"])

    def handle_endtag(self, tag):
        if tag in ("tr", "td", "pre", "a", "table"):
            assert self.open.pop() == tag

    def handle_data(self, data):
        if self.open and self.open[-1] in ("td", "pre", "a") and self.rows and self.rows[-1]:
            self.rows[-1][-1] += data


def _check_summary(out: Path) -> dict:
    records = {r["name"]: r for r in json.loads((out / "batch.json").read_text())["scenes"]}
    assert records["broken"]["status"] == "failed" and "the folder is empty" in records["broken"]["error"]
    for name in ("four", "five"):
        assert records[name]["status"] == "ok", records[name]["error"]
        assert records[name]["heldout_psnr"] is not None
        assert (out / name / "report" / "report.html").exists()
    rows = list(csv.DictReader((out / "batch.csv").open()))
    assert [r["name"] for r in rows] == ["four", "broken", "five"]
    page = _Page()
    page.feed((out / "index.html").read_text())
    assert page.open == []
    cells = {r[0]: r for r in page.rows if r}
    assert cells["broken"][1].startswith("failed") and "the folder is empty" in cells["broken"][1]
    assert all((out / link).exists() for link in page.links) and any(
        link.endswith("report.html") for link in page.links
    )
    return records


def test_batch_on_ray_lists_the_failure_and_reuses_everything_the_second_time(scenes, tmp_path, capsys):
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'rtrf-pipeline[cluster]')")
    import ray

    out = tmp_path / "out"
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        assert main(_argv(scenes, out)) == 1  # one scene failed
        first = _check_summary(out)
        assert "ran" in first["four"]["stages"].values()
        assert "scene broken (" in capsys.readouterr().out
        assert main(_argv(scenes, out)) == 1
        second = _check_summary(out)
    finally:
        ray.shutdown()
    for name in ("four", "five"):
        assert set(second[name]["stages"].values()) == {"reused"}, second[name]["stages"]
        assert second[name]["heldout_psnr"] == first[name]["heldout_psnr"]


def test_serial_runs_without_ray_and_batch_without_it_says_how_to_install(scenes, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    spec = tmp_path / "one.yaml"
    spec.write_text(
        yaml.safe_dump(
            {
                "scenes": [
                    {"input": str(scenes.parent / "cap"), "name": "four", "views": 4},
                    {"input": str(scenes.parent / "empty"), "name": "broken"},
                ]
            }
        )
    )
    assert main(_argv(spec, tmp_path / "ray-less")) == 2
    assert "pip install 'rtrf-pipeline[cluster]'" in capsys.readouterr().err
    assert main(_argv(spec, tmp_path / "serial", "--serial")) == 1
    records = {r["name"]: r for r in json.loads((tmp_path / "serial" / "batch.json").read_text())["scenes"]}
    assert records["four"]["status"] == "ok" and records["broken"]["status"] == "failed"


def test_a_worker_that_cannot_see_the_folder_says_it_must_be_shared(tmp_path):
    """The driver's marker holds a token; a worker reading another (or none) fails that scene."""
    (tmp_path / batch.SHARED_MARKER).write_text("another driver's token\n")
    scene = batch.Scene("s", tmp_path, batch.runs.RunOptions())
    rec = batch.run_scene(scene, tmp_path, "this driver's token\n")
    assert rec["status"] == "failed" and "shared storage" in rec["error"]


def test_scenes_file_errors_name_the_key(tmp_path):
    spec = tmp_path / "s.yaml"
    spec.write_text(yaml.safe_dump({"scenes": [{"input": "x", "veiws": 3}]}))
    with pytest.raises(batch.PipelineError, match="veiws"):
        batch.load_scenes(spec, batch.runs.RunOptions())
    spec.write_text(yaml.safe_dump({"batch": {"num_cpu": 2}, "scenes": [{"input": "x"}]}))
    with pytest.raises(batch.PipelineError, match="batch.num_cpu"):
        batch.load_scenes(spec, batch.runs.RunOptions())
    (tmp_path / "folder" / "a").mkdir(parents=True)
    (tmp_path / "folder" / "b").mkdir()
    assert [s.name for s in batch.load_scenes(tmp_path / "folder", batch.runs.RunOptions())[0]] == ["a", "b"]
