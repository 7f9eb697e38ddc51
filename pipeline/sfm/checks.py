"""Self-checks of one attempt's model (none needs ground truth) and the cross-confirmation between
attempts (`consensus`), camera by camera."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from pipeline.pose_eval import camera_disagreement_deg, cameras_from_reconstruction

from .mapping import MIN_IMAGES
from .options import PosesConfig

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


def model_stats(rec) -> dict:
    """Quality numbers of one reconstruction, none of which need ground truth."""
    point_ids = list(rec.point3D_ids())
    xyz = {pid: rec.point3D(pid).xyz for pid in point_ids}
    stats = {
        "registered": int(rec.num_reg_images()),
        "n_points": len(point_ids),
        "mean_reprojection_error": float(rec.compute_mean_reprojection_error()) if point_ids else math.inf,
        "mean_track_length": float(rec.compute_mean_track_length()) if point_ids else 0.0,
    }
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
    stats.update(
        min_fraction_in_front=float(worst),
        fraction_in_front=n_front / max(n_obs, 1),
        fraction_looking_at_centroid=n_looking / max(len(reg_ids), 1),
    )
    return stats


def check(stats: dict, needed: int, options: PosesConfig) -> list[str]:
    """Reasons an attempt fails its self-checks (empty list: it passes)."""
    why = []
    if stats["registered"] < needed:
        why.append(f"registered {stats['registered']} < {needed} needed")
    if not stats["mean_reprojection_error"] <= options.max_mean_reprojection_px:
        why.append(
            f"mean reprojection error {stats['mean_reprojection_error']:.2f} px > "
            f"{options.max_mean_reprojection_px:.2f}"
        )
    if stats["mean_track_length"] < MIN_MEAN_TRACK_LENGTH:
        why.append(f"mean track length {stats['mean_track_length']:.2f} < {MIN_MEAN_TRACK_LENGTH}")
    if stats["n_points"] < MIN_POINTS_PER_IMAGE * stats["registered"]:
        why.append(f"{stats['n_points']} sparse points < {MIN_POINTS_PER_IMAGE} per registered image")
    if stats["min_fraction_in_front"] <= MIN_FRACTION_IN_FRONT:
        why.append(f"a camera has only {100 * stats['min_fraction_in_front']:.0f}% of its points in front")
    if stats["fraction_looking_at_centroid"] < 1.0:
        why.append(f"{100 * (1 - stats['fraction_looking_at_centroid']):.0f}% of cameras look away from the points")
    return why


def score(stats: dict, why: list[str]) -> tuple:
    """Order models of one attempt: passing first, then most registered, then lowest reprojection error."""
    return (not why, stats["registered"], -stats["mean_reprojection_error"])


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


def consensus(candidates: dict[str, object], voters: dict[str, object], attempts: list[dict]) -> tuple[str, list[str]]:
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
    points about twice as badly as the rest); the disagreement is reported, and the ladder
    re-localises those cameras (`relocalise`). Absolute reprojection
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
                warnings.append(
                    f"attempts {a} and {b} disagree by more than {AGREE_DEG:g} deg on "
                    f"{', '.join(sorted(set(d) - good))} (median {median[a, b]:.2f} deg over "
                    f"{len(d)} shared images)"
                )
    for k in candidates:
        by_name[k]["unconfirmed"] = sorted({Path(n).stem for n in cams[k][0]} - confirmed[k])
    backed = [k for k in candidates if not by_name[k]["unconfirmed"]]
    if backed:
        return min(backed, key=lambda k: sum(v for (x, _), v in median.items() if x == k)), warnings

    def doubt(k: str) -> tuple:
        ratio = _camera_residual_ratio(candidates[k])
        return (
            len(by_name[k]["unconfirmed"]),
            max(ratio.get(n, math.inf) for n in by_name[k]["unconfirmed"]),
            -by_name[k]["registered"],
        )

    best = min(candidates, key=doubt)
    warnings.append(
        f"kept {best} (fewest unconfirmed cameras, whose reprojection error stands out least) but "
        f"no other attempt confirms {', '.join(by_name[best]['unconfirmed'])}: re-localising them against the confirmed cameras"
    )
    return best, warnings
