"""Decimation to a face budget, and PLY / GLB export."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import trimesh


class DecimationUnavailableError(RuntimeError):
    """`max_faces` was requested but no mesh decimation backend is installed."""


def decimation_available() -> bool:
    """Whether `max_faces` can be honoured (trimesh's quadric decimation needs fast_simplification)."""
    try:
        import fast_simplification  # noqa: F401
    except ImportError:
        return False
    return True


def _check_decimation(max_faces: int | None) -> None:
    if max_faces is None:
        return
    if int(max_faces) < 4:
        raise ValueError(f"max_faces must be at least 4, got {max_faces}")
    if not decimation_available():
        raise DecimationUnavailableError(
            "max_faces needs mesh decimation, which trimesh does through the optional package "
            "'fast-simplification' (not installed): install it (pip install fast-simplification) "
            "or leave max_faces unset"
        )


TAUBIN_ITERATIONS = 3
"""Taubin smoothing passes of `decimate_mesh`'s fallback (each moves a vertex a fraction of a voxel)."""


def _quadric(mesh: trimesh.Trimesh, max_faces: int) -> trimesh.Trimesh:
    # What trimesh's Trimesh.simplify_quadric_decimation(face_count=...) calls, called directly so
    # that its signature (which changed within trimesh 4) does not matter.
    from fast_simplification import simplify

    vertices, faces = simplify(
        np.ascontiguousarray(mesh.vertices, np.float64),
        np.ascontiguousarray(mesh.faces, np.int64),
        target_count=int(max_faces),
    )
    return trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False)


def decimate_mesh(mesh: trimesh.Trimesh, max_faces: int) -> tuple[trimesh.Trimesh, bool]:
    """Quadric edge-collapse decimation (fast-simplification, trimesh's backend) to at most `max_faces`.

    Returns (a new mesh without colours, built with process=False, smoothed): a mesh with at most
    `max_faces` faces is returned as it is. The collapse refuses edges whose removal would turn a
    neighbouring face by more than about 80 degrees, so on a voxel staircase (marching cubes on a
    near-binary density, where neighbouring faces meet at right angles) it stalls well above the
    budget; then a copy is smoothed with `TAUBIN_ITERATIONS` Taubin passes (volume-preserving,
    a fraction of a voxel) and decimated again (smoothed = True). The result can still exceed
    `max_faces` on a mesh neither route can reduce; the caller checks.
    """
    if len(mesh.faces) <= int(max_faces):
        return mesh, False
    simple = _quadric(mesh, max_faces)
    if len(simple.faces) <= int(max_faces):
        return simple, False
    smooth = trimesh.Trimesh(np.asarray(mesh.vertices, np.float64).copy(), np.asarray(mesh.faces), process=False)
    trimesh.smoothing.filter_taubin(smooth, iterations=TAUBIN_ITERATIONS)
    retry = _quadric(smooth, max_faces)
    return (retry, True) if len(retry.faces) < len(simple.faces) else (simple, False)


def _check_similarity(transform: np.ndarray) -> np.ndarray:
    t = np.asarray(transform, np.float64)
    if t.shape != (4, 4):
        raise ValueError(f"transform must be a 4x4 matrix, got shape {t.shape}")
    if not np.allclose(t[3], [0, 0, 0, 1]):
        raise ValueError(f"transform's last row must be [0, 0, 0, 1], got {t[3].tolist()}")
    a = t[:3, :3]
    s2 = np.mean(np.sum(a * a, axis=0))
    if s2 <= 0 or not np.allclose(a.T @ a, s2 * np.eye(3), rtol=1e-6, atol=1e-9 * max(1.0, s2)):
        raise ValueError("transform must be a similarity (rotation times uniform scale, plus translation)")
    return t


def _atomic_export(mesh: trimesh.Trimesh, path: Path, file_type: str, **kwargs) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        data = mesh.export(file_type=file_type, **kwargs)
        tmp.write_bytes(data if isinstance(data, bytes) else data.encode())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def save_mesh(
    mesh: trimesh.Trimesh, ply_path: str | Path, glb_path: str | Path | None = None, transform: np.ndarray | None = None
) -> trimesh.Trimesh:
    """Write a binary PLY (with RGBA uint8 vertex colours) and optionally a GLB.

    transform: optional (4, 4) similarity (rotation times uniform scale, plus translation)
        applied to a copy of the mesh before writing, e.g. the inverse of the scene normalisation
        to go back to the capture's own frame; `mesh` itself is not changed.
    Each file is written to a temporary name in its folder and then renamed. Returns the mesh as
    written.
    """
    out = mesh.copy()
    if transform is not None:
        out.apply_transform(_check_similarity(transform))
    _atomic_export(out, Path(ply_path), "ply", encoding="binary")
    if glb_path is not None:
        _atomic_export(out, Path(glb_path), "glb")
    return out
