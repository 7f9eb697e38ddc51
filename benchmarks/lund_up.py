"""The frame's up vector on lund_door against two independent estimates of the true vertical:
`python benchmarks/lund_up.py OUT` (OUT: a `rtrf-pipeline run .../lund_door/images --outputs frame`).

lund_door's ground-truth model has no gravity direction. Truth 1: the vanishing point of the
portal's near-vertical line segments (OpenCV LSD), per image with the ground-truth camera, averaged.
Truth 2: the dominant planes of the ground-truth sparse points (facade and doors, RANSAC), which
a true vertical lies in. Prints the angle of the frame's up, and of the mean camera up, to each;
also the frame's up against the vertical method applied to the true cameras (what pose error alone
costs) and the ground-truth world's -y axis against the true cameras' mean up (the model's own
orientation, which comes from its cameras).
"""

import sys
from pathlib import Path

import cv2
import numpy as np
import pycolmap

from pipeline.handoffs import CamerasFile, Scene
from pipeline.pose_eval import load_reference, umeyama

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "lund_door"


def vanishing_up(gt_names, gt) -> tuple[np.ndarray, np.ndarray]:
    """Mean vertical from each image's vertical vanishing point, and the per-image angles to it.

    Segment end points are undistorted with the ground-truth camera (SIMPLE_RADIAL, k = -0.034)
    before each segment's plane through the camera centre is formed.
    """
    camera = next(iter(pycolmap.Reconstruction(str(DATA / "colmap_ground_truth")).cameras.values()))
    lsd = cv2.createLineSegmentDetector()
    ups = []
    for i, stem in enumerate(gt_names):
        img = cv2.imread(str(next((DATA / "images").glob(stem + ".*"))), cv2.IMREAD_GRAYSCALE)
        s = 1000 / max(img.shape)
        lines = lsd.detect(cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA))[0].reshape(-1, 4) / s
        dx, dy = lines[:, 2] - lines[:, 0], lines[:, 3] - lines[:, 1]
        length = np.hypot(dx, dy)
        keep = (np.degrees(np.arctan2(np.abs(dx), np.abs(dy))) < 20) & (length > 60)
        p1 = np.c_[camera.cam_from_img(lines[keep, :2].astype(np.float64)), np.ones(keep.sum())]
        p2 = np.c_[camera.cam_from_img(lines[keep, 2:].astype(np.float64)), np.ones(keep.sum())]
        n = np.cross(p1, p2)  # each segment's plane normal through the camera centre
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        w = wt = length[keep]
        for _ in range(10):  # the direction d with n . d = 0, reweighted
            d = np.linalg.svd(n * wt[:, None])[2][-1]
            r = np.abs(n @ d)
            wt = np.where(r > 0.05, 0.0, w / np.maximum(r, 0.01))
        d = -d if d[1] > 0 else d  # image up is -y
        ups.append(gt.c2w[i, :3, :3] @ d)
    ups = np.array(ups)
    mean = ups.mean(0) / np.linalg.norm(ups.mean(0))
    return mean, np.degrees(np.arccos(np.clip(ups @ mean, -1, 1)))


def plane_normals(n_planes: int = 2, seed: int = 0) -> list[np.ndarray]:
    rec = pycolmap.Reconstruction(str(DATA / "colmap_ground_truth"))
    pts = np.array([rec.point3D(i).xyz for i in rec.point3D_ids()])
    thr = 0.005 * np.ptp(pts, 0).max()
    rng = np.random.default_rng(seed)
    normals = []
    for _ in range(n_planes):
        best = None
        for _ in range(3000):
            a, b, c = pts[rng.choice(len(pts), 3, replace=False)]
            n = np.cross(b - a, c - a)
            if np.linalg.norm(n) < 1e-12:
                continue
            inl = np.abs((pts - a) @ (n / np.linalg.norm(n))) < thr
            if best is None or inl.sum() > best.sum():
                best = inl
        q = pts[best]
        normals.append(np.linalg.svd(q - q.mean(0))[2][-1])
        pts = pts[~best]
    return normals


def main(out: Path) -> None:
    gt_names, gt = load_reference(DATA / "colmap_ground_truth")
    posed = CamerasFile.load(out / "poses")
    names, cams = posed.names, posed.cameras
    t = np.array(Scene.load(out / "frame").normalized_from_capture)
    _, rot, _ = umeyama(cams.centers, gt.centers[[gt_names.index(Path(n).stem) for n in names]])
    up = rot @ (t[:3, :3].T @ np.array([0.0, 0.0, 1.0]))
    up /= np.linalg.norm(up)
    mean_cam = -gt.c2w[:, :3, 1].mean(0)
    mean_cam /= np.linalg.norm(mean_cam)
    vp, spread = vanishing_up(gt_names, gt)
    normals = plane_normals()
    x_axes = gt.c2w[:, :3, 0]
    vertical_gt = np.linalg.svd(x_axes)[2][-1]  # the vertical method on the true cameras
    vertical_gt = vertical_gt if vertical_gt @ mean_cam > 0 else -vertical_gt
    print(f"vanishing-point vertical: per-image spread median {np.median(spread):.2f}, max {spread.max():.2f} deg")
    print(
        f"the ground-truth world's -y axis is {np.degrees(np.arccos(np.clip(-mean_cam[1], -1, 1))):.3f} deg "
        "from the true cameras' mean up (the model is oriented by its cameras, not by gravity)"
    )
    print(
        f"frame up: {np.degrees(np.arccos(np.clip(up @ vertical_gt, -1, 1))):.3f} deg from the vertical "
        "method applied to the true cameras (the pose error's share)"
    )
    for label, u in (("frame up", up), ("mean camera up", mean_cam), ("vanishing point", vp)):
        off = ", ".join(f"{np.degrees(np.arcsin(abs(u @ n))):.2f}" for n in normals)
        print(
            f"{label}: {np.degrees(np.arccos(np.clip(u @ vp, -1, 1))):.2f} deg from the vanishing-point "
            f"vertical, out of the point planes by {off} deg"
        )


if __name__ == "__main__":
    main(Path(sys.argv[1]))
