"""`rtrf-pipeline bench --panel`: the panel file and its checks, the verdicts on synthetic records
(no training), a failing scene that does not stop the others (the bench replaced by a stub), and
one real panel: two scenes of the 16-view Blender capture, two presets, test_bench.py's tiny runs."""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path

import pytest
import yaml
from test_bench import BUDGET_MIN, PRESETS, TINY

from pipeline import bench_panel
from pipeline.bench_panel import load_panel
from pipeline.bench_panel_outputs import CELL_IN, DPI, TITLE_IN, scene_table, summary_table, verdict
from pipeline.errors import PipelineError
from pipeline.runs import RunOptions


def _write(path: Path, data) -> Path:
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return path


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def _expected_png_size(rows: int, cols: int) -> tuple[int, int]:
    # the figure is CELL_IN per subplot plus the title band, saved at DPI without cropping; the
    # constants are binary fractions whose products with DPI are whole pixels, so the size is exact
    return round(CELL_IN[0] * cols * DPI), round((CELL_IN[1] * rows + TITLE_IN) * DPI)


# -- the panel file -----------------------------------------------------------------------------------
def test_panel_file_entries(tmp_path):
    """Relative inputs resolve against the file's folder; a name defaults to the input's; a scene's
    views, strategy and indices replace the command line's, its `set` items follow them."""
    (tmp_path / "data" / "lego").mkdir(parents=True)
    panel = _write(
        tmp_path / "data" / "panel.yaml",
        {
            "scenes": [
                {"input": "lego", "views": 8, "view_indices": [26, 86, 2], "set": ["evaluate.every=8"]},
                {"input": "/abs/fox/images", "name": "fox", "view_strategy": "even"},
            ]
        },
    )
    common = RunOptions(views=10, sets=["train.max_side=48"], seed=3)
    lego, fox = load_panel(panel, common)
    assert (lego.name, lego.input) == ("lego", tmp_path / "data" / "lego")
    assert lego.options.views == 8 and lego.options.view_indices == [26, 86, 2]
    assert lego.options.sets == ["train.max_side=48", "evaluate.every=8"] and lego.options.seed == 3
    assert (fox.name, fox.input) == ("fox", Path("/abs/fox/images"))
    assert fox.options.views == 10 and fox.options.view_strategy == "even" and fox.options.view_indices == []
    assert fox.options.sets == ["train.max_side=48"] and common.sets == ["train.max_side=48"]


def test_issue18_panel_file_loads():
    """benchmarks/panel_issue18.yaml is a valid panel: its five scenes, lego with issue 4's views."""
    path = Path(__file__).resolve().parent.parent / "benchmarks" / "panel_issue18.yaml"
    scenes = load_panel(path, RunOptions())
    assert [s.name for s in scenes] == ["lego-8", "demo", "fox", "rings", "bowl"]
    assert scenes[0].options.view_indices == [26, 86, 2, 55, 75, 93, 16, 73]
    # both sides resolved: ../shared may be a link (to the data's real folder) on another machine
    lego = path.parent.parent.parent / "shared" / "data" / "nerf_synthetic_lego_400"
    assert scenes[0].input.resolve() == lego.resolve()


@pytest.mark.parametrize(
    "content, words",
    [
        (None, ["does not exist"]),
        ("scenes: [", ["not valid YAML"]),
        ({"scenes": []}, ["'scenes:' list is empty"]),
        ({"scenes": [{"input": "a"}], "presets": "rtrf"}, ["top-level key 'presets'"]),
        ({"scenes": [{"input": "a"}, {"input": "b", "veiws": 4}]}, ["scenes[1]", "unknown key 'veiws'", "views"]),
        ({"scenes": [{"name": "a", "views": 4}]}, ["scenes[0]", "no 'input'"]),
        ({"scenes": [{"input": "x/a"}, {"input": "y/a"}]}, ["scenes[0] and scenes[1]", "'a'"]),
        ({"scenes": [{"input": "a", "views": "8"}]}, ["scenes[0]", "views"]),
        ({"scenes": [{"input": "a", "view_strategy": "best"}]}, ["scenes[0]", "view_strategy", "spread"]),
        ({"scenes": [{"input": "a", "view_indices": "26,86"}]}, ["scenes[0]", "view_indices", "list"]),
        ({"scenes": [{"input": "a", "set": "train.iters=5"}]}, ["scenes[0]", "set", "KEY=VALUE"]),
        ({"scenes": [{"input": "a", "name": "../up"}]}, ["scenes[0]", "name", "folder"]),
        ({"scenes": [{"input": "a", "name": "panel.md"}]}, ["scenes[0]", "name", "folder"]),
    ],
)
def test_panel_file_errors_name_the_file_and_the_key(tmp_path, content, words):
    """Each fault of a panel file is a PipelineError naming the file, the entry and the key."""
    path = tmp_path / "p.yaml"
    if content is not None:
        _write(path, content)
    with pytest.raises(PipelineError) as e:
        load_panel(path, RunOptions())
    assert str(path) in str(e.value) and all(w in str(e.value) for w in words), str(e.value)


