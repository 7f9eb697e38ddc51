"""The run API (pipeline/runs.py), the stage registry and the typed stage configuration: options
declared once and read back exactly, one seed, one set of pose defaults, and the handoff files."""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path

import pytest

from pipeline.config import Config, available_presets, load_config, parse_set
from pipeline.errors import PipelineError
from pipeline.runs import RunOptions, add_run_options, build_config
from pipeline.sfm import PosesConfig


def _options(argv: list[str], **kinds) -> RunOptions:
    p = argparse.ArgumentParser()
    add_run_options(p, **kinds)
    return RunOptions.from_args(p.parse_args(argv))


def test_run_options_round_trip_through_the_command_line():
    """to_argv gives arguments that from_args reads back to the same options (bench starts each
    preset's run from them), and the overrides are the keys the options name."""
    opts = RunOptions(
        views=7,
        view_strategy="even",
        view_indices=[3, 1, 2],
        preset="fast",
        sets=["train.iters=30", "video.paths=turntable,flythrough"],
        seed=4,
        time_budget=1.5,
        outputs=["evaluate", "mesh"],
        force=["train"],
    )
    assert _options(opts.to_argv()) == opts
    assert _options([]) == RunOptions()
    keys = dict(opts.overrides())
    assert keys["views.count"] == 7 and keys["views.strategy"] == "even" and keys["views.indices"] == [3, 1, 2]
    assert keys["seed"] == 4 and keys["train.time_budget_s"] == 90.0 and keys["train.iters"] == 0
    assert _options(["--view-indices", "5,6"]).overrides()[-1] == ("views.strategy", "indices")


def test_run_options_are_declared_once_for_every_verb():
    """run, demo and bench take the same view, --set and seed options from add_run_options; bench
    leaves out only what it sets itself (preset, targets, time budget)."""
    from pipeline.cli import parser

    sub = next(a for a in parser()._actions if isinstance(a, argparse._SubParsersAction)).choices

    def flags(name):
        return {o for a in sub[name]._actions for o in a.option_strings}

    shared = {"--views", "--view-strategy", "--view-indices", "--set", "--seed"}
    own = {"--preset", "--config", "--outputs", "--force", "--time-budget"}
    assert shared | own <= flags("run") and shared | own <= flags("demo")
    assert shared <= flags("bench") and not own & flags("bench")


def test_bad_view_indices_and_stage_names_are_clear_errors():
    with pytest.raises(PipelineError, match="not a list of integers"):
        _options(["--view-indices", "1,x"])
    with pytest.raises(PipelineError, match="unknown stage 'trian'"):
        _options(["--outputs", "trian"])


def test_train_seed_is_refused_with_the_key_to_use(tmp_path):
    """One seed: a config file (or --set) that still sets train.seed stops, naming the key and the
    top-level seed; the top-level seed reaches the trainer."""
    path = tmp_path / "old.yaml"
    path.write_text("seed: 1\ntrain:\n  seed: 3\n  iters: 10\n")
    with pytest.raises(PipelineError, match=r"train\.seed") as err:
        load_config(config_file=path)
    assert "top-level `seed`" in err.value.hint
    with pytest.raises(PipelineError, match=r"train\.seed"):
        build_config(RunOptions(sets=["train.seed=2"]))
    cfg = build_config(RunOptions(seed=5))
    assert "seed" not in asdict(cfg)["train"] and cfg.train.trainer_config(cfg.seed).seed == 5


def test_one_set_of_pose_defaults():
    """The poses section is structure from motion's own settings class, with the defaults a plain
    `run` used (SIFT at 1000 pixels, the matcher chosen by the input kind); every preset loads."""
    assert isinstance(Config().poses, PosesConfig) and Config().poses == PosesConfig()
    assert PosesConfig().max_image_size == 1000 and PosesConfig().matcher == "auto"
    assert PosesConfig().resolved("video").matcher == "sequential"
    assert PosesConfig().resolved("photos").matcher == "retrieval"
    assert PosesConfig(matcher="sequential").resolved("photos").matcher == "sequential"
    for name in available_presets():
        assert isinstance(load_config(name).poses, PosesConfig)
    assert load_config("fast").poses.max_image_size == 800
    with pytest.raises(PipelineError, match="poses.camera_model"):
        load_config(overrides=[parse_set("poses.camera_model=FISHEYE")])


def test_every_stage_is_one_registered_module():
    """Each REGISTRY entry is a module exporting its spec under its own name; build_stages builds
    them all (poses only where structure from motion runs) and each gets a typed configuration."""
    from pipeline.stages import REGISTRY, STAGE_NAMES, Plan, build_stages, specs

    assert [s.name for s in specs()] == list(REGISTRY) == STAGE_NAMES
    assert all(s.outputs for s in specs())
    for kind, has_poses in (("photos", True), ("blender", False)):
        plan = Plan(load_config(), Path("x"), kind)
        names = [s.name for s in build_stages(plan)]
        assert ("poses" in names) == has_poses and len(names) == len(REGISTRY) - (not has_poses)
        for spec in specs():
            if spec.applies(plan):
                assert not isinstance(spec.config(plan), dict)


def test_handoffs_write_what_the_stages_always_wrote(tmp_path):
    """Field order, the keys left out where None, and the numpy scalars of the writers."""
    import numpy as np

    from pipeline.handoffs import Ingest, MeshSummary, VideoSummary, Views

    photos = Ingest("photos", [{"name": "a"}], [], 1600, skipped_non_images=["x.txt"])
    assert list(json.loads(photos.save(tmp_path).read_text())) == [
        "kind",
        "images",
        "rejected",
        "skipped_non_images",
        "max_side",
    ]
    posed = Ingest("posed", [], [], 800, format="blender", skipped_entries=[])
    assert list(posed.to_json()) == ["kind", "format", "images", "rejected", "skipped_entries", "max_side"]
    assert Ingest.load(photos.save(tmp_path)) == photos
    views = Views(["a"], ["b"], [0], [1], "spread", "every posed view not chosen for training")
    assert views.save(tmp_path).read_text() == json.dumps(
        {
            "train": ["a"],
            "heldout": ["b"],
            "train_index": [0],
            "heldout_index": [1],
            "strategy": "spread",
            "heldout_source": "every posed view not chosen for training",
            "notes": [],
        },
        indent=1,
    )
    stats = {"vertices": 3, "volume": 0.0, "bounds": [], "level": np.float32(0.5)}
    mesh = MeshSummary(stats, "capture", {"from_photos": 1}, None, None, 2.0, [[0.0] * 3] * 2)
    text = mesh.save(tmp_path).read_text()
    assert list(json.loads(text)) == [
        "vertices",
        "volume",
        "bounds",
        "level",
        "frame",
        "colors",
        "refined",
        "heldout_check",
    ]
    assert MeshSummary.load(tmp_path).save(tmp_path / "again.json").read_text() == text
    assert MeshSummary.load(tmp_path).vertices == 3
    assert list(VideoSummary(paths={}).to_json()) == ["paths", "videos"]
