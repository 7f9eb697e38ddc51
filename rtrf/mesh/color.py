"""Vertex colours: from the field (at the vertex, or along a short inward ray) or from the photos.

Ways to colour vertices (capture-notes, "Mesh from a density field"):

- the simple one: query the field's colour at the vertex with the view direction `dirs`,
  `color_fn = lambda p, d: field.color(p, d)`; fast, but the surface sits at a low alpha level
  where colour may be washed out;
- a short inward ray (nerfstudio's texturing idea): render a ray that starts just outside the
  surface and points inward, `color_fn = lambda p, d: inward_ray_colors(render_fn, p, -d, offset,
  length)`, which composites what a camera looking at the surface would see; the ray's direction
  can be the normal's or, better for a field trained on few views, one a training camera had
  (`facing_camera`);
- or, outside the field, from the photos themselves (`photo_colors`, projective texturing): at
  their full resolution, for the points a photo sees; `color_vertices` does this and keeps the
  field's colour for the points no photo sees.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch
import trimesh

if TYPE_CHECKING:
    from ..cameras import Cameras
    from .views import RenderedViews

ColorFn = Callable[[torch.Tensor, torch.Tensor], "torch.Tensor | np.ndarray"]
"""(points (M, 3) float32, dirs (M, 3) float32 unit) -> rgb (M, 3) in 0..1 (tensor or array);
`rtrf.mesh.extract_mesh` calls it with the mesh vertices and dirs = -normal, the inward direction,
i.e. the direction of a view ray that looks at the vertex from straight outside."""

RenderFn = Callable[[torch.Tensor, torch.Tensor, float, float], "torch.Tensor | np.ndarray"]
"""(origins (m, 3) float32, dirs (m, 3) float32 unit, near, far world units) -> rgb (m, 3) in 0..1."""


DEFAULT_GREY = (200, 200, 200, 255)
"""RGBA vertex colour used when no colour function is given."""


def _to_numpy(x) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().float().cpu().numpy()
    return np.asarray(x)


@torch.no_grad()
def vertex_colors(
    color_fn: ColorFn | None,
    vertices: np.ndarray,
    normals: np.ndarray,
    chunk: int = 2**18,
    device: torch.device | str = "cpu",
) -> np.ndarray:
    """(V, 4) RGBA uint8 colours of vertices (V, 3) with outward normals (V, 3): color_fn called
    with at most `chunk` of them at a time and dirs = -normals (see `ColorFn`), or
    `DEFAULT_GREY` everywhere when color_fn is None."""
    n = len(vertices)
    rgba = np.empty((n, 4), np.uint8)
    if color_fn is None:
        rgba[:] = DEFAULT_GREY
        return rgba
    rgba[:, 3] = 255
    for start in range(0, n, chunk):
        sl = slice(start, min(start + chunk, n))
        pts = torch.from_numpy(np.ascontiguousarray(vertices[sl], np.float32)).to(device)
        dirs = torch.from_numpy(np.ascontiguousarray(-normals[sl], np.float32)).to(device)
        rgb = _to_numpy(color_fn(pts, dirs)).reshape(-1, 3).astype(np.float32)
        if len(rgb) != sl.stop - sl.start:
            raise ValueError(f"color_fn returned {len(rgb)} colours for {sl.stop - sl.start} points")
        rgba[sl, :3] = np.round(np.clip(np.nan_to_num(rgb), 0.0, 1.0) * 255.0).astype(np.uint8)
    return rgba


@torch.no_grad()
def inward_ray_colors(
    render_fn: RenderFn,
    vertices,
    normals,
    offset: float,
    length: float,
    chunk: int = 2**13,
    device: torch.device | str = "cpu",
) -> np.ndarray:
    """Colour surface points by rendering a short ray that looks at each one from outside.

    vertices: (M, 3) world points; normals: (M, 3) directions out of the surface toward the
    viewer (the outward normals, or `facing_camera`'s directions; normalised here), tensors or
    arrays. Ray k starts at vertices[k] + offset * n_k and points along -n_k; it is rendered over
    t in [0, length] (world units; `length` is the whole ray, so it crosses the surface when
    length > offset; e.g. offset = 2 voxels, length = 4 voxels).
    render_fn(origins (m, 3) float32, dirs (m, 3) float32 unit, near: float, far: float)
        -> rgb (m, 3) in 0..1, called with at most `chunk` rays at a time on `device`. Each ray
        costs the field as many points as render_fn samples along it (32 for
        `rtrf.render.render_segment`), so the default 2^13 rays bound a call to about 2^18 points,
        the same as `extract_mesh`'s density chunk.
    Returns (M, 3) float32 numpy array.
    """
    v = torch.as_tensor(_to_numpy(vertices), dtype=torch.float32).reshape(-1, 3)
    n = torch.as_tensor(_to_numpy(normals), dtype=torch.float32).reshape(-1, 3)
    if v.shape != n.shape:
        raise ValueError(f"vertices {tuple(v.shape)} and normals {tuple(n.shape)} differ in shape")
    n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    out = np.empty((len(v), 3), np.float32)
    for start in range(0, len(v), chunk):
        sl = slice(start, min(start + chunk, len(v)))
        nn = n[sl].to(device)
        origins = v[sl].to(device) + float(offset) * nn
        rgb = _to_numpy(render_fn(origins, -nn, 0.0, float(length))).reshape(-1, 3)
        if len(rgb) != sl.stop - sl.start:
            raise ValueError(f"render_fn returned {len(rgb)} colours for {sl.stop - sl.start} rays")
        out[sl] = rgb
    return out


def facing_camera(points: torch.Tensor, normals: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
    """(M, 3) unit directions from each point toward the camera that sees it most frontally.

    points, normals: (M, 3) world points and their outward normals; centres: (K, 3) camera
    centres. For each point, the camera whose direction from the point makes the smallest angle
    with its normal (occlusion is not checked). Colouring along such a direction asks the field
    for a view it was trained on, where the normal itself (straight down onto a floor seen from
    a 25-degree orbit, say) may be a direction no photo had.
    """
    facing = normals @ centres.T - (normals * points).sum(-1, keepdim=True)  # (M, K): (c - p) . n
    distance = torch.cdist(points, centres).clamp_min(1e-12)  # (M, K): |c - p|
    best = (facing / distance).argmax(dim=1)  # (M,)
    return torch.nn.functional.normalize(centres[best] - points, dim=-1)


def bilinear(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(H, W, C) image at pixel coordinates u, v (N,) each (pixel k spans [k, k + 1), its centre at
    k + 0.5; outside the image the nearest edge pixel) -> (N, C) float64."""
    h, w = image.shape[:2]
    x, y = np.clip(u - 0.5, 0, w - 1), np.clip(v - 0.5, 0, h - 1)
    x0, y0 = np.minimum(x.astype(np.int64), max(w - 2, 0)), np.minimum(y.astype(np.int64), max(h - 2, 0))
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    img = np.asarray(image)

    def at(yy: np.ndarray, xx: np.ndarray) -> np.ndarray:  # gather first, then widen to float64
        return img[yy, xx].astype(np.float64)

    return (
        at(y0, x0) * (1 - fx) * (1 - fy)
        + at(y0, x1) * fx * (1 - fy)
        + at(y1, x0) * (1 - fx) * fy
        + at(y1, x1) * fx * fy
    )


def _photo_weights(
    points: np.ndarray, normals: np.ndarray, cameras, k: int, visible: Callable[[int, np.ndarray], np.ndarray]
) -> np.ndarray:
    """(N,) weight of photo k (camera k at its image's size) for points (N, 3) with unit normals:
    (f_k cos / |c_k - p|)^2, the photo's pixels per unit of surface area there, where it sees the
    point from its front (cos = n . (c_k - p) / |c_k - p| > 0), inside the image and unblocked
    (`visible`); 0 elsewhere."""
    u, v, z = cameras.project(k, points)
    d = cameras.centers[k] - points
    dist = np.maximum(np.linalg.norm(d, axis=1), 1e-12)
    cos = (normals * d).sum(1) / dist
    ok = (z > 0) & (cos > 0) & (u >= 0) & (u < cameras.width[k]) & (v >= 0) & (v < cameras.height[k])
    ok[ok] = visible(k, points[ok])
    return np.where(ok, (float(cameras.fx[k]) * cos / dist) ** 2, 0.0)


def _unit_rows(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, np.float64).reshape(-1, 3)
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)