@pytest.mark.parametrize(
    "entry, argv, words",
    [
        ({"name": "s", "set": ["train.itres=5"]}, [], ["p.yaml", "scene 's'", "train.itres"]),
        ({"name": "s"}, ["--budget", "1,1"], ["--budget", "twice"]),
        ({"name": "gone", "input": "missing"}, [], ["p.yaml", "scene 'gone'", "missing"]),
        ({"name": "s"}, ["--presets", "fast,turbo"], ["'turbo'"]),
    ],
)
def test_panel_stops_before_anything_runs(blender_capture, tmp_path, helpers, entry, argv, words):
    """A bad key in one scene's `set`, a repeated budget, a missing input or an unknown preset exits
    2 naming it, before any scene runs: nothing is written."""
    panel = _write(tmp_path / "p.yaml", {"scenes": [{"input": str(blender_capture), **entry}]})
    out = tmp_path / "out"
    full = ["bench", "--panel", panel, "--presets", "fast", "--budget", "1", "--out", out]
    res = helpers.run_main(full + argv)
    assert res.code == 2, res.err
    assert all(w in res.err for w in words) and "Traceback" not in res.err, res.err
    assert not out.exists()


def test_bench_needs_one_of_input_and_panel(blender_capture, tmp_path, helpers):
    panel = _write(tmp_path / "p.yaml", {"scenes": [{"input": str(blender_capture)}]})
    for argv, word in ((["--panel", panel, blender_capture], "both"), ([], "no scene")):
        res = helpers.run_main(["bench", *argv, "--budget", "1", "--out", tmp_path / "o"])
        assert res.code == 2 and word in res.err, res.err


# -- the verdicts ---------------------------------------------------------------------------------------
def _row(preset, psnr, status="ok"):
    return {
        "preset": preset,
        "status": status,
        "error": None if status == "ok" else "boom",
        "psnr": psnr if status == "ok" else None,
        "ssim": 0.5 if status == "ok" else None,
        "steps": 10,
        "samples_per_ray": 8.0,
        "train_seconds": 3.0,
    }


def test_verdict_default_against_each_preset():
    """The default (first row) against each other: ahead, behind, tied (at least as good), and not
    measured where the other failed; the best is the highest PSNR."""
    v = verdict(
        [
            _row("rtrf", 24.0),
            _row("tensorf-vm", 24.75),
            _row("coord-mlp", 20.5),
            _row("x", 24.0),
            _row("y", 0, "failed"),
        ]
    )
    assert v["default"] == "rtrf" and v["best"] == "tensorf-vm" and v["default_psnr"] == 24.0
    by = {x["preset"]: x for x in v["versus"]}
    assert by["tensorf-vm"]["at_least_as_good"] is False and by["tensorf-vm"]["gap_db"] == pytest.approx(-0.75)
    assert by["coord-mlp"]["at_least_as_good"] is True and by["coord-mlp"]["gap_db"] == pytest.approx(3.5)
    assert by["x"]["at_least_as_good"] is True and by["x"]["gap_db"] == 0.0
    assert by["y"]["at_least_as_good"] is None and by["y"]["gap_db"] is None and by["y"]["not_measured"] == ["y"]


def test_verdict_tie_and_failed_default():
    """A tie for the best goes to the preset listed first; a failed default measures no gap, and the
    best is still found among the others."""
    assert verdict([_row("rtrf", 22.0), _row("b", 22.0)])["best"] == "rtrf"
    v = verdict([_row("rtrf", 0, "failed"), _row("b", 21.0), _row("c", 23.0)])
    assert v["best"] == "c" and v["default_psnr"] is None
    assert all(x["at_least_as_good"] is None and x["not_measured"] == ["rtrf"] for x in v["versus"])


