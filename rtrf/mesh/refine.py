"""Vertices moved to where the photos agree, and smoothed.

`refine_vertices` moves each vertex that two or more photos see along its normal to where they
agree best (`photo_disagreement`, the variance of their colours along the normal, and
`best_offsets`, its clear minimum); `smooth` then takes out the roughness the per-vertex offsets
leave (Taubin passes, volume-preserving).
"""

from __future__ import annotations

import math

import numpy as np
import trimesh

from .color import Photos, _photo_weights, _unit_rows, bilinear

REFINE_STEPS = 41
"""Offsets `photo_disagreement` tries along each normal, evenly spaced over [-max_offset, max_offset]."""


REFINE_MIN_DIP = 0.5
"""`best_offsets` moves a point only where the photos' disagreement at the best offset is below
this fraction of its mean over all the offsets tried: a clear minimum. On a surface without texture
the disagreement is flat and the point stays."""


REFINE_MIN_CONTRAST = (1.0 / 255.0) ** 2
"""...and only where that mean exceeds the variance of one 8-bit level (colour in 0..1, summed over
rgb): below it the photos cannot tell the offsets apart."""


REFINE_POOL_RINGS = 2
"""`refine_vertices` averages each vertex's disagreement with its neighbours' up to this many edges
away (`_pool_rings`): about 19 vertices, a patch a few pixels wide in the photos."""


def photo_disagreement(
    points: np.ndarray, normals: np.ndarray, photos: Photos, max_offset: float, steps: int = REFINE_STEPS
) -> tuple[np.ndarray, np.ndarray]:
    """How much the photos that see each surface point disagree along its normal line
    (multi-view photo-consistency, one line per point).

    points, normals: (M, 3) world points and their outward normals; photos: `Photos`; max_offset:
    world units.
    The photos that see a point (`_photo_weights`, at the point itself) are read at `steps` points
    p + t n, t evenly over [-max_offset, max_offset]; at each t their disagreement is the weighted
    variance of their colours (weights `_photo_weights` times the pixel's alpha, summed over rgb).
    Where the surface truly lies the photos show the same texture point and agree; off it, each
    shows a different point.
    Returns t (S,) world units and cost (S, M) float32: NaN where fewer than two photos see the
    point, or every photo reads a transparent pixel there (beyond an alpha photo's silhouette).
    """
    p, n = np.asarray(points, np.float64).reshape(-1, 3), _unit_rows(normals)
    if not max_offset > 0 or steps < 3:
        raise ValueError(f"max_offset must be positive and steps at least 3, got {max_offset}, {steps}")
    t = np.linspace(-max_offset, max_offset, steps)
    cost = np.full((steps, len(p)), np.nan, np.float32)
    cameras = photos.cameras
    weights = np.array([_photo_weights(p, n, cameras, k, photos.visible) for k in range(len(cameras))]).reshape(
        -1, len(p)
    )
    cand = np.flatnonzero((weights > 0).sum(0) >= 2)
    if not len(cand):
        return t, cost
    # sums of w * colour, w * |colour|^2 and w; float32 (their rounding, ~1e-7 of a colour, lies far
    # below REFINE_MIN_CONTRAST) halves the memory: 41 x 20 bytes a point, 0.5 GB for 600,000
    s1 = np.zeros((steps, len(cand), 3), np.float32)
    s2 = np.zeros((steps, len(cand)), np.float32)
    sw = np.zeros((steps, len(cand)), np.float32)
    pc, nc = p[cand], n[cand]
    for k, image in enumerate(photos.images):
        sel = np.flatnonzero(weights[k, cand] > 0)
        if not len(sel):
            continue
        wk = weights[k, cand[sel]]
        for i, ti in enumerate(t):
            u, v, _ = cameras.project(k, pc[sel] + ti * nc[sel])
            rgba = bilinear(image, u, v)
            a = np.maximum(rgba[:, 3], 1e-6)
            rgb = rgba[:, :3] / a[:, None]  # premultiplied -> colour
            w = wk * rgba[:, 3]
            s1[i, sel] += w[:, None] * rgb
            s2[i, sel] += w * (rgb * rgb).sum(1)
            sw[i, sel] += w
    with np.errstate(invalid="ignore", divide="ignore"):
        s1 /= sw[..., None]  # the mean colour, in place
        cost[:, cand] = np.where(sw > 0, s2 / sw - np.einsum("smc,smc->sm", s1, s1), np.nan)
    return t, cost


