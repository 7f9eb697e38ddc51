"""What a scene needs, decided from the scene (the plan's "leave out what a given scene does not
need"): the model of the space outside the box. Each choice comes with its reason, which the train
stage logs and writes to train.json."""

from __future__ import annotations

import numpy as np

from rtrf.background import BACKGROUND_COLORS, CONTRACTED

from ..handoffs import Scene

CAMERA_REACH = 1.5
"""Unmasked images whose cameras stand (median) within this many box half-sizes of the box's centre
(the max norm in box coordinates, 1 on the box's faces) look out past the box at a larger scene:
the field then covers all of space, contracted. Cameras further out look in at a scene their box
bounds (an object before a distant backdrop), which a learned colour per direction completes."""


def camera_reach(scene: Scene) -> float:
    """The median over cameras of |centre|_inf in box coordinates ([-1, 1]^3 is the box)."""
    box = np.asarray(scene.aabb, np.float64)
    centres = np.array([np.asarray(c["c2w"], np.float64)[:3, 3] for c in scene.cameras])
    return float(np.median(np.abs((centres - box.mean(0)) / ((box[1] - box[0]) / 2)).max(1)))


def background_for(scene: Scene, choice: str) -> tuple[str, str]:
    """The background model of the space outside the box and why: masked data composite over their
    colour; unmasked images get a learned colour per direction, behind a field over all of space
    (CONTRACTED) when their cameras stand near or inside the box (`CAMERA_REACH`)."""
    if choice != "auto":
        return choice, f"train.background is {choice}"
    if scene.background in BACKGROUND_COLORS:
        return scene.background, f"the images are masked and composited over {scene.background}"
    reach = camera_reach(scene)
    if reach <= CAMERA_REACH:
        return CONTRACTED, (
            f"the cameras stand within {reach:.2f} box half-sizes of its centre (<= {CAMERA_REACH:g}): they "
            f"look out past the box, so the field covers all of space, contracted, with a learned colour "
            f"per direction beyond"
        )
    return "learned", (
        f"the cameras look in from {reach:.2f} box half-sizes (> {CAMERA_REACH:g}): the box bounds the "
        f"scene, a learned colour per direction is what lies outside"
    )