def test_summary_table_lines():
    """One row per scene and budget: the best, the default's PSNR, then yes/no with the signed gap
    per other preset; a failed bench shows its error."""
    rows = [_row("rtrf", 24.0), _row("tensorf-vm", 24.7)]
    panel = {
        "presets": ["rtrf", "tensorf-vm"],
        "runs": [
            {"scene": "lego", "budget_minutes": 5.0, "status": "ok", "error": None, "verdict": verdict(rows)},
            {"scene": "fox", "budget_minutes": 20.0, "status": "failed", "error": "prepare | failed", "verdict": None},
        ],
    }
    lines = summary_table(panel)
    assert lines[0] == "| scene | budget (min) | best | rtrf PSNR (dB) | rtrf ≥ tensorf-vm |"
    assert lines[2] == "| lego | 5 | tensorf-vm | 24.00 | **no**, -0.70 dB |"
    assert lines[3].startswith("| fox | 20 | failed: prepare \\| failed |")
    assert all(line.count("|") - line.count("\\|") == lines[0].count("|") for line in lines)


def test_a_twin_preset_is_named_in_both_tables():
    """A preset that trained as the default (same_as) carries its figures: the verdict says it is the
    same configuration instead of a gap, and the scene table names the preset it stands for."""
    twin = {**_row("rtrf", 24.0), "preset": "rtrf-no-curriculum", "same_as": "rtrf"}
    rows = [_row("rtrf", 24.0), twin, _row("tensorf-vm", 24.7)]
    v = verdict(rows)
    assert [x["same_as"] for x in v["versus"]] == ["rtrf", None] and v["best"] == "tensorf-vm"
    run = {"scene": "lego", "budget_minutes": 5.0, "status": "ok", "error": None, "verdict": v}
    line = summary_table({"presets": ["rtrf", "rtrf-no-curriculum", "tensorf-vm"], "runs": [run]})[2]
    assert line == "| lego | 5 | tensorf-vm | 24.00 | the same configuration as rtrf | **no**, -0.70 dB |"
    table = scene_table({**run, "out": "lego_5min", "presets": rows})
    assert any(
        t.startswith("| rtrf-no-curriculum (the same configuration as rtrf: its figures) | 24.00 |") for t in table
    )


# -- a failing scene --------------------------------------------------------------------------------------
def _stub_bench(plan) -> dict:
    """A bench.json-shaped record for `plan`: every preset finished, PSNR 20 + its place in the list."""
    results = []
    for k, p in enumerate(plan.plans):
        results.append(
            {
                "preset": p["name"],
                "status": "ok",
                "error": None,
                "steps": 10,
                "train_seconds": 3.0,
                "samples_per_ray": 8.0,
                "final": {"psnr": 20.0 + k, "ssim": 0.5, "n_views": 4, "image_size": [48, 36]},
                "curve": {"n_views": 2, "max_side": 60, "points": [{"seconds": 1.0, "heldout_psnr": 15.0 + k}]},
            }
        )
    return {"budget_s": plan.spec.budget * 60, "results": results}


def test_failing_scene_does_not_stop_the_others(blender_capture, tmp_path, helpers, monkeypatch):
    """Two scenes at two budgets; the first scene's benches raise: they are reported with their error
    in panel.json and panel.md, the second scene's run into <name>/<B>min sharing <name>/run, exit 1."""
    calls = []

    def fake_run_bench(plan, out, run_dir):
        calls.append((out, run_dir))
        if plan.spec.options.views == 4:
            raise RuntimeError("the stub fails scene bad")
        return _stub_bench(plan)

    monkeypatch.setattr(bench_panel, "run_bench", fake_run_bench)
    panel = _write(
        tmp_path / "p.yaml",
        {
            "scenes": [
                {"input": str(blender_capture), "name": "bad", "views": 4},
                {"input": str(blender_capture), "name": "good"},
            ]
        },
    )
    out = tmp_path / "out"
    res = helpers.run_main(["bench", "--panel", panel, "--presets", "fast,coord-mlp", "--budget", "1,2", "--out", out])
    assert res.code == 1, res.out + res.err
    assert [(c[0].relative_to(out), c[1].relative_to(out)) for c in calls] == [
        (Path("bad/1min"), Path("bad/run")),
        (Path("bad/2min"), Path("bad/run")),
        (Path("good/1min"), Path("good/run")),
        (Path("good/2min"), Path("good/run")),
    ]
    data = json.loads((out / "panel.json").read_text())
    assert [(r["scene"], r["budget_minutes"], r["status"]) for r in data["runs"]] == [
        ("bad", 1.0, "failed"),
        ("bad", 2.0, "failed"),
        ("good", 1.0, "ok"),
        ("good", 2.0, "ok"),
    ]
    assert "the stub fails scene bad" in data["runs"][0]["error"]
    good = data["runs"][2]["verdict"]
    assert good["best"] == "coord-mlp" and good["versus"][0]["gap_db"] == pytest.approx(-1.0)
    md = (out / "panel.md").read_text()
    assert "## bad, 1 min" in md and "failed: RuntimeError: the stub fails scene bad" in md
    assert _png_size(out / "panel.png") == _expected_png_size(rows=2, cols=2)


