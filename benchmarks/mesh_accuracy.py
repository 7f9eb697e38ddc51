"""A run's mesh against the procedural capture's true surface:
`python benchmarks/mesh_accuracy.py RUN CAPTURE` (RUN: a run's output folder, CAPTURE: the folder
`make_capture` wrote, with ground_truth/). The mesh (capture frame) is mapped onto the true frame by
the Umeyama similarity of the camera centres. Prints:

- the F-score at 1 % of the true box diagonal against the whole true surface and against its part
  that a training camera sees (the slab's underside and sides, and the faces turned away from the
  25-degree orbit, are in no photo; the precision is the same for both);
- the share of the mesh's area by distance to the truth (fractions of the diagonal);
- the mean absolute vertex-colour error (0..1) over vertices inside the true bounds, against the
  true texture at the vertex and at the nearest true surface point;
- `photo_bound`: the same errors for colours taken straight from the training photos as the mesh
  stage takes them (`rtrf.mesh.photo_colors`), but with the true cameras and the visibility of the
  true geometry, at the vertices seen in one: what colouring this geometry from the photos could
  give at best, against the mesh's colours on the same vertices ("field_*": the mesh's own, from
  the photos or the field as the run chose);
- `floor`: what no mesh can beat on this capture: points sampled on the true surface (area-weighted)
  coloured from the training photos with the true cameras and the true visibility; the error where
  a photo sees the point, the share of the surface no training photo (and no photo at all) sees, and
  the whole-surface error if each unseen point got the texture's median colour, the best constant.
"""

import json
import sys
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image
from scipy.spatial import cKDTree

from examples.procedural import cast_rays, texture_rgb
from pipeline.handoffs import CamerasFile, Scene, Views
from pipeline.pose_eval import umeyama
from rtrf.cameras import load_cameras_json
from rtrf.mesh import Photos, fscore
from rtrf.mesh import photo_colors as mesh_photo_colors

N_SAMPLES = 100000
N_NEAREST = 2_000_000  # true surface samples for the nearest true point of a vertex
DISTANCE_BINS = [0, 0.0025, 0.005, 0.01, 0.02, 0.05, np.inf]  # fractions of the box diagonal


def project(points: np.ndarray, cams, i: int, tolerance: float):
    """Points (N, 3) in camera i: (u, v) pixel coordinates (N,) each, and (N,) bool where the point is
    in front, inside the image and the first surface hit from the camera (within `tolerance`)."""
    c = cams.centers[i]
    d = points - c
    dist = np.linalg.norm(d, axis=1)
    hit, _ = cast_rays(c, d / dist[:, None])
    u, v, z = cams.project(i, points)
    in_view = (z > 0) & (u >= 0) & (u < cams.width[i]) & (v >= 0) & (v < cams.height[i])
    return u, v, in_view & (np.abs(hit - dist) < tolerance)


def visible(points: np.ndarray, cams, index: list[int], tolerance: float) -> np.ndarray:
    """(N,) bool: the true surface point is in view of, and unoccluded from, one of cameras `index`."""
    seen = np.zeros(len(points), bool)
    for i in index:
        seen |= project(points, cams, i, tolerance)[2]
    return seen


def photo_colors(
    points: np.ndarray, normals: np.ndarray, cams, index: list[int], images: list[Path], tolerance: float
) -> tuple[np.ndarray, np.ndarray]:
    """`rtrf.mesh.photo_colors` of points from the photos `images` of cameras `index`, with the true
    visibility (`project`) instead of a rendered depth: colours (N, 3) and (N,) bool where one photo
    sees the point."""
    rgb = [np.asarray(Image.open(path).convert("RGB"), np.float32) / 255.0 for path in images]
    sub = cams.subset(index)
    sub = sub.resized(np.array([im.shape[1] for im in rgb]) / sub.width)  # cameras at the photos' size
    rgba = (np.concatenate([im, np.ones_like(im[..., :1])], -1) for im in rgb)
    return mesh_photo_colors(points, normals, Photos(sub, rgba, lambda k, p: project(p, sub, k, tolerance)[2]))


def colour_floor(
    cap: Path, truth: trimesh.Trimesh, diag: float, cams, names: list[str], train: list[str], n_samples: int = N_SAMPLES
) -> dict:
    """The whole-surface vertex-colour error of a perfect mesh coloured from the training photos
    `train` (names) of capture `cap`, whose true mesh, box diagonal, cameras and their names
    `to_true_frame` gives: see the module's `floor`."""
    points, face = trimesh.sample.sample_surface(truth, n_samples, seed=2)
    tex = texture_rgb(points)

    index = [names.index(n) for n in train]
    images = [next((cap / "images").glob(n + ".*")) for n in train]
    c, seen = photo_colors(points, truth.face_normals[face], cams, index, images, 1e-3 * diag)
    e = np.abs(c - tex).mean(1)
    seen_any = visible(points, cams, list(range(len(names))), 1e-3 * diag)
    constant = np.abs(tex - np.median(tex, 0)).mean(1)
    return {
        "photo_at_seen": float(e[seen].mean()),
        "unseen_by_training": float(1 - seen.mean()),
        "unseen_by_any_photo": float(1 - seen_any.mean()),
        "median_colour_error": float(constant.mean()),
        "whole_surface": float(np.where(seen, e, constant).mean()),
    }