def best_offsets(t: np.ndarray, cost: np.ndarray, min_dip: float = REFINE_MIN_DIP) -> tuple[np.ndarray, np.ndarray]:
    """The offset along each line where `cost` (S, M), sampled at t (S,), is least; NaN: no sample.
    The best sample is refined by a parabola through it and its neighbours. A point gets an offset
    only where its best sample lies strictly inside the range and below `min_dip` times the mean
    cost over the range, a mean above `REFINE_MIN_CONTRAST`.
    Returns offsets (M,) float64, units of t (0 where the point stays), and moved (M,) bool."""
    c = np.where(np.isnan(cost), np.inf, cost).astype(np.float64)
    steps, m = c.shape
    best = np.argmin(c, 0)
    cols = np.arange(m)
    lowest = c[best, cols]
    finite = np.isfinite(c)
    average = np.where(finite, c, 0.0).sum(0) / np.maximum(finite.sum(0), 1)
    inside = (best > 0) & (best < steps - 1)
    ok = np.isfinite(lowest) & inside & (lowest < min_dip * average) & (average > REFINE_MIN_CONTRAST)
    b = np.clip(best, 1, steps - 2)
    c0, c1, c2 = c[b - 1, cols], c[b, cols], c[b + 1, cols]
    with np.errstate(invalid="ignore"):
        curvature = c0 - 2 * c1 + c2
        good = np.isfinite(curvature) & (curvature > 0)
        shift = np.where(good, 0.5 * (c0 - c2) / np.where(good, curvature, 1.0), 0.0)
    offsets = np.zeros(m)
    offsets[ok] = t[b[ok]] + np.clip(shift[ok], -0.5, 0.5) * (t[1] - t[0])
    return offsets, ok


def _pool_rings(mesh: trimesh.Trimesh, cost: np.ndarray, rings: int) -> np.ndarray:
    """cost (S, V) per vertex averaged with its neighbours up to `rings` edges away, sample by
    sample, over the samples that are not NaN (NaN where none is): a patch of surface, as a stereo
    matcher sums its cost over a window, so that one noisy pixel does not decide a vertex."""
    from scipy.sparse import coo_matrix, identity

    e = np.asarray(mesh.edges_unique)
    v = len(mesh.vertices)
    a = coo_matrix(
        (np.ones(2 * len(e), np.float32), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(v, v)
    ).tocsr() + identity(v, np.float32, format="csr")
    reach = a
    for _ in range(rings - 1):
        reach = reach @ a
    reach.data[:] = 1.0
    have = ~np.isnan(cost)
    total = reach @ np.where(have, cost, 0.0).T.astype(np.float32)
    count = reach @ have.T.astype(np.float32)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / count, np.nan).T.astype(np.float32)


