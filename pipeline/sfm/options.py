"""Settings and outcome of structure from motion: `PosesConfig` (the `poses` config section) and
`SfmResult` (what `run_sfm` returns)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from pipeline.errors import PipelineError
from rtrf.cameras import Cameras

CAMERA_MODELS = ("SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV")
MATCHERS = ("auto", "exhaustive", "retrieval", "sequential")


@dataclass
class PosesConfig:
    """Settings of structure from motion: the `poses` section of the pipeline's configuration and
    what `run_sfm` reads (its random seed is the run's one seed, passed beside these).

    camera_model: COLMAP camera model to estimate before undistortion. SIMPLE_RADIAL (focal, principal
        point fixed at the centre, one radial term) suits small sets; richer models overfit with few
        photos. One of SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV.
    max_image_size: SIFT extraction works on images resized so their longer side is at most this many
        pixels (keypoints are mapped back to full resolution; outputs stay full size).
    max_num_features: most SIFT features kept per image.
    matcher: "exhaustive" (every pair), "retrieval" (each photo with its `retrieval_neighbours` most
        similar by a coarse match of its strongest features, `retrieval.py`: unordered photo sets,
        every pair for sets of at most retrieval_neighbours + 1), "sequential" (each image against
        the next ones in file-name order; ordered video frames) or "auto" (`resolved`: sequential for
        video frames, retrieval for photos); `run_sfm` needs one of the first three. The sparse
        feature set, which runs when COLMAP's defaults fail, is matched exhaustively (`database.match`).
    retrieval_neighbours: with matcher "retrieval", the partners each photo is matched with at least
        (20: on the fox's 50 photos 617 of the 1225 pairs, and cameras within 0.012 degrees (median)
        of the exhaustive match's, BENCHMARKS.md).
    min_registered_fraction: an attempt passes only if at least this fraction of the input images
        (and at least 3) is registered.
    max_mean_reprojection_px: an attempt passes only if its mean reprojection error (pixels) is at most this.
    """

    camera_model: str = "SIMPLE_RADIAL"
    max_image_size: int = 1000
    max_num_features: int = 8192
    matcher: str = "auto"
    retrieval_neighbours: int = 20
    min_registered_fraction: float = 0.8
    max_mean_reprojection_px: float = 2.0

    def __post_init__(self) -> None:
        self.check()

    def check(self) -> None:
        """PipelineError naming the `poses.` key of a value structure from motion cannot use."""
        if self.camera_model not in CAMERA_MODELS:
            raise PipelineError(
                f"config key 'poses.camera_model' is {self.camera_model!r}", f"use one of: {', '.join(CAMERA_MODELS)}"
            )
        if self.matcher not in MATCHERS:
            raise PipelineError(f"config key 'poses.matcher' is '{self.matcher}'", f"use one of: {', '.join(MATCHERS)}")
        if self.retrieval_neighbours < 2:
            raise PipelineError(
                f"config key 'poses.retrieval_neighbours' is {self.retrieval_neighbours}, below 2",
                "use at least 2 (default 20): each photo needs partners on both sides to join the model",
            )
        if not 0.0 < self.min_registered_fraction <= 1.0:
            raise PipelineError(
                f"config key 'poses.min_registered_fraction' is {self.min_registered_fraction}, not in (0, 1]",
                "use e.g. 0.8",
            )
        if self.max_image_size < 64 or self.max_num_features < 64:
            raise PipelineError(
                "config keys 'poses.max_image_size' and 'poses.max_num_features' must be at least 64",
                "use e.g. max_image_size 1000, max_num_features 8192",
            )
        if not 0 < self.max_mean_reprojection_px < math.inf:  # also refuses NaN
            raise PipelineError(
                f"config key 'poses.max_mean_reprojection_px' is {self.max_mean_reprojection_px}, not in (0, inf)",
                "use a finite number of pixels above 0 (default 2.0)",
            )

    def resolved(self, kind: str) -> PosesConfig:
        """These settings with matcher "auto" made "sequential" for a video's frames (ordered in
        time) and "retrieval" for photos (`kind`: the input kind); an explicit matcher is kept."""
        if self.matcher != "auto":
            return self
        return replace(self, matcher="sequential" if kind == "video" else "retrieval")


@dataclass
class SfmResult:
    """Outcome of `run_sfm`.

    names: registered image names (subset of the input names, input order).
    cameras: undistorted PINHOLE cameras of the registered images, in `names` order, c2w with OpenCV
        axes; sizes are those of the undistorted images `undistorted_dir / name`.
    points: (P, 3) float64 sparse points in the cameras' world frame.
    point_colors: (P, 3) uint8 RGB colours of the points.
    observations: (K, 2) int64, one row per observation of a point in an image: (index into `names`,
        row of `points`); COLMAP's tracks, so a point is listed only in the images it was matched in.
    unregistered: input name -> reason: "no features", "no matches" (no verified pair with any other
        image), "not registered" (matched, but the mapper did not place it) or "left out: <why>"
        (placed by the kept attempt, confirmed by no other, and neither re-localised, `relocalise`,
        nor agreeing where it was placed, `leave_one_out`).
    rung: name of the kept attempt ("incremental", "sparse", "global" or "global-default").
    attempts: one dict per attempt run: name, registered, n_images, n_models, n_points,
        mean_reprojection_error, mean_track_length, min_fraction_in_front (worst camera),
        fraction_in_front (all observations), fraction_looking_at_centroid, passed (bool),
        why_not (list of str, empty when passed), seconds; for attempts compared by `consensus`
        also unconfirmed (camera stems that no other attempt places within `checks.AGREE_DEG`);
        for a kept attempt with unconfirmed cameras also left_out and either relocalised or
        checked_in_place and unchecked (too few matches to test: kept as mapped, with a warning),
        each name -> sentence, and registered_after_relocalisation.
    mean_reprojection_error: of the kept model (after re-localisation), pixels.
    timings: seconds per step (features_*, matches_*, mapping_*, relocalise, check_in_place, undistort, total).
    warnings: e.g. attempts that disagree.
    """

    names: list[str]
    cameras: Cameras
    points: np.ndarray
    point_colors: np.ndarray
    observations: np.ndarray
    unregistered: dict[str, str]
    rung: str
    attempts: list[dict]
    mean_reprojection_error: float
    timings: dict[str, float]
    warnings: list[str] = field(default_factory=list)
