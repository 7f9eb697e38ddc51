"""Typed configuration: defaults, presets, `--set` overrides and the errors for bad keys and values."""

from __future__ import annotations

import dataclasses
import math
import typing

import pytest
import yaml

from pipeline.config import CONFIG_DIR, Config, available_presets, load_config, parse_set
from pipeline.config_check import RANGES
from pipeline.errors import PipelineError


def _get(cfg, dotted: str):
    obj = cfg
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def _flatten(data: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in data.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def test_defaults_are_the_dataclass_defaults_plus_default_yaml():
    """With no preset, the config equals the dataclass defaults with configs/rtrf.yaml applied
    on top, and every value keeps its declared type."""
    cfg = load_config()
    assert isinstance(cfg, Config)
    base = Config()
    overridden = _flatten(yaml.safe_load((CONFIG_DIR / "rtrf.yaml").read_text()))
    for key, value in _flatten(cfg.to_dict()).items():
        expected = overridden.get(key, _get(base, key))
        assert value == expected, key
    assert isinstance(cfg.train.iters, int) and cfg.train.iters == 15000
    assert isinstance(cfg.train.lr_grid, float)
    assert cfg.views.count == 10 and cfg.views.strategy == "spread"


def test_preset_list_matches_the_configs_folder():
    """The presets named by available_presets() are exactly configs/*.yaml, and include the three
    the project promises (the method, its baselines, fast)."""
    names = available_presets()
    assert names == sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))
    assert {"rtrf", "rtrf-paper", "coord-mlp", "rtrf-no-curriculum", "fast"} <= set(names)


@pytest.mark.parametrize("preset", sorted(p.stem for p in CONFIG_DIR.glob("*.yaml")))
def test_each_preset_loads_with_every_yaml_value_applied(preset):
    """Each preset loads, and every key its YAML file sets has that value in the loaded config
    (ints stay ints, numbers become floats where the field is a float)."""
    cfg = load_config(preset)
    data = yaml.safe_load((CONFIG_DIR / f"{preset}.yaml").read_text()) or {}
    for key, value in _flatten(data).items():
        got = _get(cfg, key)
        if isinstance(got, float):
            assert got == pytest.approx(float(value)), key  # float() of the YAML number: exact, rel 1e-6 loose
        else:
            assert got == value, key


def test_fast_preset_differs_from_default():
    """The fast preset really is smaller than the default (fewer steps, smaller model)."""
    fast, default = load_config("fast"), load_config("rtrf")
    assert fast.train.iters < default.train.iters
    assert fast.model.channels < default.model.channels
    assert fast.train.max_side < default.train.max_side


def test_set_override_changes_the_value_and_nothing_else():
    """`train.iters=2000` sets train.iters to the integer 2000 and leaves every other key as the
    preset had it."""
    assert parse_set("train.iters=2000") == ("train.iters", 2000)
    base = load_config("fast")
    cfg = load_config("fast", overrides=[parse_set("train.iters=2000")])
    assert cfg.train.iters == 2000 and isinstance(cfg.train.iters, int)
    a, b = _flatten(base.to_dict()), _flatten(cfg.to_dict())
    assert {k for k in a if a[k] != b[k]} == {"train.iters"}


@pytest.mark.parametrize(
    "item, key, expected",
    [
        ("mesh.resolution=32", "mesh.resolution", 32),
        ("train.lr_grid=0.01", "train.lr_grid", 0.01),
        ("train.lr_grid=1", "train.lr_grid", 1.0),  # an int where a float is declared
        ("train.iters=300.0", "train.iters", 300),  # a whole float where an int is declared
        ("video.depth=false", "video.depth", False),
        ("train.device=cpu", "train.device", "cpu"),
        ("views.indices=3,1,4", "views.indices", [3, 1, 4]),
        ("views.indices=[2, 7]", "views.indices", [2, 7]),
        ("views.indices=5", "views.indices", [5]),  # a single number becomes a one-item list
        ("train.upsample_at=[]", "train.upsample_at", []),
        ("seed=7", "seed", 7),
    ],
)
def test_set_values_are_read_as_yaml_and_coerced(item, key, expected):
    """A `--set` value is read as YAML and coerced to the field's declared type."""
    cfg = load_config(overrides=[parse_set(item)])
    got = _get(cfg, key)
    assert got == expected and type(got) is type(expected)


def test_later_overrides_win():
    """Of two overrides of one key, the last one given is the one in effect."""
    cfg = load_config(overrides=[parse_set("train.iters=10"), parse_set("train.iters=20")])
    assert cfg.train.iters == 20


