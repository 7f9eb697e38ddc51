"""What the plan gives a run: the background model (masked data need none, unmasked images a colour
per direction; a field over all of space, contracted, on request) and the channel curriculum (only on
runs as long as the reference's)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from pipeline.handoffs import Scene
from pipeline.stages.needs import CURRICULUM_MIN_STEPS, background_for, curriculum_for, density_for, distortion_for
from rtrf.background import CONTRACTED, make_background
from rtrf.fields import FieldConfig
from rtrf.model import SceneModel

BOX = [[-1.0, -1.0, -0.5], [1.0, 1.0, 0.5]]


def _scene(radius: float, background: str = "none") -> Scene:
    """Eight cameras on a horizontal circle of `radius` about the box's centre, looking at it."""
    cams = []
    for k in range(8):
        a = 2 * np.pi * k / 8
        c = np.array([radius * np.cos(a), radius * np.sin(a), 0.0])
        fwd = -c / np.linalg.norm(c)
        right = np.cross(fwd, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        c2w = np.eye(4)
        c2w[:3, :3] = np.stack([right, np.cross(fwd, right), fwd], 1)
        c2w[:3, 3] = c
        cams.append({"width": 8, "height": 6, "fx": 8.0, "fy": 8.0, "cx": 4.0, "cy": 3.0, "c2w": c2w.tolist()})
    n = len(cams)
    names = [f"v{k}" for k in range(n)]
    return Scene(
        names, names, names, [""] * n, background, "photos", None, BOX, np.eye(4).tolist(), [0, 0, 1], cams, []
    )


def test_masked_data_get_their_colour_and_no_background_model():
    kind, why = background_for(_scene(1.2, background="white"), "auto")
    assert kind == "white" and "masked" in why


@pytest.mark.parametrize("radius", [0.8, 3.0])  # cameras inside the box and looking in from outside
def test_unmasked_images_get_a_colour_per_direction_and_the_reason_names_the_alternative(radius):
    kind, why = background_for(_scene(radius), "auto")
    assert kind == "learned" and "unmasked" in why and CONTRACTED in why


def test_the_configured_background_overrides_the_plan():
    assert background_for(_scene(0.5), "learned") == ("learned", "train.background is learned")


def test_a_contracted_model_is_rebuilt_contracted_from_its_checkpoint_arguments():
    aabb = torch.tensor(BOX)
    m = SceneModel(
        FieldConfig(channels=2, mlp_width=8, color_width=8), aabb, [8, 8, 8], CONTRACTED, [8, 8, 8], outer_samples=4
    )
    again = SceneModel.from_args(json.loads(json.dumps(m.constructor_args())))
    assert again.field.contracted and again.occupancy.contracted and again.sampler.outer_samples == 4
    bounded = SceneModel(
        FieldConfig(channels=2, mlp_width=8, color_width=8), aabb, [8, 8, 8], "learned", [8, 8, 8], outer_samples=4
    )
    assert not bounded.field.contracted and bounded.sampler.outer_samples == 0
    assert type(make_background(CONTRACTED)) is type(make_background("learned"))


CURRICULAR = FieldConfig(curriculum_start=0.1, curriculum_end=0.5)


@pytest.mark.parametrize("steps", [0, 1000, 5000, CURRICULUM_MIN_STEPS - 1])
def test_a_short_run_leaves_the_curriculum_out_and_says_why(steps):
    model, why = curriculum_for(CURRICULAR, steps, "auto")
    assert model.curriculum_start == model.curriculum_end  # every channel on from the first step
    assert "left out" in why and str(CURRICULUM_MIN_STEPS) in why
    assert CURRICULAR.curriculum_end == 0.5  # the configured model is not changed in place


def test_a_run_as_long_as_the_reference_keeps_the_curriculum():
    model, why = curriculum_for(CURRICULAR, CURRICULUM_MIN_STEPS, "auto")
    assert model == CURRICULAR and "0.1-0.5" in why


def test_train_curriculum_always_keeps_it_on_a_short_run_and_off_stays_off():
    assert curriculum_for(CURRICULAR, 1000, "always")[0] == CURRICULAR
    off = FieldConfig(curriculum_start=0.0, curriculum_end=0.0)
    assert curriculum_for(off, 10**6, "always") == (
        off,
        "off in this configuration (model.curriculum_start == model.curriculum_end)",
    )


NO_CURRICULUM = FieldConfig(curriculum_start=0.0, curriculum_end=0.0)


@pytest.mark.parametrize("views", [1, 3, 4])
def test_sparse_views_leave_the_mlps_density_out_and_say_why(views):
    model, why = density_for(NO_CURRICULUM, views, 4)
    assert not model.mlp_density and model == replace(NO_CURRICULUM, mlp_density=False)
    assert f"{views} training views, at most train.sparse_views (4)" in why
    assert NO_CURRICULUM.mlp_density  # the configured model is not changed in place


@pytest.mark.parametrize(
    "model, views, sparse_views, says",
    [
        (NO_CURRICULUM, 5, 4, "more than train.sparse_views (4)"),
        (NO_CURRICULUM, 2, 0, "more than train.sparse_views (0)"),  # 0: never
        # before its channels fade in the curriculum zeroes the shared planes: o0 is all the density
        (FieldConfig(curriculum_start=0.1, curriculum_end=0.5), 4, 4, "channel curriculum"),
        (replace(NO_CURRICULUM, mlp_density=False, density_planes="separate"), 8, 4, "model.mlp_density is false"),
    ],
)
def test_the_mlps_density_stays_as_configured_where_views_or_the_field_need_it(model, views, sparse_views, says):
    kept, why = density_for(model, views, sparse_views)
    assert kept == model and says in why


@pytest.mark.parametrize(
    "other",
    [
        replace(NO_CURRICULUM, kind="tensorf-vm"),  # no MLP density
        replace(NO_CURRICULUM, kind="rtrf-dynamic"),  # as configured: unmeasured at so few frames
        replace(NO_CURRICULUM, density_planes="none"),  # o0 is the whole density (rtrf-paper) ...
        replace(NO_CURRICULUM, use_planes=False),  # ... and coord-mlp's
    ],
)
def test_only_the_static_rtrf_field_with_plane_density_has_the_choice(other):
    assert density_for(other, 3, 4) == (other, None)


def test_the_distortion_loss_is_left_out_for_masked_images_trained_over_random_colours():
    """Masked images trained over a random colour per ray get no distortion loss (the random
    colour already clears floaters), and the reason says so; unmasked images keep the configured
    weight; a weight of 0 is off for both."""
    weight, why = distortion_for(0.05, random_background=True)
    assert weight == 0.0 and "masked" in why and "random colour" in why
    weight, why = distortion_for(0.05, random_background=False)
    assert weight == 0.05 and "unmasked" in why
    assert distortion_for(0.0, random_background=False) == (0.0, "off (train.distortion_weight is 0)")
