"""A mesh's silhouettes against the alpha masks of a posed RGBA dataset's test views (Blender /
NeRF-synthetic): `python benchmarks/mesh_silhouette.py DATASET MESH [MESH ...]`, each MESH in the
dataset's frame (the mesh stage's default capture frame). Prints, over every 8th test view, the
mean intersection over union of the mask (alpha > 1/2) and the mesh's silhouette (600,000 surface
samples projected, gaps closed by two dilations), the share of the silhouette outside the mask
(surface where there is none) and of the mask outside the silhouette (surface missing).
"""

import sys
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image
from scipy import ndimage

from pipeline.formats import load_posed

N_SAMPLES = 600_000
EVERY = 8


def silhouette_scores(dataset: Path, mesh_path: Path) -> dict:
    ds = load_posed(dataset)
    test = [i for i, s in enumerate(ds.split) if s == "test"][::EVERY]
    points, _ = trimesh.sample.sample_surface(trimesh.load(mesh_path, process=False), N_SAMPLES, seed=0)
    iou, outside, missed = [], [], []
    for i in test:
        mask = np.asarray(Image.open(ds.files[i]))[..., 3] > 127
        u, v, z = ds.cameras.project(i, points)
        ok = (z > 0) & (u >= 0) & (u < mask.shape[1]) & (v >= 0) & (v < mask.shape[0])
        sil = np.zeros_like(mask)
        sil[v[ok].astype(int), u[ok].astype(int)] = True
        sil = ndimage.binary_closing(sil, iterations=2)
        iou.append((sil & mask).sum() / (sil | mask).sum())
        outside.append((sil & ~mask).sum() / sil.sum())
        missed.append((mask & ~sil).sum() / mask.sum())
    return {
        "views": len(test),
        "iou": float(np.mean(iou)),
        "outside_mask": float(np.mean(outside)),
        "mask_missed": float(np.mean(missed)),
    }


if __name__ == "__main__":
    for path in sys.argv[2:]:
        print(path, silhouette_scores(Path(sys.argv[1]), Path(path)))