def test_unknown_key_names_it_and_suggests_the_close_one():
    """`train.itres` stops with a PipelineError naming the full key and suggesting `iters`."""
    with pytest.raises(PipelineError) as e:
        load_config(overrides=[parse_set("train.itres=2000")])
    assert "train.itres" in e.value.message
    assert "iters" in e.value.hint
    assert "iters" in str(e.value)


def test_wrong_type_names_the_key_and_the_value():
    """`train.iters=abc` stops with a PipelineError naming the key, what it needs and what it got."""
    with pytest.raises(PipelineError) as e:
        load_config(overrides=[parse_set("train.iters=abc")])
    assert "train.iters" in e.value.message
    assert "integer" in e.value.message and "abc" in e.value.message


@pytest.mark.parametrize(
    "item, key",
    [
        ("train.iters=12.5", "train.iters"),
        ("train.iters=true", "train.iters"),
        ("video.depth=3", "video.depth"),
        ("train.lr_grid=fast", "train.lr_grid"),
        ("views.indices=1,2,x", "views.indices[2]"),
        ("poses.camera_model=7", "poses.camera_model"),
    ],
)
def test_other_wrong_types_name_the_key(item, key):
    """Non-whole floats for ints, bools given as numbers, text for numbers, a bad list item: each
    names the offending key (with the list position for list items)."""
    with pytest.raises(PipelineError) as e:
        load_config(overrides=[parse_set(item)])
    assert f"'{key}'" in e.value.message


@pytest.mark.parametrize(
    "item, key",
    [
        ("train.iters=-1", "train.iters"),
        ("video.fps=-1", "video.fps"),
        ("train.time_budget_s=-5", "train.time_budget_s"),
        ("train.time_budget_s=.inf", "train.time_budget_s"),
        ("mesh.resolution=4", "mesh.resolution"),
        ("mesh.max_faces=-1", "mesh.max_faces"),
        ("mesh.max_faces=3", "mesh.max_faces"),
        ("views.strategy=best", "views.strategy"),
        ("train.device=tpu", "train.device"),
        ("train.depth_weight=-1", "train.depth_weight"),
        ("train.depth_weight_final=0", "train.depth_weight_final"),  # a geometric fade cannot reach 0
        ("train.distortion_weight=-0.01", "train.distortion_weight"),
        ("mesh.colors=texture", "mesh.colors"),
        ("mesh.refine=-0.01", "mesh.refine"),
        ("mesh.refine=0.5", "mesh.refine"),
        ("mesh.smooth=-1", "mesh.smooth"),
        ("train.depth_sigma=0", "train.depth_sigma"),
        ("model.density_planes=both", "model.density_planes"),
        ("model.mlp_density=false model.density_planes=none", "model.mlp_density"),
    ],
)
def test_out_of_range_values_name_the_key(item, key):
    """Values of the right type but outside what the stages accept (non-positive counts, too small
    a mesh grid or face budget, an unknown choice) are refused with the key named."""
    with pytest.raises(PipelineError) as e:
        load_config(overrides=[parse_set(i) for i in item.split()])
    assert key in e.value.message


def test_set_without_equals_is_refused():
    """`--set train.iters` (no value) is refused with the item quoted and the right form shown."""
    with pytest.raises(PipelineError) as e:
        parse_set("train.iters")
    assert "train.iters" in e.value.message and "key=value" in e.value.message


def test_unknown_top_level_section_names_it_and_suggests():
    """An unknown section (`trian.iters`) names the section and suggests `train`."""
    with pytest.raises(PipelineError) as e:
        load_config(overrides=[parse_set("trian.iters=5")])
    assert "'trian'" in e.value.message
    assert "train" in e.value.hint


def test_unknown_nested_section_names_the_full_key():
    """A key one level below a real section that does not exist (`train.schedule.warmup`) names
    the full path up to the unknown part."""
    with pytest.raises(PipelineError) as e:
        load_config(overrides=[parse_set("train.schedule.warmup=5")])
    assert "train.schedule" in e.value.message


def test_nesting_below_a_value_names_the_key():
    """`train.iters.x=3` treats a plain value as a section: refused, naming train.iters."""
    with pytest.raises(PipelineError) as e:
        load_config(overrides=[parse_set("train.iters.x=3")])
    assert "train.iters" in e.value.message


def test_section_given_a_scalar_names_the_section(tmp_path):
    """A config file with `train: 5` says the section `train` must be a mapping, naming it."""
    path = tmp_path / "c.yaml"
    path.write_text("train: 5\n")
    with pytest.raises(PipelineError) as e:
        load_config(config_file=path)
    assert "'train'" in e.value.message and "mapping" in e.value.message


