"""Re-localisation of the cameras that no other attempt confirms, against the confirmed ones.

A camera of the kept model that no other attempt places within AGREE_DEG (`checks.consensus`) may
be right (the others erred) or wrong (placed on a repetitive texture's false matches, say). Either
way it is not trusted as it is:

1. The doubted cameras are taken out of the model (`deregister_frame`, which drops their
   observations) and the points are bundle-adjusted to the confirmed cameras alone (their poses
   and the intrinsics held, as in every bundle adjustment here: `_bundle_adjust`).
2. Each doubted photo's keypoints are tied to the confirmed points through its verified inlier
   matches (the database of the kept attempt's feature set) with the confirmed photos, and its
   pose is estimated from these 2D-3D pairs by LO-RANSAC and refined
   (`pycolmap.estimate_and_refine_absolute_pose`, the camera's intrinsics held). It is refused
   with too few inliers, too low an inlier ratio, or when the matches left over support a second,
   different pose nearly as well (an ambiguous, repetitive view).
3. The accepted cameras are put back with their inlier observations, they and the points are
   bundle-adjusted, and each re-localised camera must then reproject its points within
   `PosesConfig.max_mean_reprojection_px` on average with most of them in front of it; a camera
   that does not is taken out again.

A camera taken out is named with the reason (`Relocalisation.left_out`), never used silently.

When the confirmed cameras are too few or see too little of a doubted camera's view to test it,
`leave_one_out` checks that camera where the attempt placed it instead: its pose is estimated
afresh from its matches with the points the *other* cameras of the model triangulate (each point
seen by at least two of them, so its position does not rest on this camera), and compared with
the attempt's pose.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.pose_eval import rotation_angle_deg

from .checks import AGREE_DEG, MIN_FRACTION_IN_FRONT
from .mapping import MIN_IMAGES

RANSAC_MAX_ERROR_PX = 4.0
"""LO-RANSAC inlier threshold (pixels): twice the largest mean reprojection error a model may have
(`PosesConfig.max_mean_reprojection_px`, 2 px by default), so a correct pose keeps the tail of its
matches while a pose off by a degree (several pixels at a focal length of some hundred pixels)
does not collect them."""
MIN_INLIERS = 30
"""Fewest 2D-3D inliers to accept a re-localised pose: COLMAP's own registration default
(`abs_pose_min_num_inliers`)."""
MIN_INLIER_RATIO = 0.25
"""Least inlier fraction of the 2D-3D pairs: COLMAP's `abs_pose_min_inlier_ratio` default."""
MAX_RIVAL_SUPPORT = 0.5
"""A second pose, more than AGREE_DEG away and fitted to the pairs the first left over, may gather
at most this fraction of the first pose's inliers; more means the view is ambiguous."""


@dataclass
class Relocalisation:
    """What `relocalise` did, photo name -> a sentence for the log.

    kept: re-localised, checked and put back (with how far it moved from the attempt's pose).
    left_out: taken out of the model, with the reason.
    """

    kept: dict[str, str] = field(default_factory=dict)
    left_out: dict[str, str] = field(default_factory=dict)
    untested: set[str] = field(default_factory=set)
    """The names of `left_out` left out for lack of evidence (too few matches to test the pose), as
    against matches that refute it."""


