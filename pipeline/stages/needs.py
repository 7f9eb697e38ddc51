"""What a run needs, decided from its scene and schedule (the plan's "leave out what a given scene
does not need"): the model of the space outside the box, the channel-wise curriculum, the mixing
MLP's share of the density at sparse views, and the distortion loss. Each
choice comes with its reason, which the train stage logs and writes to train.json."""

from __future__ import annotations

from dataclasses import replace

from rtrf.background import BACKGROUND_COLORS, CONTRACTED
from rtrf.fields import FIELD_KINDS, FieldConfig
from rtrf.fields.rtrf import RTRFField

from ..handoffs import Scene


def background_for(scene: Scene, choice: str) -> tuple[str, str]:
    """The background model of the space outside the box and why: masked data composite over their
    colour; unmasked images get a learned colour per direction. A field over all of space
    (CONTRACTED) is the user's choice (train.background=contracted): on the fox, whose cameras stand
    inside the scene, it has not yet paid at equal time (BENCHMARKS.md), so the plan does not pick it."""
    if choice != "auto":
        return choice, f"train.background is {choice}"
    if scene.background in BACKGROUND_COLORS:
        return scene.background, f"the images are masked and composited over {scene.background}"
    return "learned", (
        "the images are unmasked: a learned colour per direction stands for what lies outside the box "
        f"(train.background={CONTRACTED} makes the field cover all of space instead)"
    )


CURRICULUM_MIN_STEPS = 30000
"""The channel-wise curriculum is kept on runs planned for at least this many steps: the
reference's 30k, the length at which the paper shows it paying on sparse views. On shorter runs
its coordinate-network phase and slow fade-in cost more than they give back: in BENCHMARKS.md's
sparse-view table (3, 4 and 8 views of lego and of freshly rendered rings, 4 minutes each, thirty-first
session) the same field without it is ahead on all six, by 4.5 to 9.1 dB on lego and 0.2 to 2.6 dB
on the rings."""


def curriculum_for(model: FieldConfig, steps: int, choice: str) -> tuple[FieldConfig, str]:
    """The field's configuration with or without its curriculum, and why. steps: the run's step
    limit (train.iters, 0 = none: a run limited by its clock alone); choice: train.curriculum,
    "auto" (the rule of CURRICULUM_MIN_STEPS) or "always" (as the model section configures it, on any run)."""
    if model.curriculum_start == model.curriculum_end:
        return model, "off in this configuration (model.curriculum_start == model.curriculum_end)"
    if choice == "always":
        return (
            model,
            f"train.curriculum is always: channels fade in over {model.curriculum_start:g}-{model.curriculum_end:g}",
        )
    if steps >= CURRICULUM_MIN_STEPS:
        return model, (
            f"the run is planned for {steps} steps (>= {CURRICULUM_MIN_STEPS}, the reference's length, at which "
            f"it pays): channels fade in over {model.curriculum_start:g}-{model.curriculum_end:g}"
        )
    planned = f"{steps} steps" if steps > 0 else "no step limit (its clock ends it)"
    return replace(model, curriculum_start=0.0, curriculum_end=0.0), (
        f"left out on a run of {planned}, under the {CURRICULUM_MIN_STEPS} at which it pays: every plane "
        f"channel is on from the first step (train.curriculum=always keeps it)"
    )


def density_for(model: FieldConfig, views: int, sparse_views: int) -> tuple[FieldConfig, str | None]:
    """The field's configuration with or without the mixing MLP's o0 in its density, and why (None
    where there is no choice: only the static rtrf field with planes in its density has it;
    tensorf-vm has no MLP density, without such planes o0 is the whole density, and the dynamic
    kinds keep theirs as configured, unmeasured at so few frames). views: the run's training views;
    sparse_views: train.sparse_views, at or below which o0 is left out.

    The planes' summed density is held empty by L1 and TV wherever no photo asks otherwise; the
    MLP's o0 has no such term, so with few views it can put density wherever only one view looks
    and explain that view's pixels with it (floaters). At equal time (5 minutes, BENCHMARKS.md,
    twenty-third session), the density without o0: 4 views, the fresh rings +2.09 dB and lego
    +0.16; 8 views, lego -0.45, the fresh rings -0.53 and bowl -0.33; 10 photos, the fox +0.08 and
    the demo -0.04."""
    kind = FIELD_KINDS[model.kind]
    if kind.dynamic or not issubclass(kind, RTRFField) or not model.use_planes or model.density_planes == "none":
        return model, None
    if not model.mlp_density:
        return model, "off in this configuration (model.mlp_density is false)"
    if sparse_views <= 0 or views > sparse_views:
        return model, (
            f"{views} training views, more than train.sparse_views ({sparse_views}): there o0 adds detail "
            "beside the planes' sum"
        )
    if model.density_planes == "shared" and model.curriculum_start != model.curriculum_end:
        return model, (
            f"{views} training views, at most train.sparse_views ({sparse_views}), but the channel curriculum "
            "zeroes the shared planes until they fade in, and their density with them"
        )
    return replace(model, mlp_density=False), (
        f"{views} training views, at most train.sparse_views ({sparse_views}): the density is the planes' "
        "sum alone, which L1 and TV keep empty where only one view looks"
    )


def distortion_for(weight: float, random_background: bool) -> tuple[float, str]:
    """The distortion loss's weight for this scene, and why. Masked images trained over a random
    colour per ray leave it out: a floater there shows against a colour it cannot predict, so the
    random background already clears the fog the loss is for, and the loss only costs detail (lego,
    8 views, 5 minutes: 24.53 dB at 0.01 and 24.34 at 0.05; 24.40 without it and 24.36 at 0.01 in the
    eighteenth session). Unmasked images keep
    `weight` (train.distortion_weight): nothing else stops a veil of floaters standing in for the
    unmodelled world (the fox +1.25 dB at 0.05 against 0.01, the demo +0.16; BENCHMARKS.md,
    nineteenth session)."""
    if weight <= 0:
        return 0.0, "off (train.distortion_weight is 0)"
    if random_background:
        return 0.0, "none, the masked images are trained over a random colour per ray, which already clears floaters"
    return (
        weight,
        f"weight {weight:g}, the images are unmasked: it clears the floaters that would stand in for the world outside",
    )