def test_config_file_applies_values_and_unknown_nested_key_in_file(tmp_path):
    """A config file's values are applied over the dataclass defaults; an unknown key in one of its
    sections names `section.key` and suggests the close one."""
    good = tmp_path / "good.yaml"
    good.write_text("train:\n  iters: 77\nmesh:\n  resolution: 40\n")
    cfg = load_config(config_file=good)
    assert cfg.train.iters == 77 and cfg.mesh.resolution == 40
    assert cfg.model.channels == Config().model.channels  # rtrf.yaml is not applied under --config

    bad = tmp_path / "bad.yaml"
    bad.write_text("mesh:\n  resolutoin: 40\n")
    with pytest.raises(PipelineError) as e:
        load_config(config_file=bad)
    assert "mesh.resolutoin" in e.value.message and "resolution" in e.value.hint


def test_config_file_that_is_not_yaml_names_the_file(tmp_path):
    """A config file with broken YAML syntax is refused with the file's path in the message."""
    path = tmp_path / "broken.yaml"
    path.write_text("train: [1, 2\n  iters: {\n")
    with pytest.raises(PipelineError) as e:
        load_config(config_file=path)
    assert str(path) in e.value.message and "YAML" in e.value.message


def test_config_file_that_is_plain_text_names_the_file(tmp_path):
    """A text file that parses as a YAML scalar (not a mapping) is refused naming the file."""
    path = tmp_path / "notes.txt"
    path.write_text("these are not settings\n")
    with pytest.raises(PipelineError) as e:
        load_config(config_file=path)
    assert str(path) in e.value.message


def test_missing_config_file_names_the_file(tmp_path):
    """A --config path that does not exist is refused naming the path."""
    path = tmp_path / "nope.yaml"
    with pytest.raises(PipelineError) as e:
        load_config(config_file=path)
    assert str(path) in e.value.message


def test_empty_config_file_gives_dataclass_defaults(tmp_path):
    """An empty config file is an empty mapping: the dataclass defaults."""
    path = tmp_path / "empty.yaml"
    path.write_text("")
    assert load_config(config_file=path) == Config()


def test_binary_config_file_names_the_file(tmp_path):
    """A binary file passed as the config (a photo, a checkpoint) is refused with a PipelineError
    naming the file, not an uncaught UnicodeDecodeError."""
    path = tmp_path / "photo.yaml"
    path.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(PipelineError) as e:
        load_config(config_file=path)
    assert str(path) in e.value.message


def test_unknown_preset_names_it_and_lists_the_valid_ones():
    """An unknown preset names the preset, suggests the close one and lists every valid preset."""
    with pytest.raises(PipelineError) as e:
        load_config("fsat")
    assert "'fsat'" in e.value.message
    assert "fast" in e.value.hint
    for name in available_presets():
        assert name in e.value.hint


def test_preset_and_config_together_are_refused(tmp_path):
    """--preset and --config are exclusive: both given is an error naming both options."""
    path = tmp_path / "c.yaml"
    path.write_text("seed: 1\n")
    with pytest.raises(PipelineError) as e:
        load_config("fast", path)
    assert "--preset" in e.value.message and "--config" in e.value.message


def test_config_round_trips_through_yaml(tmp_path):
    """The effective config written as YAML (what `run` stores in OUT/config.yaml) loads back as
    the same config with --config."""
    cfg = load_config("fast", overrides=[parse_set("train.iters=123"), parse_set("views.indices=1,2")])
    path = tmp_path / "effective.yaml"
    path.write_text(yaml.safe_dump(dataclasses.asdict(cfg), sort_keys=False))
    assert load_config(config_file=path) == cfg


def test_set_accepts_exponent_notation_for_floats():
    """`--set train.lr_grid=1e-3` (how learning rates are usually written) sets 0.001."""
    cfg = load_config(overrides=[parse_set("train.lr_grid=1e-3")])
    assert cfg.train.lr_grid == pytest.approx(1e-3)  # float("1e-3"): exact


def test_malformed_list_value_is_a_pipeline_error():
    """A typo in a list value (`views.indices=[1,2`, no closing bracket) is a PipelineError naming
    the key, not an uncaught YAML parser error."""
    with pytest.raises(PipelineError) as e:
        load_config(overrides=[parse_set("views.indices=[1,2")])
    assert "views.indices" in e.value.message


