"""Structure from motion with pycolmap (4.2.x): photos -> undistorted pinhole cameras + sparse points.

A ladder of attempts:

1. ``incremental``: default SIFT features, default matching, default incremental mapper. When it
   registers enough images and passes its self-checks it is kept: COLMAP's defaults are reliable
   when the photos overlap well.
2. ``sparse``: the sparse-set preset (COLMAP FAQ): SIFT with affine shape estimation, domain size
   pooling and peak threshold 0.004 (its own feature extraction), guided matching, relaxed two-view
   and initial-pair thresholds, registration thresholds that still refuse weak poses.
3. ``global``: the global (GLOMAP) mapper on the sparse preset's features and matches.
4. ``global-default``: the global mapper on the default features, a third, independent opinion.

When the defaults fail, all of 2-4 run, because "registered" is not "right": on a 10-photo orbit
the sparse preset registered 10/10 with one camera 123 degrees off and passed every check that
looks at one model alone. Self-checks per attempt (``_check``): enough registered images
(``min_registered_fraction``, at least 3), mean reprojection error, mean track length, enough
sparse points per image, every registered camera sees most of its observed points in front of it,
every registered camera looks toward the points' centroid. Among the attempts that pass,
``_consensus`` keeps one that the other attempts confirm camera by camera, the one closest to all
others, and reports every disagreement in ``SfmResult.warnings``.

The kept model is undistorted to PINHOLE with ``pycolmap.undistort_images``; the undistorted images
are written to ``undistorted_dir`` under their original file names (``undistorted_dir / name``,
same format, JPEG at quality 100), sized as the returned cameras say. Poses are converted to the
project's convention: c2w = inverse([cam_from_world; 0 0 0 1]), OpenCV axes.
"""
from __future__ import annotations

import math
import shutil
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from pipeline.errors import PipelineError
from pipeline.pose_eval import camera_disagreement_deg, cameras_from_reconstruction
from rtrf.cameras import Cameras

MIN_IMAGES = 3
"""Fewer photos than this cannot give a checked reconstruction."""
MIN_MEAN_TRACK_LENGTH = 2.5
"""Self-check: mean number of images observing a sparse point (a wrong model has short tracks)."""
MIN_POINTS_PER_IMAGE = 5
"""Self-check: a model needs at least this many sparse points per registered image (a global model
of three far-apart photos once "passed" with one point, and undistortion then failed)."""
MIN_FRACTION_IN_FRONT = 0.5
"""Self-check: every registered camera must have more than this fraction of its observed points in front."""
AGREE_DEG = 5.0
"""Two attempts agree when no shared camera's rotation disagreement (`camera_disagreement_deg`)
exceeds this many degrees; a camera placed wrongly is typically tens of degrees off."""
UNDISTORTED_JPEG_QUALITY = 100