def _ring_median(mesh: trimesh.Trimesh, offsets: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """offsets (V,) along the vertex normals, replaced where `valid` by the median of the vertex's own
    and of what its valid one-ring neighbours (edges of the mesh) say: a neighbour moved to q puts
    the surface at (q - p) . n along this vertex's normal n. Elsewhere unchanged."""
    p, n = np.asarray(mesh.vertices), np.asarray(mesh.vertex_normals)
    q = p + offsets[:, None] * n
    e = np.asarray(mesh.edges_unique)
    src, dst = np.concatenate([e[:, 0], e[:, 1]]), np.concatenate([e[:, 1], e[:, 0]])
    keep = valid[src] & valid[dst]
    order = np.argsort(src[keep], kind="stable")
    src, dst = src[keep][order], dst[keep][order]
    counts = np.bincount(src, minlength=len(offsets))
    table = np.full((len(offsets), int(counts.max(initial=0)) + 1), np.nan)
    table[:, 0] = offsets
    table[src, np.arange(len(src)) - (np.cumsum(counts) - counts)[src] + 1] = ((q[dst] - p[src]) * n[src]).sum(1)
    out = np.asarray(offsets, np.float64).copy()
    out[valid] = np.nanmedian(table[valid], axis=1)
    return out


REFINE_MAX_TURN_DEG = 60.0
"""No face may turn by more than this (degrees) when its vertices move: marching cubes leaves
slivers, which two nearby offsets a fraction of a cell apart would fold over."""


REFINE_UNFOLD_HALVINGS = 4
"""`_unfold` halves the offsets of a face that turns too far this many times, then sets them to 0."""


def _unfold(faces: np.ndarray, verts: np.ndarray, normals: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """offsets (V,) along the vertex normals (V, 3) of verts (V, 3), shrunk so that no face (F, 3)
    turns by more than `REFINE_MAX_TURN_DEG`: the vertices of a face that would turn further halve
    their offsets, up to `REFINE_UNFOLD_HALVINGS` times, then go back to 0 (a face whose vertices
    all stay does not turn, so this ends)."""

    def face_normals(v: np.ndarray) -> np.ndarray:  # unnormalised, (F, 3)
        return np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])

    n0 = face_normals(verts)
    n0_len = np.linalg.norm(n0, axis=1)
    limit = math.cos(math.radians(REFINE_MAX_TURN_DEG))
    out = np.asarray(offsets, np.float64).copy()
    tries = 0
    while True:
        n1 = face_normals(verts + out[:, None] * normals)
        bad = (n0 * n1).sum(1) <= limit * n0_len * np.linalg.norm(n1, axis=1)
        if not bad.any():
            return out
        ids = np.unique(faces[bad])
        out[ids] = out[ids] * 0.5 if tries < REFINE_UNFOLD_HALVINGS else 0.0
        tries += 1


def refine_vertices(mesh: trimesh.Trimesh, photos: Photos, max_offset: float) -> dict:
    """Move the mesh's vertices (in place) along their normals to where the photos agree best.

    A field trained on a few views puts its surface a few grid cells from the truth; the photos,
    at their full resolution, put it within a fraction of a cell where their texture allows.
    Each vertex's `photo_disagreement` along its normal (photos, max_offset world units as there), averaged over its neighbours up to `REFINE_POOL_RINGS` edges away
    (`_pool_rings`), gives its offset (`best_offsets`); a median with what each moved vertex's moved
    one-ring neighbours say (`_ring_median`) removes the odd wrong minimum, and offsets that would
    turn a face by more than `REFINE_MAX_TURN_DEG` shrink (`_unfold`). Vertices without a clear
    minimum (fewer than two photos see them and their neighbours, or no texture) stay; the faces do
    not change. The offsets still differ from vertex to vertex by a fraction of a cell, so the
    surface is rougher than marching cubes left it: a few Taubin passes afterwards (`smooth`)
    take that out. Returns {"moved": vertices moved, "median_offset": the
    median |offset| of those, world units}.
    """
    verts, normals = np.asarray(mesh.vertices), np.asarray(mesh.vertex_normals)
    t, cost = photo_disagreement(verts, normals, photos, max_offset)
    offsets, moved = best_offsets(t, _pool_rings(mesh, cost, REFINE_POOL_RINGS))
    if moved.any():
        offsets = _unfold(np.asarray(mesh.faces), verts, normals, _ring_median(mesh, offsets, moved))
        mesh.vertices = verts + offsets[:, None] * normals
    moved = offsets != 0
    median = float(np.median(np.abs(offsets[moved]))) if moved.any() else 0.0
    return {"moved": int(moved.sum()), "median_offset": median}


def smooth(mesh: trimesh.Trimesh, passes: int) -> None:
    """`passes` Taubin smoothing passes on the mesh, in place (volume-preserving): they take out the
    vertex-to-vertex differences of the refined offsets, and marching cubes' own faceting."""
    trimesh.smoothing.filter_taubin(mesh, iterations=passes)