def test_paper_preset_keeps_the_reference_sampling_and_occupancy():
    """The paper preset states the reference's own sampling and occupancy values, so it does not
    inherit the CPU-tuned defaults: alpha threshold 1e-4, half-voxel steps and no binding sample
    cap (the reference reaches about 692 samples per diagonal at 200^3), two occupancy updates."""
    cfg = load_config("rtrf-paper")
    # the preset's literals read back through float(): exact, so the defaults (rel 1e-6) are loose
    assert cfg.train.occupancy_threshold == pytest.approx(1e-4)
    assert cfg.train.step_ratio == 0.5 and cfg.train.max_samples >= 692
    assert cfg.train.occupancy_at == pytest.approx([0.06667, 0.13333])
    assert cfg.train.voxels_final == 200**3 and cfg.model.channels == 48 and cfg.model.mlp_width == 256


def test_distortion_loss_is_on_in_the_static_presets_and_off_where_figures_were_measured_without():
    """mip-NeRF 360's distortion loss is a default of the static schedule (0.05, shared by the
    baselines so that presets compare at equal schedule; the plan leaves it out for masked images,
    tests/test_scene_needs.py); the reference presets (which have none) and the dynamic presets
    (whose figures were measured without it) state 0."""
    for name in ("rtrf", "rtrf-no-curriculum", "tensorf-vm", "coord-mlp", "demo", "fast"):
        assert load_config(name).train.distortion_weight == pytest.approx(0.05), name
    for name in ("rtrf-paper", "rtrf-dynamic", "rtrf-dynamic-paper", "rtrf-dynamic-no-curriculum", "hexplane"):
        assert load_config(name).train.distortion_weight == 0.0, name


def test_training_needs_a_limit():
    """train.iters = 0 (no step limit) is fine with a time budget, and refused without one: the
    message names both keys and how to set either."""
    cfg = load_config(overrides=[parse_set("train.iters=0")])
    assert cfg.train.iters == 0 and cfg.train.time_budget_s == 1080
    with pytest.raises(PipelineError) as e:
        load_config(overrides=[parse_set("train.iters=0"), parse_set("train.time_budget_s=0")])
    assert "train.iters" in e.value.message and "train.time_budget_s" in e.value.message
    assert "--time-budget" in e.value.hint


# -- every numeric key's range -------------------------------------------------------------------


def _numeric_keys() -> list[tuple[str, type, bool]]:
    """(dotted key, int or float, is a list) of every numeric key of Config, sections walked."""
    out = []

    def walk(cls, prefix: str) -> None:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            tp = hints[f.name]
            if dataclasses.is_dataclass(tp):
                walk(tp, f"{prefix}{f.name}.")
                continue
            is_list = typing.get_origin(tp) is list
            item = typing.get_args(tp)[0] if is_list else tp
            if item in (int, float):
                out.append((f"{prefix}{f.name}", item, is_list))

    walk(Config, "")
    return out


NUMERIC_KEYS = _numeric_keys()

ALLOWS_MINUS_ONE = {"model.density_shift": "a shift of softplus's input, so any finite number (default -10)"}
"""The numeric keys for which -1 is a legitimate value, each with why; NaN and inf no float allows."""


def _bad_values(key: str, item: type, is_list: bool) -> list:
    """Clearly out-of-range values for a key: -1 (unless allowed), and NaN, inf and -inf for floats;
    a list key gets each as its one item."""
    bad = [] if key in ALLOWS_MINUS_ONE else [-1]
    if item is float:
        bad += [math.nan, math.inf, -math.inf]
    return [[v] for v in bad] if is_list else bad


def test_every_numeric_key_has_a_range():
    """A numeric key added to a config dataclass must get its allowed range in RANGES (the poses
    section's are checked by `PosesConfig.check`); and RANGES names no key that does not exist."""
    keys = {k for k, _, _ in NUMERIC_KEYS}
    assert sorted(k for k in keys if k not in RANGES and not k.startswith("poses.")) == []
    assert sorted(set(RANGES) - keys) == []


@pytest.mark.parametrize(
    "key, bad",
    [(key, v) for key, item, is_list in NUMERIC_KEYS for v in _bad_values(key, item, is_list)],
    ids=str,
)
def test_every_numeric_key_refuses_a_clearly_out_of_range_value(key, bad):
    """-1 (where the key does not allow it), NaN and +-inf set on any numeric key of any section stop
    load_config with a PipelineError naming the key and, for the keys of RANGES, the allowed range."""
    with pytest.raises(PipelineError) as e:
        load_config(overrides=[(key, bad)])
    assert f"'{key}" in e.value.message, e.value.message
    if key in RANGES:
        assert str(RANGES[key]) in e.value.message, e.value.message