CAMERA_MODELS = ("SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV")
MATCHERS = ("auto", "exhaustive", "sequential")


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
    matcher: "exhaustive" (every pair; photo sets), "sequential" (each image against the next ones
        in file-name order; ordered video frames) or "auto" (`resolved`: sequential for video frames,
        exhaustive for photos); `run_sfm` needs one of the first two.
    min_registered_fraction: an attempt passes only if at least this fraction of the input images
        (and at least 3) is registered.
    max_mean_reprojection_px: an attempt passes only if its mean reprojection error (pixels) is at most this.
    """

    camera_model: str = "SIMPLE_RADIAL"
    max_image_size: int = 1000
    max_num_features: int = 8192
    matcher: str = "auto"
    min_registered_fraction: float = 0.8
    max_mean_reprojection_px: float = 2.0

    def __post_init__(self) -> None:
        self.check()

    def check(self) -> None:
        """PipelineError naming the `poses.` key of a value structure from motion cannot use."""
        if self.camera_model not in CAMERA_MODELS:
            raise PipelineError(f"config key 'poses.camera_model' is {self.camera_model!r}",
                                f"use one of: {', '.join(CAMERA_MODELS)}")
        if self.matcher not in MATCHERS:
            raise PipelineError(f"config key 'poses.matcher' is '{self.matcher}'", f"use one of: {', '.join(MATCHERS)}")
        if not 0.0 < self.min_registered_fraction <= 1.0:
            raise PipelineError(f"config key 'poses.min_registered_fraction' is {self.min_registered_fraction}, "
                                "not in (0, 1]", "use e.g. 0.8")
        if self.max_image_size < 64 or self.max_num_features < 64:
            raise PipelineError("config keys 'poses.max_image_size' and 'poses.max_num_features' must be at least 64",
                                "use e.g. max_image_size 1000, max_num_features 8192")
        if not self.max_mean_reprojection_px > 0:
            raise PipelineError("config key 'poses.max_mean_reprojection_px' must be positive", "use e.g. 2.0")

    def resolved(self, kind: str) -> PosesConfig:
        """These settings with matcher "auto" made "sequential" for a video's frames (ordered in
        time) and "exhaustive" for photos (`kind`: the input kind); an explicit matcher is kept."""
        if self.matcher != "auto":
            return self
        return replace(self, matcher="sequential" if kind == "video" else "exhaustive")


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
        image) or "not registered" (matched, but the mapper did not place it).
    rung: name of the kept attempt ("incremental", "sparse", "global" or "global-default").
    attempts: one dict per attempt run: name, registered, n_images, n_models, n_points,
        mean_reprojection_error, mean_track_length, min_fraction_in_front (worst camera),
        fraction_in_front (all observations), fraction_looking_at_centroid, passed (bool),
        why_not (list of str, empty when passed), seconds; for attempts compared by `_consensus`
        also unconfirmed (camera stems that no other attempt places within AGREE_DEG).
    mean_reprojection_error: of the kept model, pixels.
    timings: seconds per step (features_*, matches_*, mapping_*, undistort, total).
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


# ---------------------------------------------------------------------------------------------
# features and matches


def _extraction_options(pycolmap, options: PosesConfig, sparse: bool):
    ext = pycolmap.FeatureExtractionOptions()
    ext.max_image_size = options.max_image_size
    ext.use_gpu = False
    ext.sift.max_num_features = options.max_num_features
    if sparse:
        ext.sift.estimate_affine_shape = True
        ext.sift.domain_size_pooling = True
        ext.sift.peak_threshold = 0.004
    return ext


def _extract(pycolmap, db_path: Path, image_dir: Path, groups: list[list[str]], options: PosesConfig, seed: int,
             sparse: bool) -> None:
    """SIFT features of every photo into `db_path`, one shared camera per group (`_camera_groups`)."""
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = options.camera_model
    for group in groups:
        pycolmap.set_random_seed(seed)
        pycolmap.extract_features(
            database_path=str(db_path), image_path=str(image_dir), image_names=list(group),
            camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
            extraction_options=_extraction_options(pycolmap, options, sparse), device=pycolmap.Device.cpu)


def _match(pycolmap, db_path: Path, options: PosesConfig, seed: int, sparse: bool) -> None:
    pycolmap.set_random_seed(seed)
    matching = pycolmap.FeatureMatchingOptions()
    matching.use_gpu = False
    verification = pycolmap.TwoViewGeometryOptions()
    verification.ransac.random_seed = seed
    if sparse:
        matching.guided_matching = True
        verification.min_num_inliers = 10
    if options.matcher == "sequential":
        pycolmap.match_sequential(str(db_path), matching_options=matching,
                                  pairing_options=pycolmap.SequentialPairingOptions(),
                                  verification_options=verification, device=pycolmap.Device.cpu)
    else:
        pycolmap.match_exhaustive(str(db_path), matching_options=matching,
                                  pairing_options=pycolmap.ExhaustivePairingOptions(),
                                  verification_options=verification, device=pycolmap.Device.cpu)


def _database_summary(pycolmap, db_path: Path, min_inliers: int) -> tuple[dict[str, int], dict[str, int], int]:
    """(keypoints per image name, verified partners per image name, number of verified pairs)."""
    db = pycolmap.Database.open(str(db_path))
    try:
        images = db.read_all_images()
        name_of = {im.image_id: im.name for im in images}
        keypoints = {im.name: db.num_keypoints_for_image(im.image_id) for im in images}
        partners = {im.name: 0 for im in images}
        pair_ids, inliers = db.read_two_view_geometry_num_inliers()
        n_pairs = 0
        for pair_id, n_in in zip(pair_ids, inliers):
            if n_in < min_inliers:
                continue
            id1, id2 = pycolmap.pair_id_to_image_pair(pair_id)
            n_pairs += 1
            partners[name_of[id1]] += 1
            partners[name_of[id2]] += 1
    finally:
        db.close()
    return keypoints, partners, n_pairs


# ---------------------------------------------------------------------------------------------
# mapping


def _incremental_options(pycolmap, seed: int, sparse: bool, n_images: int):
    opts = pycolmap.IncrementalPipelineOptions()
    opts.random_seed = seed
    opts.mapper.random_seed = seed
    opts.triangulation.random_seed = seed
    opts.min_model_size = MIN_IMAGES
    if sparse:
        opts.min_num_matches = 10
        opts.mapper.init_min_num_inliers = 25
        opts.mapper.init_min_tri_angle = 4.0
        # Relaxed from the defaults (30, 0.25) but stricter than the FAQ's (12, 0.15): weak poses of
        # repetitive texture registered wrongly at the FAQ values (capture-notes).
        opts.mapper.abs_pose_min_num_inliers = 20
        opts.mapper.abs_pose_min_inlier_ratio = 0.2
        if n_images <= 3:
            opts.triangulation.ignore_two_view_tracks = False
    return opts


def _global_options(pycolmap, seed: int):
    opts = pycolmap.GlobalPipelineOptions()
    opts.random_seed = seed
    opts.min_num_matches = 10
    opts.min_model_size = MIN_IMAGES
    m = opts.mapper
    m.random_seed = seed
    m.rotation_averaging.random_seed = seed
    m.global_positioning.random_seed = seed
    m.retriangulation.random_seed = seed
    m.global_positioning.use_gpu = False
    m.bundle_adjustment.ceres.use_gpu = False
    return opts


def _run_mapper(pycolmap, kind: str, db_path: Path, image_dir: Path, out_dir: Path, names: list[str],
                seed: int) -> dict:
    if out_dir.exists():
        shutil.rmtree(out_dir)
    out_dir.mkdir(parents=True)
    pycolmap.set_random_seed(seed)
    if kind == "global":
        opts = _global_options(pycolmap, seed)
        opts.image_names = list(names)
        models = pycolmap.global_mapping(str(db_path), str(image_dir), str(out_dir), options=opts)
    else:
        opts = _incremental_options(pycolmap, seed, sparse=(kind == "sparse"), n_images=len(names))
        opts.image_names = list(names)
        models = pycolmap.incremental_mapping(str(db_path), str(image_dir), str(out_dir), options=opts)
    return dict(models or {})


def _model_stats(rec) -> dict:
    """Quality numbers of one reconstruction, none of which need ground truth."""
    point_ids = list(rec.point3D_ids())
    xyz = {pid: rec.point3D(pid).xyz for pid in point_ids}
    stats = {"registered": int(rec.num_reg_images()), "n_points": len(point_ids),
             "mean_reprojection_error": float(rec.compute_mean_reprojection_error()) if point_ids else math.inf,
             "mean_track_length": float(rec.compute_mean_track_length()) if point_ids else 0.0}
    if not point_ids:
        stats.update(min_fraction_in_front=0.0, fraction_in_front=0.0, fraction_looking_at_centroid=0.0)
        return stats
    centroid = np.median(np.array(list(xyz.values())), axis=0)
    n_front = n_obs = n_looking = 0
    worst = 1.0
    reg_ids = list(rec.reg_image_ids())
    for image_id in reg_ids:
        image = rec.image(image_id)
        ids = [p.point3D_id for p in image.points2D if p.has_point3D()]
        m = np.eye(4)
        m[:3] = image.cam_from_world().matrix()
        if ids:
            pts = np.array([xyz[i] for i in ids])
            z = pts @ m[2, :3] + m[2, 3]
            front = int((z > 0).sum())
            n_front += front
            n_obs += len(ids)
            worst = min(worst, front / len(ids))
        else:
            worst = 0.0
        c2w = np.linalg.inv(m)
        to_centroid = centroid - c2w[:3, 3]
        if float(c2w[:3, 2] @ to_centroid) > 0:
            n_looking += 1
    stats.update(min_fraction_in_front=float(worst), fraction_in_front=n_front / max(n_obs, 1),
                 fraction_looking_at_centroid=n_looking / max(len(reg_ids), 1))
    return stats


def _check(stats: dict, needed: int, options: PosesConfig) -> list[str]:
    """Reasons an attempt fails its self-checks (empty list: it passes)."""
    why = []
    if stats["registered"] < needed:
        why.append(f"registered {stats['registered']} < {needed} needed")
    if not stats["mean_reprojection_error"] <= options.max_mean_reprojection_px:
        why.append(f"mean reprojection error {stats['mean_reprojection_error']:.2f} px > "
                   f"{options.max_mean_reprojection_px:.2f}")
    if stats["mean_track_length"] < MIN_MEAN_TRACK_LENGTH:
        why.append(f"mean track length {stats['mean_track_length']:.2f} < {MIN_MEAN_TRACK_LENGTH}")
    if stats["n_points"] < MIN_POINTS_PER_IMAGE * stats["registered"]:
        why.append(f"{stats['n_points']} sparse points < {MIN_POINTS_PER_IMAGE} per registered image")
    if stats["min_fraction_in_front"] <= MIN_FRACTION_IN_FRONT:
        why.append(f"a camera has only {100 * stats['min_fraction_in_front']:.0f}% of its points in front")
    if stats["fraction_looking_at_centroid"] < 1.0:
        why.append(f"{100 * (1 - stats['fraction_looking_at_centroid']):.0f}% of cameras look away from the points")
    return why


def _score(stats: dict, why: list[str]) -> tuple:
    """Order models of one attempt: passing first, then most registered, then lowest reprojection error."""
    return (not why, stats["registered"], -stats["mean_reprojection_error"])


# ---------------------------------------------------------------------------------------------
# undistortion and conversion


def _undistort(pycolmap, rec, image_dir: Path, names: list[str], work_dir: Path,
               undistorted_dir: Path) -> tuple[list[str], Cameras, np.ndarray, np.ndarray, np.ndarray]:
    model_dir = work_dir / "kept_model"
    out = work_dir / "undistorted"
    for d in (model_dir, out):
        if d.exists():
            shutil.rmtree(d)
    model_dir.mkdir(parents=True)
    rec.write(str(model_dir))
    reg_names = {rec.image(i).name for i in rec.reg_image_ids()}
    kept = [n for n in names if n in reg_names]
    pycolmap.undistort_images(str(out), str(model_dir), str(image_dir), image_names=kept,
                              output_type="COLMAP", jpeg_quality=UNDISTORTED_JPEG_QUALITY)
    und = pycolmap.Reconstruction(str(out / "sparse"))
    _, cams = cameras_from_reconstruction(und, kept)
    if not all(und.camera(und.image(i).camera_id).model_name == "PINHOLE" for i in und.reg_image_ids()):
        raise RuntimeError("undistortion did not produce PINHOLE cameras")
    from PIL import Image
    undistorted_dir.mkdir(parents=True, exist_ok=True)
    for k, name in enumerate(kept):
        src, dst = out / "images" / name, undistorted_dir / name
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(src), str(dst))
        with Image.open(dst) as im:
            w, h = im.size
        if (w, h) != (cams.width[k], cams.height[k]):
            raise RuntimeError(f"undistorted {name} is {w}x{h}, its camera says {cams.width[k]}x{cams.height[k]}")
    ids = list(und.point3D_ids())
    points = np.array([und.point3D(i).xyz for i in ids], np.float64).reshape(-1, 3)
    colors = np.array([und.point3D(i).color for i in ids], np.uint8).reshape(-1, 3)
    row = {pid: k for k, pid in enumerate(ids)}
    by_name = {und.image(i).name: und.image(i) for i in und.reg_image_ids()}
    observations = np.array([(k, row[p.point3D_id]) for k, name in enumerate(kept)
                             for p in by_name[name].points2D if p.has_point3D()], np.int64).reshape(-1, 2)
    return kept, cams, points, colors, observations


# ---------------------------------------------------------------------------------------------


_REASON_TEXT = {"no features": "no features: blank, blurred or without texture",
                "no matches": "matched no other photo",
                "not registered": "matched other photos but could not be placed with them"}
"""What each `SfmResult.unregistered` reason means, as the messages spell it out."""


def _describe(reasons: dict[str, str], label: Callable[[str], str]) -> str:
    """'a.jpg (why), b.jpg (why)' with every reason spelled out (_REASON_TEXT)."""
    return ", ".join(f"{label(n)} ({_REASON_TEXT.get(r, r)})" for n, r in reasons.items())


def _unregistered_reasons(names: list[str], registered: set[str], keypoints: dict[str, int],
                          partners: dict[str, int]) -> dict[str, str]:
    reasons = {}
    for n in names:
        if n in registered:
            continue
        if keypoints.get(n, 0) == 0:
            reasons[n] = "no features"
        elif partners.get(n, 0) == 0:
            reasons[n] = "no matches"
        else:
            reasons[n] = "not registered"
    return reasons


def _camera_groups(image_dir: Path, names: list[str]) -> list[list[str]]:
    """The photos grouped by the camera that took them: same pixel size and same EXIF make, model
    and focal length (missing EXIF counts as equal). Each group gets one shared COLMAP camera; the
    groups are in order of their first photo, each in input order."""
    from PIL import Image, UnidentifiedImageError
    missing = [n for n in names if not (image_dir / n).is_file()]
    if missing:
        raise PipelineError(f"{len(missing)} photo(s) not found in {image_dir}: {', '.join(missing[:10])}",
                            "check the image folder and the list of names")
    groups: dict[tuple, list[str]] = {}
    for n in names:
        try:
            with Image.open(image_dir / n) as im:
                exif = im.getexif()
                focal = exif.get_ifd(0x8769).get(0x920A) if exif else None  # Exif IFD FocalLength
                key = (im.size, exif.get(0x010F) if exif else None, exif.get(0x0110) if exif else None,
                       None if focal is None else float(focal))
        except (UnidentifiedImageError, OSError) as e:
            raise PipelineError(f"{image_dir / n} is not a readable image ({e})",
                                "remove it from the folder or convert it to JPEG/PNG") from e
        groups.setdefault(key, []).append(n)
    return list(groups.values())


def _camera_residual_ratio(rec) -> dict[str, float]:
    """Image stem -> mean reprojection error of the points it observes (pycolmap's per-point track
    error, pixels) divided by the median of that over the model's images."""
    per_image = {}
    for image_id in rec.reg_image_ids():
        image = rec.image(image_id)
        errors = [rec.point3D(p.point3D_id).error for p in image.points2D if p.has_point3D()]
        per_image[Path(image.name).stem] = float(np.mean(errors)) if errors else math.inf
    median = float(np.median(list(per_image.values()))) if per_image else 1.0
    return {n: v / max(median, 1e-9) for n, v in per_image.items()}


