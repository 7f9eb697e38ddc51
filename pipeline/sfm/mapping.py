"""The mappers of the ladder: COLMAP's incremental mapper (default or sparse-set thresholds) and
the global (GLOMAP) mapper, seeded, each run into its own output folder."""

from __future__ import annotations

import shutil
from pathlib import Path

MIN_IMAGES = 3
"""Fewer photos than this cannot give a checked reconstruction."""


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


def run_mapper(pycolmap, kind: str, db_path: Path, image_dir: Path, out_dir: Path, names: list[str], seed: int) -> dict:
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