@pytest.mark.parametrize(
    "item, key, allowed",
    [
        ("train.lr_grid=0", "train.lr_grid", "(0, inf)"),
        ("train.lr_net=-1e-3", "train.lr_net", "(0, inf)"),
        ("train.lr_final_factor=1.5", "train.lr_final_factor", "(0, 1]"),
        ("train.lr_final_factor=0", "train.lr_final_factor", "(0, 1]"),
        ("train.upsample_at=[0.5,1.5]", "train.upsample_at[1]", "[0, 1]"),
        ("train.occupancy_threshold=1", "train.occupancy_threshold", "[0, 1)"),
        ("train.max_bad_steps=0", "train.max_bad_steps", "[1, inf)"),
        ("train.eval_views=-2", "train.eval_views", "[0, inf)"),
        ("model.sh_degree=4", "model.sh_degree", "[0, 3]"),
        ("model.init_std=0", "model.init_std", "(0, inf)"),
        ("model.curriculum_end=1.5", "model.curriculum_end", "[0, 1]"),
        ("model.color_width=0", "model.color_width", "[1, inf)"),
        ("video.crf=52", "video.crf", "[0, 51]"),
        ("video.max_side=-1", "video.max_side", "[0, inf)"),
        ("seed=-1", "seed", "[0, 2147483647]"),
        ("frame.camera_radius=0", "frame.camera_radius", "(0, inf)"),
        ("frame.box_padding=2", "frame.box_padding", "[0, 1]"),
        ("frame.box_percentiles=[-5,99]", "frame.box_percentiles[0]", "[0, 100]"),
        ("mesh.level_alpha=1", "mesh.level_alpha", "[0, 1)"),
        ("mesh.min_component_fraction=1", "mesh.min_component_fraction", "[0, 1)"),
        ("mesh.fill_radius=0.5", "mesh.fill_radius", "[0, 0.5)"),
        ("mesh.max_faces=3", "mesh.max_faces", "0 or [4, inf)"),
        ("mesh.time=.nan", "mesh.time", "[0, 1]"),
        ("views.indices=-1,2", "views.indices[0]", "[0, inf)"),
        ("ingest.min_images=0", "ingest.min_images", "[1, inf)"),
        ("ingest.video_fps=.inf", "ingest.video_fps", "(0, inf)"),
        ("report.thumbnails=-1", "report.thumbnails", "[0, inf)"),
        ("poses.max_mean_reprojection_px=.inf", "poses.max_mean_reprojection_px", "(0, inf)"),
    ],
)
def test_out_of_range_value_names_the_key_and_the_allowed_range(item, key, allowed):
    """Keys nothing checked before (learning rates, decay, widths, SH degree, crf, the seed, the
    frame's radius and padding, mesh fractions) and infinite or NaN floats: the message names the
    key (with the list position for a list item) and the allowed range; the hint gives the default."""
    with pytest.raises(PipelineError) as e:
        load_config(overrides=[parse_set(item)])
    assert f"'{key}'" in e.value.message and allowed in e.value.message, e.value.message
    assert "default" in e.value.hint


@pytest.mark.parametrize(
    "items, key",
    [
        (["train.voxels_init=4096", "train.voxels_final=512"], "train.voxels_final"),
        (["model.curriculum_start=0.6", "model.curriculum_end=0.5"], "model.curriculum_end"),
        (["train.upsample_at=[0.5,0.2]"], "train.upsample_at"),
        (["train.occupancy_at=[0.3,0.1,0.2]"], "train.occupancy_at"),
        (["train.batch_rays=100", "train.nproc=3"], "train.batch_rays"),
        (["views.strategy=indices"], "views.indices"),
        (["views.indices=1,1"], "views.indices"),
    ],
)
def test_keys_out_of_order_with_each_other_are_refused(items, key):
    """Values each in range but wrong together: a grid that would coarsen, a curriculum that ends
    before it starts, progress points out of order (their events fire in list order), a batch that
    does not split over the processes, the indices strategy without indices, an index twice."""
    with pytest.raises(PipelineError) as e:
        load_config(overrides=[parse_set(i) for i in items])
    assert f"'{key}'" in e.value.message, e.value.message


def test_the_ends_of_the_ranges_are_accepted():
    """The closed ends of the ranges load: 0 where a key says 0 switches it off, 1 for fractions."""
    ends = ["mesh.max_faces=0", "mesh.time=1", "train.lr_final_factor=1", "frame.box_padding=0", "video.crf=0"]
    ends += ["train.eval_views=0", "model.sh_degree=0", "train.upsample_at=[]", "seed=2147483647"]
    cfg = load_config(overrides=[parse_set(i) for i in ends])
    assert cfg.mesh.max_faces == 0 and cfg.train.lr_final_factor == 1 and cfg.seed == 2**31 - 1