@dataclass(frozen=True)
class Photos:
    """The photos a surface is read from. cameras: `rtrf.cameras.Cameras`, K views at their images'
    sizes; images: K images in camera order, each (H_k, W_k, 4) float32, colour premultiplied by
    alpha and alpha, in 0..1 (alpha 1 for an ordinary photo), read once, one at a time (a generator
    will do); visible(k, points (M, 3)) -> (M,) bool: photo k's view of the point is not blocked."""

    cameras: Cameras
    images: Iterable[np.ndarray]
    visible: Callable[[int, np.ndarray], np.ndarray]


def photo_colors(points: np.ndarray, normals: np.ndarray, photos: Photos) -> tuple[np.ndarray, np.ndarray]:
    """Colours of surface points read from the photos that see them (projective texturing).

    points, normals: (M, 3) world points and their outward normals.
    Each photo that sees a point from its front (the point inside the image) gives its bilinear
    colour, weighted by `_photo_weights`, (f_k cos / |c_k - p|)^2, the number of its pixels per unit
    of surface area there, so the closest and most frontal views dominate, and by the pixel's
    alpha. The photos hold the colour at their full resolution, which a field trained on fewer
    pixels, or from few views, blurs.
    Returns rgb (M, 3) float32 in 0..1 (0 where no photo sees the point) and seen (M,) bool.
    """
    p, n = np.asarray(points, np.float64).reshape(-1, 3), _unit_rows(normals)
    color, weight = np.zeros((len(p), 3)), np.zeros(len(p))
    for k, image in enumerate(photos.images):
        wk = _photo_weights(p, n, photos.cameras, k, photos.visible)
        ok = wk > 0
        if not ok.any():
            continue
        u, v, _ = photos.cameras.project(k, p[ok])
        rgba = bilinear(image, u, v)
        color[ok] += wk[ok, None] * rgba[:, :3]
        weight[ok] += wk[ok] * rgba[:, 3]
    seen = weight > 0
    rgb = np.zeros((len(p), 3), np.float32)
    rgb[seen] = np.clip(color[seen] / weight[seen, None], 0.0, 1.0)
    return rgb, seen