def _consensus(candidates: dict[str, object], voters: dict[str, object],
               attempts: list[dict]) -> tuple[str, list[str]]:
    """Choose among attempts that passed their own checks (`candidates`) by how well the attempts
    (`voters`: every model, passed or not) agree camera by camera.

    A camera of one model is confirmed when some other voter places it within AGREE_DEG
    (`camera_disagreement_deg`: relative rotations, no alignment fitted). A model too weak to keep
    (few points, say) still votes: a wrong model agrees with another one only by chance. A
    candidate whose every camera is confirmed is confirmed; the kept one is the confirmed candidate
    closest to all voters (least summed median disagreement: the medoid). Votes are per camera, so
    a model that misplaces one camera loses to one that two others back on every camera, even when
    no two models agree on all. With no confirmed candidate, the one with the fewest unconfirmed
    cameras is kept, and among those the one whose unconfirmed cameras' reprojection error stands
    out least against its own other cameras (`_camera_residual_ratio`; a misplaced camera fits its
    points about twice as badly as the rest); the disagreement is reported. Absolute reprojection
    error does not rank here: it is not comparable between feature sets. Records `unconfirmed`
    (camera stems no other attempt backs) in each candidate's attempt dict.
    """
    voters = {**voters, **candidates}
    cams = {k: cameras_from_reconstruction(rec) for k, rec in voters.items()}
    by_name = {a["name"]: a for a in attempts}
    median: dict[tuple[str, str], float] = {}
    confirmed: dict[str, set[str]] = {k: set() for k in voters}
    warnings = []
    for a in voters:
        for b in voters:
            if a >= b:
                continue
            d = camera_disagreement_deg(*cams[a], *cams[b])
            if len(d) < MIN_IMAGES:
                continue
            median[a, b] = median[b, a] = float(np.median(list(d.values())))
            good = {n for n, v in d.items() if v <= AGREE_DEG}
            confirmed[a] |= good
            confirmed[b] |= good
            if len(good) < len(d) and (a in candidates or b in candidates):
                warnings.append(f"attempts {a} and {b} disagree by more than {AGREE_DEG:g} deg on "
                                f"{', '.join(sorted(set(d) - good))} (median {median[a, b]:.2f} deg over "
                                f"{len(d)} shared images)")
    for k in candidates:
        by_name[k]["unconfirmed"] = sorted({Path(n).stem for n in cams[k][0]} - confirmed[k])
    backed = [k for k in candidates if not by_name[k]["unconfirmed"]]
    if backed:
        return min(backed, key=lambda k: sum(v for (x, _), v in median.items() if x == k)), warnings

    def doubt(k: str) -> tuple:
        ratio = _camera_residual_ratio(candidates[k])
        return (len(by_name[k]["unconfirmed"]), max(ratio.get(n, math.inf) for n in by_name[k]["unconfirmed"]),
                -by_name[k]["registered"])
    best = min(candidates, key=doubt)
    warnings.append(f"kept {best} (fewest unconfirmed cameras, whose reprojection error stands out least) but "
                    f"no other attempt confirms {', '.join(by_name[best]['unconfirmed'])}: check those poses")
    return best, warnings


