"""`rtrf-pipeline bench`: three presets on the 16-view Blender capture, a 3 s budget each; the
third trains exactly as the second (the plan leaves the curriculum out at a time budget), so the
bench trains two.

One bench run (module fixture) feeds the output checks; the bad-argument checks stop before
anything runs. The --set items only keep the run short on 2 shared CPU cores: no grid upsamples or
occupancy updates, few rays with few samples, 48-pixel images, one torch thread.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest
from conftest import TINY_TRAINING, as_sets

from pipeline.bench import CSV_COLUMNS, BenchSpec, csv_rows, finite, plan_presets, write_csv
from pipeline.runs import RunOptions

PRESETS = ["fast", "rtrf", "rtrf-no-curriculum"]
TRAINED = PRESETS[:2]
BUDGET_MIN = 0.05
TINY = as_sets(*TINY_TRAINING, "train.max_side=48", "train.threads=1")


def _strict_json(text: str):
    def refuse(name):
        raise AssertionError(f"non-finite number {name} in bench.json")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def bench(blender_capture, tmp_path_factory, helpers):
    out = tmp_path_factory.mktemp("bench") / "b"
    res = helpers.run_main(
        [
            "bench",
            blender_capture,
            "--presets",
            ",".join(PRESETS),
            "--budget",
            BUDGET_MIN,
            "--views",
            "6",
            "--eval-every",
            "10",
            "--out",
            out,
            *TINY,
        ]
    )
    return {"out": out, "res": res}


def test_bench_writes_json_csv_png(bench):
    """Exit 0; bench.json (strict JSON, no NaN), bench.csv and a PNG bench.png exist."""
    res, out = bench["res"], bench["out"]
    assert res.code == 0, res.out[-3000:] + res.err[-3000:]
    data = _strict_json((out / "bench.json").read_text())
    assert data["format"] == "rtrf-bench-v1" and data["presets"] == PRESETS
    assert (out / "bench.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "bench.png").stat().st_size > 10_000
    with open(out / "bench.csv", newline="") as f:
        assert next(csv.reader(f)) == CSV_COLUMNS
    for name in TRAINED:
        assert (out / "presets" / name / "run.log").is_file()
        assert (out / "presets" / name / "train_log.jsonl").is_file()


def test_bench_machine_info(bench):
    """The timings name the machine: CPU model, cores, torch threads and version, GPU field, date."""
    m = _strict_json((bench["out"] / "bench.json").read_text())["machine"]
    assert m["cpu"] and m["cpu_cores"] >= 1 and m["torch_threads_default"] >= 1
    assert m["torch"] and m["date"][:2] == "20" and "gpu" in m


def test_bench_every_preset_measured(bench):
    """Every preset: finite final PSNR and SSIM, a held-out curve, the same training views, the
    budget spent, speed, parameters, peak memory and stage times."""
    data = _strict_json((bench["out"] / "bench.json").read_text())
    results = data["results"]
    assert [r["preset"] for r in results] == PRESETS
    for r in results:
        assert r["status"] == "ok", r.get("error")
        assert math.isfinite(r["final"]["psnr"]) and 0 <= r["final"]["ssim"] <= 1
        assert r["final"]["n_views"] == 4  # the capture's test split
        curve = [p for p in r["curve"]["points"] if p["heldout_psnr"] is not None]
        assert len(curve) >= 2 and all(math.isfinite(p["heldout_psnr"]) for p in curve)
        assert r["curve"]["n_views"] == 2 and r["curve"]["max_side"] == 60  # pinned from fast
        assert r["train_seconds"] >= BUDGET_MIN * 60 - 0.01 and r["steps"] > 0
        assert r["rays_per_s"] > 0 and r["samples_per_ray"] > 0
        assert r["parameters"]["final"] > 0 and r["peak_rss_mb"] > 50
        assert r["torch_threads"] == 1
        assert r["stages"]["train"]["action"] == "ran" and r["stages"]["evaluate"]["action"] == "ran"
        assert set(r["stages"]) == {"ingest", "frame", "views", "train", "evaluate"}
    assert results[0]["views"] == results[1]["views"] and len(results[0]["views"]["train"]) == 6
    assert results[0]["parameters"]["final"] != results[1]["parameters"]["final"]


def test_bench_does_not_train_a_twin_again(bench):
    """rtrf-no-curriculum trains as rtrf at a time budget: its record is rtrf's figures under its own
    name, marked same_as, with a note; no process of its own ran, and the summary names the twin."""
    data = _strict_json((bench["out"] / "bench.json").read_text())
    fast, rtrf, twin = data["results"]
    assert twin["same_as"] == "rtrf" and "same_as" not in rtrf and "same_as" not in fast
    assert {k: v for k, v in twin.items() if k not in ("preset", "same_as")} == {
        k: v for k, v in rtrf.items() if k != "preset"
    }
    note = "rtrf-no-curriculum trains exactly as rtrf on this bench (rtrf's channel curriculum: left out on a run of"
    assert any(n.startswith(note) for n in data["notes"]), data["notes"]
    assert not (bench["out"] / "presets" / "rtrf-no-curriculum").exists()
    assert f"{'rtrf-no-curriculum':20s} the same configuration as rtrf" in bench["res"].out


@pytest.mark.parametrize(
    "sets, twins",
    [
        ([], [None, "rtrf", None]),
        (["train.curriculum=always"], [None, None, None]),
        (["model.channels=8"], [None, "rtrf", None]),
    ],
)
def test_plan_finds_presets_that_train_alike(sets, twins):
    """At a time budget the plan leaves the curriculum out, so rtrf-no-curriculum trains as rtrf
    (with any --set both share); train.curriculum=always keeps rtrf's, and the two differ;
    tensorf-vm trains as neither."""
    spec = BenchSpec(Path("scene"), ["rtrf", "rtrf-no-curriculum", "tensorf-vm"], 5, RunOptions(sets=sets))
    plans, _ = plan_presets(spec)
    assert [p["same_as"] for p in plans] == twins


def test_bench_csv_monotone_seconds(bench):
    """bench.csv: per preset, log rows then one final row, seconds never decreasing; the final
    row's PSNR is bench.json's final evaluation."""
    data = _strict_json((bench["out"] / "bench.json").read_text())
    with open(bench["out"] / "bench.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    for r in data["results"]:
        mine = [row for row in rows if row["preset"] == r["preset"]]
        assert [row["kind"] for row in mine] == ["log"] * (len(mine) - 1) + ["final"]
        seconds = [float(row["seconds"]) for row in mine]
        # 0.01 s: slack for minutes x 60 in float64 and the CSV's rounding of seconds, far below a step
        assert seconds == sorted(seconds) and seconds[-1] >= BUDGET_MIN * 60 - 0.01
        # csv writes str(float), which reads back exactly: rel 1e-6 (default) is loose
        assert float(mine[-1]["heldout_psnr"]) == pytest.approx(r["final"]["psnr"])
        assert sum(1 for row in mine if row["heldout_psnr"]) >= 3


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--presets", "fast,turbo"], ["'turbo'", "rtrf-paper"]),
        (["--presets", "fast,fast"], ["'fast'", "twice"]),
        (["--presets", "fast", "--budget", "0"], ["--budget"]),
        (["--presets", "fast", "--set", "train.itres=5"], ["train.itres", "iters"]),
    ],
)
def test_bench_bad_arguments_stop_before_anything_runs(blender_capture, tmp_path, helpers, argv, words):
    """A bad preset name (or a duplicate, a zero budget, an unknown key) exits 2 naming it, and
    nothing is written."""
    out = tmp_path / "b"
    full = ["bench", blender_capture, "--out", out, *argv]
    if "--budget" not in argv:
        full += ["--budget", "1"]
    res = helpers.run_main(full)
    assert res.code == 2, res.err
    assert all(w in res.err for w in words), res.err
    assert "Traceback" not in res.err
    assert not out.exists()


def test_non_finite_values_become_null(tmp_path):
    """NaN and infinities are written as null (JSON) or an empty cell (CSV), each with a note."""
    notes: list[str] = []
    rec = finite(
        {
            "preset": "x",
            "status": "ok",
            "train_seconds": 3.0,
            "steps": 10,
            "rays_per_s": float("inf"),
            "samples_per_ray": 8.0,
            "final_train_psnr": float("nan"),
            "final": {"psnr": float("nan"), "ssim": 0.5},
            "curve": {
                "points": [
                    {
                        "seconds": 1.0,
                        "step": 5,
                        "heldout_psnr": float("-inf"),
                        "train_psnr": 9.0,
                        "rays_per_s": 1.0,
                        "samples_per_ray": 2.0,
                    }
                ]
            },
        },
        notes,
    )
    assert rec["final"]["psnr"] is None and rec["rays_per_s"] is None
    assert len(notes) == 4 and any("final.psnr" in n for n in notes)
    json.dumps(rec, allow_nan=False)
    write_csv(tmp_path / "b.csv", csv_rows([rec]))
    text = (tmp_path / "b.csv").read_text()
    assert "nan" not in text.lower() and "inf" not in text.lower()