def color_vertices(
    mesh: trimesh.Trimesh,
    field_color: ColorFn,
    device: torch.device,
    photos: tuple[Cameras, Iterable[np.ndarray], RenderedViews] | None,
    tolerance: float,
) -> dict:
    """Colour the mesh's vertices (model frame) in place: where `photos` (the training cameras at
    their images' size, those images as `photo_colors` takes them, and the same views rendered) has
    a photo that sees a vertex (visibility: the rendered depth + `tolerance`, world units), from the
    photos; elsewhere, or everywhere when `photos` is None, from `field_color` (a `ColorFn`).
    Returns {"from_photos", "from_field"}: vertex counts."""
    verts, normals = np.asarray(mesh.vertices), np.asarray(mesh.vertex_normals)
    rgba = np.full((len(verts), 4), 255, np.uint8)
    seen = np.zeros(len(verts), bool)
    if photos is not None:
        cameras, images, views = photos
        rgb, seen = photo_colors(verts, normals, Photos(cameras, images, lambda k, p: views.sees(k, p, tolerance)))
        rgba[seen, :3] = np.round(rgb[seen] * 255.0).astype(np.uint8)
    if not seen.all():
        rgba[~seen] = vertex_colors(field_color, verts[~seen], normals[~seen], device=device)
    mesh.visual.vertex_colors = rgba
    return {"from_photos": int(seen.sum()), "from_field": int((~seen).sum())}