def run_sfm(image_dir: Path, names: list[str], work_dir: Path, undistorted_dir: Path,
            options: PosesConfig, log: Callable[[str], None] = print,
            labels: dict[str, str] | None = None, seed: int = 0) -> SfmResult:
    """Poses and sparse points for the photos `names` (file names inside `image_dir`).

    `labels` maps a name to what messages call it (the user's own file, when `image_dir` holds
    converted copies); names without a label are used as they are. `seed`: random seed for pycolmap
    (`set_random_seed`) and every mapper / RANSAC `random_seed`. `options.matcher` must be resolved
    (`PosesConfig.resolved`), not "auto".

    `work_dir` is scratch (databases, sparse models; reused runs are overwritten). Undistorted
    images are written to `undistorted_dir / name` (original file names). Raises PipelineError when
    fewer than 3 photos are given, a photo is missing or unreadable, or no attempt of the ladder
    registers enough images and passes its self-checks.
    """
    import pycolmap

    if options.matcher == "auto":
        raise PipelineError("run_sfm needs an explicit matcher, got 'auto'",
                            "resolve it for the input with PosesConfig.resolved(kind)")
    t_start = time.perf_counter()
    image_dir, work_dir, undistorted_dir = Path(image_dir), Path(work_dir), Path(undistorted_dir)
    names = list(names)
    labels = labels or {}

    def label(name: str) -> str:
        return labels.get(name, name)

    def label_all(group) -> str:
        return ", ".join(label(n) for n in group)

    if len(set(names)) != len(names):
        raise PipelineError("the list of photos names an image twice", "pass each photo once")
    if len(names) < MIN_IMAGES:
        raise PipelineError(f"structure from motion needs at least {MIN_IMAGES} photos of the scene, got {len(names)}",
                            "take more photos around the object, each overlapping its neighbours")
    camera_groups = _camera_groups(image_dir, names)
    order = {n: k for k, n in enumerate(names)}
    needed = max(MIN_IMAGES, math.ceil(options.min_registered_fraction * len(names) - 1e-9))
    work_dir.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    attempts: list[dict] = []
    models: dict[str, object] = {}          # attempt name -> its chosen reconstruction
    groups: dict[str, list[list[str]]] = {}  # attempt name -> registered names of each model, best first
    summaries: dict[str, tuple] = {}        # feature set -> (keypoints, partners)
    warnings: list[str] = []

    old_level = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 2     # COLMAP's INFO/WARNING flood; results are logged here
    try:
        def features(kind: str) -> Path:
            db = work_dir / f"{kind}.db"
            if kind in summaries:
                return db
            for suffix in ("", "-wal", "-shm"):
                Path(str(db) + suffix).unlink(missing_ok=True)
            t0 = time.perf_counter()
            _extract(pycolmap, db, image_dir, camera_groups, options, seed, sparse=(kind == "sparse"))
            timings[f"features_{kind}"] = time.perf_counter() - t0
            keypoints, _, _ = _database_summary(pycolmap, db, 0)
            log(f"sfm: {kind} features: {len(keypoints)} images, "
                f"median {int(np.median(list(keypoints.values()) or [0]))} keypoints "
                f"({'one shared camera' if len(camera_groups) == 1 else f'{len(camera_groups)} cameras, one per photo size and EXIF camera'}), "
                f"{timings[f'features_{kind}']:.1f} s")
            t0 = time.perf_counter()
            _match(pycolmap, db, options, seed, sparse=(kind == "sparse"))
            timings[f"matches_{kind}"] = time.perf_counter() - t0
            min_inliers = 10 if kind == "sparse" else 15
            keypoints, partners, n_pairs = _database_summary(pycolmap, db, min_inliers)
            summaries[kind] = (keypoints, partners)
            lonely = [n for n in names if partners.get(n, 0) == 0]
            log(f"sfm: {kind} {options.matcher} matching: {n_pairs} verified pairs"
                + (f", no verified pair for {label_all(lonely)}" if lonely else "")
                + f", {timings[f'matches_{kind}']:.1f} s")
            return db

        ladder = [("incremental", "default", "incremental"), ("sparse", "sparse", "sparse"),
                  ("global", "sparse", "global"), ("global-default", "default", "global")]
        kept = None
        for rung, feature_set, mapper in ladder:
            db = features(feature_set)
            t0 = time.perf_counter()
            record = {"name": rung, "n_images": len(names)}
            try:
                found = _run_mapper(pycolmap, mapper, db, image_dir, work_dir / f"sparse_{rung}", names, seed)
                error = None
            except Exception as e:  # pycolmap raises on degenerate input; treat as a failed attempt
                found, error = {}, f"{type(e).__name__}: {e}"
            candidates = []
            for rec in found.values():
                stats = _model_stats(rec)
                candidates.append((_score(stats, _check(stats, needed, options)), stats, rec))
            if candidates:
                candidates.sort(key=lambda c: c[0], reverse=True)
                _, stats, rec = candidates[0]
                why = _check(stats, needed, options)
                models[rung] = rec
                groups[rung] = [sorted((r.image(i).name for i in r.reg_image_ids()), key=order.__getitem__)
                                for _, _, r in candidates]
            else:
                stats = {"registered": 0, "n_points": 0, "mean_reprojection_error": math.inf,
                         "mean_track_length": 0.0, "min_fraction_in_front": 0.0, "fraction_in_front": 0.0,
                         "fraction_looking_at_centroid": 0.0}
                why = [error or ("no model (no good initial image pair)" if mapper != "global" else "no model")]
            seconds = time.perf_counter() - t0
            timings[f"mapping_{rung}"] = seconds
            record.update(stats)
            record.update(n_models=len(found), passed=not why, why_not=why, seconds=seconds)
            attempts.append(record)
            log(f"sfm: attempt {rung}: {stats['registered']}/{len(names)} registered "
                f"({len(found)} model(s)), reprojection {stats['mean_reprojection_error']:.2f} px, "
                f"track length {stats['mean_track_length']:.2f}, "
                f"in front {100 * stats['min_fraction_in_front']:.0f}% (worst camera), "
                f"{'passed' if not why else 'failed: ' + '; '.join(why)}, {seconds:.1f} s")
            if not why and rung == "incremental":
                kept = rung   # enough overlap for COLMAP's defaults: no cross-check needed
                break
        if kept is None and any(a["passed"] for a in attempts):
            # the default attempt failed (typically 2-3 images registered): it is no witness
            kept, consensus_warnings = _consensus({a["name"]: models[a["name"]] for a in attempts if a["passed"]},
                                                  {k: v for k, v in models.items() if k != "incremental"},
                                                  attempts)
            warnings.extend(consensus_warnings)
            for w in consensus_warnings:
                log("sfm: warning: " + w)
            unconfirmed = next(a for a in attempts if a["name"] == kept)["unconfirmed"]
            log(f"sfm: kept attempt {kept} (" + (f"unconfirmed: {', '.join(unconfirmed)}" if unconfirmed
                                                  else "every camera confirmed by another attempt") + ")")

        if kept is None:
            best = max(attempts, key=lambda a: a["registered"])
            best_groups = groups.get(best["name"], [])
            reg = set(best_groups[0]) if best_groups else set()
            # a photo has "no features" / "no matches" only when no feature set tried found any
            keypoints = {n: max(s[0].get(n, 0) for s in summaries.values()) for n in names}
            partners = {n: max(s[1].get(n, 0) for s in summaries.values()) for n in names}
            reasons = _unregistered_reasons(names, reg, keypoints, partners)
            separate = [g for g in best_groups[1:] if g]
            in_separate = {n for g in separate for n in g}
            lonely = {n: r for n, r in reasons.items() if n not in in_separate}
            raise PipelineError((
                f"structure from motion failed: at best {best['registered']} of {len(names)} photos registered "
                f"together (attempt {best['name']}; {needed} needed). Every attempt failed its checks: "
                + "; ".join(f"{a['name']}: {', '.join(a['why_not'])}" for a in attempts) + ". "
                + (f"Registered together: {label_all(best_groups[0])}. " if best_groups else "")
                + "".join(f"Did not connect to them (a separate model): {label_all(g)}. " for g in separate)
                + (f"Did not connect: {_describe(lonely, label)}." if lonely else "")
            ).strip(),
                "take more photos of one scene with more overlap between neighbours (about 60-80 %, small "
                "steps around the object), remove photos of other scenes, or film the scene and pass the "
                "video file as INPUT")

        rec = models[kept]

        t0 = time.perf_counter()
        reg_names, cams, points, colors, observations = _undistort(pycolmap, rec, image_dir, names, work_dir,
                                                                   undistorted_dir)
        timings["undistort"] = time.perf_counter() - t0
        sizes = sorted({(int(w), int(h)) for w, h in zip(cams.width, cams.height)}, key=lambda s: s[0] * s[1])
        log(f"sfm: undistorted {len(reg_names)} images to {undistorted_dir} ("
            + (f"{sizes[0][0]}x{sizes[0][1]} pinhole" if len(sizes) == 1 else
               f"pinhole, {len(sizes)} sizes from {sizes[0][0]}x{sizes[0][1]} to {sizes[-1][0]}x{sizes[-1][1]}")
            + f"), {timings['undistort']:.1f} s")

        feature_set = next(f for r, f, _ in ladder if r == kept)
        unregistered = _unregistered_reasons(names, set(reg_names), *summaries[feature_set])
        if unregistered:
            log(f"sfm: {len(unregistered)} of {len(names)} photos left out, they did not connect to the others: "
                + _describe(unregistered, label) + ". If they show this scene, add photos between them and the rest; "
                "otherwise remove them")
    finally:
        pycolmap.logging.minloglevel = old_level
    timings["total"] = time.perf_counter() - t_start
    kept_attempt = next(a for a in attempts if a["name"] == kept)
    return SfmResult(names=reg_names, cameras=cams, points=points, point_colors=colors, observations=observations,
                     unregistered=unregistered, rung=kept, attempts=attempts,
                     mean_reprojection_error=float(kept_attempt["mean_reprojection_error"]),
                     timings=timings, warnings=warnings)