def to_true_frame(run: Path, cap: Path):
    """(map: capture-frame points (N, 3) -> the true frame, by the Umeyama similarity of the camera
    centres; the true mesh; its box diagonal; the true cameras and their names)."""
    posed = CamerasFile.load(run / "poses")
    names, cams = posed.names, posed.cameras
    true_names, true_cams, _ = load_cameras_json(cap / "ground_truth" / "cameras.json")
    s, rot, t = umeyama(cams.centers, true_cams.centers[[true_names.index(n) for n in names]])
    truth = trimesh.load(cap / "ground_truth" / "mesh.ply", process=False)
    diag = float(np.linalg.norm(truth.bounds[1] - truth.bounds[0]))
    return (lambda x: s * x @ rot.T + t), truth, diag, true_cams, true_names


def normalized_to_capture(run: Path):
    """Map: points (N, 3) in the run's normalised frame (its model's) -> the capture frame."""
    m = np.linalg.inv(np.asarray(Scene.load(run / "frame").normalized_from_capture))
    return lambda x: x @ m[:3, :3].T + m[:3, 3]


def main(run: Path, cap: Path) -> dict:
    to_true, truth, diag, true_cams, true_names = to_true_frame(run, cap)
    mesh = trimesh.load(run / "mesh" / "mesh.ply", process=False)
    v = to_true(mesh.vertices)
    pred = trimesh.Trimesh(v, mesh.faces, process=False)
    f = fscore(pred, truth, 0.01 * diag, n_samples=N_SAMPLES)
    train = Views.load(run / "views").train
    train_index = [true_names.index(n) for n in train]
    g, _ = trimesh.sample.sample_surface(truth, N_SAMPLES, seed=0)
    seen = visible(g, true_cams, train_index, 1e-3 * diag)
    p, _ = trimesh.sample.sample_surface(pred, N_SAMPLES, seed=0)
    recall_seen = float(np.mean(cKDTree(p).query(g[seen])[0] <= 0.01 * diag))
    prec = f["precision"]
    f_seen = 0.0 if prec + recall_seen == 0 else 2 * prec * recall_seen / (prec + recall_seen)

    dense, _ = trimesh.sample.sample_surface(truth, N_NEAREST, seed=1)
    tree = cKDTree(dense)
    face_dist = tree.query(pred.triangles_center)[0] / diag
    area = np.histogram(face_dist, bins=DISTANCE_BINS, weights=pred.area_faces)[0] / pred.area

    inside = np.all((v >= truth.bounds[0] - 0.01 * diag) & (v <= truth.bounds[1] + 0.01 * diag), 1)
    vi = v[inside]
    at_vertex, at_nearest = texture_rgb(vi), texture_rgb(dense[tree.query(vi)[1]])
    field = np.asarray(mesh.visual.vertex_colors)[inside, :3] / 255.0
    images = [next((cap / "images").glob(n + ".*")) for n in train]
    photo, photo_seen = photo_colors(vi, pred.vertex_normals[inside], true_cams, train_index, images, 0.01 * diag)

    def err(c, truth_c, sel=slice(None)):
        return float(np.abs(c[sel] - truth_c[sel]).mean())

    return {
        "fscore": f,
        "seen": {"fraction_of_truth": float(seen.mean()), "recall": recall_seen, "fscore": f_seen},
        "diag": diag,
        "area_by_distance": dict(zip([f"<{b:g}" for b in DISTANCE_BINS[1:]], area.tolist())),
        "mean_abs_color_error": err(field, at_vertex),
        "color_error_at_nearest_true_point": err(field, at_nearest),
        "photo_bound": {
            "vertices_seen": float(photo_seen.mean()),
            "photo_at_vertex": err(photo, at_vertex, photo_seen),
            "photo_at_nearest": err(photo, at_nearest, photo_seen),
            "field_at_vertex": err(field, at_vertex, photo_seen),
            "field_at_nearest": err(field, at_nearest, photo_seen),
        },
        "floor": colour_floor(cap, truth, diag, true_cams, true_names, train),
        "vertices": len(v),
        "inside_fraction": float(inside.mean()),
    }


if __name__ == "__main__":
    print(json.dumps(main(Path(sys.argv[1]), Path(sys.argv[2])), indent=1, default=float))