# -- a real panel ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def panel_run(blender_capture, tmp_path_factory, helpers):
    """Two scenes (the capture at 6 spread views and at 4 even views; the input written relative to
    the panel file), the two presets of test_bench.py, its budget and tiny settings."""
    root = tmp_path_factory.mktemp("panel")
    (root / "panels").mkdir()
    rel = os.path.relpath(blender_capture, root / "panels")
    panel = _write(
        root / "panels" / "tiny.yaml",
        {
            "scenes": [
                {"input": rel, "name": "six", "views": 6},
                {"input": rel, "name": "four", "views": 4, "view_strategy": "even", "set": ["evaluate.every=2"]},
            ]
        },
    )
    out = root / "out"
    argv = ["bench", "--panel", panel, "--presets", ",".join(PRESETS), "--budget", BUDGET_MIN]
    res = helpers.run_main(argv + ["--eval-every", "10", "--out", out, *TINY])
    return {"out": out, "res": res}


def test_panel_end_to_end(panel_run):
    """Exit 0; a single-scene bench per scene in OUT/<name>; panel.json with every preset's figures
    and a verdict per scene; panel.md with a table per scene and the summary; panel.png with one
    subplot per scene (2 rows, 1 column)."""
    res, out = panel_run["res"], panel_run["out"]
    assert res.code == 0, res.out[-3000:] + res.err[-3000:]
    for name, views, heldout in (("six", 6, 4), ("four", 4, 2)):
        bench = json.loads((out / name / "bench.json").read_text())
        assert bench["presets"] == PRESETS and bench["common"]["views"] == views
        assert all(r["status"] == "ok" and r["final"]["n_views"] == heldout for r in bench["results"])
        assert (out / name / "bench.png").is_file() and (out / name / "presets" / PRESETS[1] / "run.log").is_file()
    data = json.loads((out / "panel.json").read_text())
    assert data["format"] == "rtrf-bench-panel-v1" and data["presets"] == PRESETS and data["default"] == PRESETS[0]
    assert [s["name"] for s in data["scenes"]] == ["six", "four"] and data["budgets_minutes"] == [BUDGET_MIN]
    assert data["scenes"][1]["sets"][-1] == "evaluate.every=2" and data["scenes"][1]["view_strategy"] == "even"
    for run in data["runs"]:
        assert run["status"] == "ok" and run["bench_json"] == f"{run['scene']}/bench.json"
        assert [p["preset"] for p in run["presets"]] == PRESETS
        assert all(p["psnr"] > 0 and p["steps"] > 0 and p["train_seconds"] > 0 for p in run["presets"])
        v = run["verdict"]
        assert v["best"] in PRESETS and [x["preset"] for x in v["versus"]] == PRESETS[1:]
        gap = v["versus"][0]["gap_db"]
        assert gap == pytest.approx(run["presets"][0]["psnr"] - run["presets"][1]["psnr"])
        assert v["versus"][0]["at_least_as_good"] == (gap >= 0)
    md = (out / "panel.md").read_text()
    assert "## Summary" in md and "## six, 0.05 min" in md and "## four, 0.05 min" in md
    assert md.count("| preset | held-out PSNR (dB) | SSIM | steps | samples per ray | seconds |") == 2
    assert f"| scene | budget (min) | best | {PRESETS[0]} PSNR (dB) | {PRESETS[0]} ≥ {PRESETS[1]} |" in md
    assert _png_size(out / "panel.png") == _expected_png_size(rows=2, cols=1)
    assert "Traceback" not in res.err


def test_one_input_at_two_budgets_is_a_panel(blender_capture, tmp_path, helpers, monkeypatch):
    """`bench INPUT --budget 1,2`: the panel of that one scene (named as bench names its folder),
    one bench per budget in <name>/<B>min."""
    calls = []
    monkeypatch.setattr(bench_panel, "run_bench", lambda plan, out, run_dir: calls.append(out) or _stub_bench(plan))
    out = tmp_path / "out"
    res = helpers.run_main(["bench", blender_capture, "--presets", "fast", "--budget", "1,2", "--out", out])
    assert res.code == 0, res.out + res.err
    name = Path(blender_capture).name
    assert [c.relative_to(out) for c in calls] == [Path(name) / "1min", Path(name) / "2min"]
    data = json.loads((out / "panel.json").read_text())
    assert data["panel_file"] is None and [s["name"] for s in data["scenes"]] == [name]
    assert [r["budget_minutes"] for r in data["runs"]] == [1.0, 2.0] and data["runs"][0]["verdict"]["versus"] == []
    assert _png_size(out / "panel.png") == _expected_png_size(rows=1, cols=2)