def _pairs(
    pycolmap, rec, db_path: Path, image_id: int, confirmed: list[int], min_views: int = 1
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """2D-3D pairs of image `image_id`: (M,) keypoint indices, (M, 2) their pixel positions,
    (M,) 3D point ids of the `confirmed` images, from the verified inlier matches with them; only
    points that at least `min_views` images other than `image_id` observe."""
    image = rec.image(image_id)
    found: set[tuple[int, int]] = set()
    db = pycolmap.Database.open(str(db_path))
    try:
        for other in confirmed:
            if not db.exists_two_view_geometry(image_id, other):
                continue
            matches = db.read_two_view_geometry(image_id, other).inlier_matches
            seen = rec.image(other).points2D
            for i, j in np.asarray(matches, np.int64).reshape(-1, 2):
                if seen[int(j)].has_point3D():
                    found.add((int(i), int(seen[int(j)].point3D_id)))
    finally:
        db.close()
    if min_views > 1:
        found = {(i, p) for i, p in found if _other_views(rec, p, image_id) >= min_views}
    pairs = sorted(found)
    idx = np.array([i for i, _ in pairs], np.int64)
    xy = np.array([image.points2D[int(i)].xy for i in idx], np.float64).reshape(-1, 2)
    return idx, xy, np.array([p for _, p in pairs], np.int64)


def _estimate(pycolmap, rec, camera, xy: np.ndarray, point_ids: np.ndarray, seed: int):
    """LO-RANSAC + refinement on the pairs: the result dict of pycolmap, or None."""
    if len(xy) < MIN_INLIERS:
        return None
    opts = pycolmap.AbsolutePoseEstimationOptions()
    opts.ransac.max_error = RANSAC_MAX_ERROR_PX
    opts.ransac.random_seed = seed
    xyz = np.array([rec.point3D(int(p)).xyz for p in point_ids], np.float64)
    return pycolmap.estimate_and_refine_absolute_pose(xy, xyz, camera, estimation_options=opts)


def _other_views(rec, point_id: int, image_id: int) -> int:
    """How many images other than `image_id` observe point `point_id`."""
    return len({e.image_id for e in rec.point3D(point_id).track.elements} - {image_id})


@dataclass
class _Fit:
    """A pose fitted to one image's 2D-3D pairs: `pose` (cam_from_world) with its `inliers`
    [(keypoint index, point id)], or None with `why`; `untested`: refused for too few pairs, not
    because the pairs refute a pose."""

    pose: object = None
    inliers: list[tuple[int, int]] = field(default_factory=list)
    why: str = ""
    untested: bool = False


def _fit(pycolmap, rec, idx: np.ndarray, xy: np.ndarray, point_ids: np.ndarray, image_id: int, seed: int) -> _Fit:
    """LO-RANSAC pose of image `image_id` from its pairs, refused with too few inliers, too low an
    inlier ratio, or a rival pose (module docstring, step 2)."""
    camera = rec.camera(rec.image(image_id).camera_id)
    first = _estimate(pycolmap, rec, camera, xy, point_ids, seed)
    if first is None:
        return _Fit(why=f"only {len(xy)} matches with the other cameras' points ({MIN_INLIERS} needed)", untested=True)
    mask = np.asarray(first["inlier_mask"], bool)
    n_in = int(mask.sum())
    if n_in < MIN_INLIERS or n_in < MIN_INLIER_RATIO * len(xy):
        return _Fit(
            why=(
                f"{n_in} of {len(xy)} matches with the other cameras' points fit one pose "
                f"({MIN_INLIERS} and {100 * MIN_INLIER_RATIO:.0f}% needed)"
            )
        )
    rival = _estimate(pycolmap, rec, camera, xy[~mask], point_ids[~mask], seed)
    if rival is not None:
        r_in = int(np.asarray(rival["inlier_mask"], bool).sum())
        apart = float(
            rotation_angle_deg(first["cam_from_world"].rotation.matrix(), rival["cam_from_world"].rotation.matrix())
        )
        if apart > AGREE_DEG and r_in > MAX_RIVAL_SUPPORT * n_in:
            return _Fit(
                why=f"ambiguous: a second pose {apart:.0f} deg away fits {r_in} of the matches, against {n_in} for the best"
            )
    return _Fit(first["cam_from_world"], [(int(i), int(p)) for i, p in zip(idx[mask], point_ids[mask])])


def _locate(pycolmap, rec, db_path: Path, image_id: int, confirmed: list[int], seed: int) -> _Fit:
    """The pose of image `image_id` from its matches with the `confirmed` images' points."""
    idx, xy, point_ids = _pairs(pycolmap, rec, db_path, image_id, confirmed)
    return _fit(pycolmap, rec, idx, xy, point_ids, image_id, seed)


def _put_back(pycolmap, rec, image_id: int, cam_from_world, inliers: list[tuple[int, int]]) -> None:
    """Register `image_id` at `cam_from_world` with one observation per inlier keypoint and point."""
    image = rec.image(image_id)
    frame = rec.frame(image.frame_id)
    frame.set_cam_from_world(image.camera_id, cam_from_world)
    rec.register_frame(image.frame_id)
    used_points: set[int] = set()
    for i, p in inliers:
        if p in used_points or rec.image(image_id).points2D[i].has_point3D():
            continue
        used_points.add(p)
        rec.add_observation(p, pycolmap.TrackElement(image_id, i))


def _residuals(rec, image_id: int) -> tuple[float, float]:
    """(mean reprojection error in pixels of the points in front, fraction of its points in front)
    of one image."""
    image = rec.image(image_id)
    camera = rec.camera(image.camera_id)
    cam_from_world = image.cam_from_world()
    obs = [p for p in image.points2D if p.has_point3D()]
    if not obs:
        return float("inf"), 0.0
    xyz = np.array([rec.point3D(p.point3D_id).xyz for p in obs])
    in_cam = xyz @ cam_from_world.rotation.matrix().T + cam_from_world.translation
    front = in_cam[:, 2] > 0
    errors = [
        np.linalg.norm(np.asarray(camera.img_from_cam(c)).reshape(-1)[:2] - p.xy)
        for c, p, f in zip(in_cam, obs, front)
        if f
    ]
    return (float(np.mean(errors)) if errors else float("inf")), float(front.mean())


def _bundle_adjust(pycolmap, rec, held: list[int]) -> None:
    """Bundle adjustment of the points and of the poses of the images not in `held` (image ids),
    whose poses stay as the attempt placed them: they are the confirmed, trusted ones (and they
    fix the gauge). Intrinsics are held too: they came from the attempt's adjustment over every
    camera and point."""
    opts = pycolmap.BundleAdjustmentOptions()
    opts.print_summary = False
    opts.refine_focal_length = False
    opts.refine_extra_params = False
    config = pycolmap.BundleAdjustmentConfig()
    for i in rec.reg_image_ids():
        config.add_image(i)
        config.set_constant_cam_intrinsics(rec.image(i).camera_id)
    for i in held:
        config.set_constant_rig_from_world_pose(rec.image(i).frame_id)
    pycolmap.create_default_bundle_adjuster(opts, config, rec).solve()


def relocalise(
    pycolmap, rec, db_path: Path, doubted: list[str], max_mean_reprojection_px: float, seed: int
) -> Relocalisation:
    """Re-localise the images named `doubted` (file names in `rec`) against the model's other
    images, in place (module docstring); `db_path`: the database `rec` was mapped from. Returns
    what was kept and what left out, per name."""
    out = Relocalisation()
    ids = {rec.image(i).name: i for i in rec.reg_image_ids()}
    doubted_ids = [ids[n] for n in doubted]
    confirmed = [i for i in ids.values() if i not in doubted_ids]
    before = {i: rec.image(i).cam_from_world() for i in doubted_ids}
    for i in doubted_ids:
        rec.deregister_frame(rec.image(i).frame_id)
    if len(confirmed) < MIN_IMAGES:
        why = f"only {len(confirmed)} confirmed cameras to re-localise against ({MIN_IMAGES} needed)"
        names = [rec.image(i).name for i in doubted_ids]
        return Relocalisation(left_out=dict.fromkeys(names, why), untested=set(names))
    _bundle_adjust(pycolmap, rec, confirmed)
    placed = []
    for i in doubted_ids:
        fit = _locate(pycolmap, rec, db_path, i, confirmed, seed)
        if fit.pose is None:
            out.left_out[rec.image(i).name] = fit.why
            if fit.untested:
                out.untested.add(rec.image(i).name)
            continue
        _put_back(pycolmap, rec, i, fit.pose, fit.inliers)
        placed.append((i, len(fit.inliers)))
    if placed:
        _bundle_adjust(pycolmap, rec, confirmed)
        rec.update_point_3d_errors()  # bundle adjustment leaves the points' stored errors as they were
    for i, n_in in placed:
        name = rec.image(i).name
        error, in_front = _residuals(rec, i)
        if error > max_mean_reprojection_px or in_front <= MIN_FRACTION_IN_FRONT:
            rec.deregister_frame(rec.image(i).frame_id)
            out.left_out[name] = (
                f"re-localised with {n_in} inliers, but after bundle adjustment it reprojects "
                f"its points {error:.2f} px off on average ({max_mean_reprojection_px:.2f} allowed), "
                f"{100 * in_front:.0f}% in front"
            )
            continue
        moved = float(rotation_angle_deg(before[i].rotation.matrix(), rec.image(i).cam_from_world().rotation.matrix()))
        out.kept[name] = (
            f"re-localised against {len(confirmed)} confirmed cameras: {n_in} inliers, "
            f"{error:.2f} px after bundle adjustment, turned {moved:.1f} deg from the attempt's pose"
        )
    return out


@dataclass
class InPlace:
    """What `leave_one_out` found for one camera: `agrees` (its fresh pose is within AGREE_DEG of
    the attempt's and its centre within the distance that AGREE_DEG subtends at its points),
    otherwise `why`; `untested`: no fresh pose could be fitted (too few matches, too few of them
    fitting one pose, or two rival poses), so nothing refutes the attempt's. Only a fresh pose that
    its matches support and that disagrees refutes it."""

    agrees: bool
    why: str
    untested: bool = False


def leave_one_out(pycolmap, rec, db_path: Path, names: list[str], seed: int) -> dict[str, InPlace]:
    """Check each camera named in `names` where the attempt placed it (module docstring, last
    paragraph), `rec` unchanged. Returns name -> InPlace."""
    ids = {rec.image(i).name: i for i in rec.reg_image_ids()}
    out = {}
    for name in names:
        i = ids[name]
        others = [j for j in ids.values() if j != i]
        idx, xy, point_ids = _pairs(pycolmap, rec, db_path, i, others, min_views=2)
        fit = _fit(pycolmap, rec, idx, xy, point_ids, i, seed)
        if fit.pose is None:  # no fresh pose to compare with (too few, too weak or ambiguous matches)
            out[name] = InPlace(False, fit.why, untested=True)
            continue
        mapped = rec.image(i).cam_from_world()
        turned = float(rotation_angle_deg(mapped.rotation.matrix(), fit.pose.rotation.matrix()))
        moved = float(np.linalg.norm(_centre(mapped) - _centre(fit.pose)))
        xyz = np.array([rec.point3D(p).xyz for _, p in fit.inliers])
        depth = float(np.median(np.linalg.norm(xyz - _centre(mapped), axis=1)))
        allowed = depth * float(np.sin(np.radians(AGREE_DEG)))
        how = (
            f"its pose fitted afresh to {len(fit.inliers)} points of the other {len(others)} cameras is "
            f"{turned:.2f} deg and {moved:.3g} apart ({AGREE_DEG:g} deg and {allowed:.3g} allowed)"
        )
        out[name] = InPlace(turned <= AGREE_DEG and moved <= allowed, how)
    return out


def _centre(cam_from_world) -> np.ndarray:
    """(3,) camera centre in world coordinates."""
    return -cam_from_world.rotation.matrix().T @ np.asarray(cam_from_world.translation, np.float64)
