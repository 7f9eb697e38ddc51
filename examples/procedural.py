"""An embedded capture the project renders itself, with exact ground truth.

A small numpy ray caster renders a textured procedural scene (a ground slab and four
primitives standing on it) from an orbit of cameras. The photos go through structure from
motion like a user's capture; the known cameras, depth and surface let the poses, the
radiance field and the extracted mesh be checked against ground truth.

Scene frame (before `scale`): z up, everything inside the box SCENE_BOUNDS
(|x|, |y| <= 1.2, -0.1 <= z <= 0.75) and within SCENE_RADIUS (1.71, the slab corners) of the
origin:

- ground slab: box x, y in [-1.2, 1.2], z in [-0.1, 0] (top at z = 0),
- one primitive per quadrant of the slab top, all standing on z = 0:
  a sphere sunk into the slab (+x +y), an upright box (-x +y),
  a cylinder with caps (-x -y), a low box turned 30 degrees about z (+x -y).

Everything is opaque. The colour of a surface point is exactly `texture_rgb(point)`, a solid
(3D) texture with no view-dependent term; rays that miss get `sky_rgb(direction)`, a smooth
gradient that depends on the ray direction only. All lengths (positions, depths, the mesh)
multiply by `scale`; images do not change with it.

Layouts: a layout is a small writer (`LAYOUTS`, `register_layout`) on top of the one renderer
(`render_views`); `make_capture` renders once and hands the views to the writer, then writes
the ground truth (cameras, mesh) and a README common to all layouts.

    python -m examples.procedural OUT --views 30 --layout photos
    python -m examples.procedural OUT --views 24 --width 160 --height 90 --layout nsvf   # Tanks and Temples layout
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from examples.capture_io import capture_parser, save_rgba, to_uint8, write_ground_truth_cameras, write_transforms
from rtrf.cameras import OPENGL_TO_OPENCV, Cameras

SCENE_NAME = "procedural-v1"
SCENE_BOUNDS = np.array([[-1.2, -1.2, -0.1], [1.2, 1.2, 0.75]])
"""Tight axis-aligned bounds (min, max) of the scene, scene units (times `scale`)."""
SCENE_RADIUS = 1.71
"""Radius (scene units, times `scale`) of a sphere about the origin holding the whole scene."""
LOOK_AT = np.array([0.0, 0.0, 0.2])
"""Point (scene units, times `scale`) the orbit cameras look at."""

_CHUNK = 1 << 14  # rays per vectorised batch


# ------------------------------------------------------------------------------------------
# solid texture and sky
# ------------------------------------------------------------------------------------------
_U64 = np.uint64
_HX, _HY, _HZ = _U64(0x9E3779B97F4A7C15), _U64(0xC2B2AE3D27D4EB4F), _U64(0x165667B19E3779F9)
_HMIX = _U64(0xFF51AFD7ED558CCD)
# Arrays are handled as separate x, y, z components of at most _CHUNK elements: small
# (N, 3) @ (3, 3) products and reductions over a length-3 axis are far slower in numpy.


def _mix(h: np.ndarray) -> np.ndarray:
    """Finalise a uint64 lattice hash (in place)."""
    h ^= h >> _U64(33)
    h *= _HMIX
    h ^= h >> _U64(29)
    return h


def _fields(h: np.ndarray) -> np.ndarray:
    """(N,) uint64 hashes -> (N, 4) uint16 fields; the first three are used as rgb."""
    return h.view(np.uint16).reshape(-1, 4)


def _affine(x: np.ndarray, y: np.ndarray, z: np.ndarray, m: np.ndarray, off: np.ndarray) -> list[np.ndarray]:
    """Components of m @ (x, y, z) + off."""
    return [m[k, 0] * x + m[k, 1] * y + m[k, 2] * z + off[k] for k in range(3)]


def _lattice(q: list[np.ndarray], salt: int) -> tuple[list[list[np.ndarray]], list[np.ndarray]]:
    """For lattice coordinates q (3 arrays (N,)): per axis the hashed coordinates of the two
    cell corners around each point, and the fractional positions in the cell."""
    corners, fracs = [], []
    for k, mult in enumerate((_HX, _HY, _HZ)):
        i0 = np.floor(q[k])
        fracs.append(q[k] - i0)
        i0 = i0.astype(np.int64).view(np.uint64)  # two's complement wrap for negative cells
        corners.append([i0 * mult, (i0 + _U64(1)) * mult])
    corners[0] = [c ^ _U64(salt) for c in corners[0]]
    return corners, fracs


def _value_noise(q: list[np.ndarray], salt: int) -> np.ndarray:
    """Three-channel value noise at lattice coordinates q: (N, 3) in [0, 65535], C1 smooth."""
    (hx, hy, hz), frac = _lattice(q, salt)
    w = [f * f * (3.0 - 2.0 * f) for f in frac]
    wx, wy, wz = ([1.0 - wk, wk] for wk in w)
    out = np.zeros((len(frac[0]), 3))
    for a in (0, 1):
        for b in (0, 1):
            hab = hx[a] ^ hy[b]
            wab = wx[a] * wy[b]
            for c in (0, 1):
                out += (wab * wz[c])[:, None] * _fields(_mix(hab ^ hz[c]))[:, :3]
    return out


def _rotation(axis: Sequence[float], angle: float) -> np.ndarray:
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


# Fixed lattice orientations and offsets: no lattice plane coincides with a face of the scene
# (so cell colours never flicker on z = 0), and octaves are not aligned with each other.
_OCTAVES = [  # (frequency per scene unit, amplitude, rotation, offset)
    (3.1, 1.00, _rotation([1, 2, 3], 0.7), np.array([0.31, 0.77, 0.13])),
    (7.3, 0.70, _rotation([3, -1, 2], 1.3), np.array([0.59, 0.21, 0.43])),
    (15.7, 0.55, _rotation([-2, 1, 1], 2.1), np.array([0.17, 0.63, 0.89])),
    (33.1, 0.40, _rotation([1, -3, 1], 0.4), np.array([0.71, 0.37, 0.53])),
]
_NOISE_NORM = 1.0 / (65535.0 * sum(o[1] for o in _OCTAVES))
_CELL_FREQ, _CELL_ROT, _CELL_OFF = 5.3, _rotation([1, 1, 4], 0.5), np.array([0.27, 0.61, 0.83])


_DOTS = [  # (frequency per scene unit, rotation, offset, salt): random dots, coarse to fine
    (4.1, _rotation([2, 1, 5], 0.9), np.array([0.13, 0.47, 0.71]), 11),
    (8.3, _rotation([-1, 4, 2], 1.7), np.array([0.83, 0.29, 0.07]), 12),
    (15.1, _rotation([3, 3, -1], 2.6), np.array([0.41, 0.93, 0.57]), 13),
    (26.3, _rotation([1, -2, -4], 0.3), np.array([0.67, 0.11, 0.39]), 14),
]


def _dots(q: list[np.ndarray], salt: int) -> tuple[np.ndarray, np.ndarray]:
    """Random balls, at most one per unit lattice cell of q and inside it: (inside (N,) bool,
    ball colour (N, 3) in [0, 1]). Surfaces cut them into discs, blobs SIFT detects well."""
    (hx, hy, hz), frac = _lattice(q, salt)
    h = _mix(hx[0] ^ hy[0] ^ hz[0])
    f = _fields(h) * (1.0 / 65535.0)
    g = _fields(_mix(h ^ _U64(0x5851F42D4C957F2D))) * (1.0 / 65535.0)
    r = 0.16 + 0.26 * g[:, 3]
    d2 = sum((frac[k] - (r + (1.0 - 2.0 * r) * f[:, k])) ** 2 for k in range(3))
    inside = (d2 < r * r) & (f[:, 3] < 0.9)
    bright = np.where(g[:, 0] < 0.5, 0.2, 1.0)[:, None]  # dark or bright, strong contrast
    colour = bright * (0.25 + 0.75 * np.stack([g[:, 1], g[:, 2], 1.0 - g[:, 1]], axis=1))
    return inside, colour


def _texture_xyz(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """texture_rgb in scene units (scale 1): components (N,) -> (N, 3) float64 in [0, 1]."""
    n = np.zeros((len(x), 3))
    for k, (freq, amp, rot, off) in enumerate(_OCTAVES):
        n += amp * _value_noise(_affine(x, y, z, rot * freq, off), salt=101 + k)
    n *= _NOISE_NORM
    # contrast stretch: blobs of saturated colour with fine detail
    colour = np.clip(0.5 + 3.2 * (n - 0.5), 0.0, 1.0)
    # brightness from the same noise (SIFT works on grey levels) and random-coloured cells
    lum = np.clip(0.5 + 4.0 * ((n[:, 0] + n[:, 1] + n[:, 2]) * (1.0 / 3.0) - 0.5), 0.0, 1.0)
    (cx, cy, cz), _ = _lattice(_affine(x, y, z, _CELL_ROT * _CELL_FREQ, _CELL_OFF), salt=7)
    cell = _fields(_mix(cx[0] ^ cy[0] ^ cz[0]))[:, :3] * (1.0 / 65535.0)
    out = (0.15 + 0.85 * lum)[:, None] * (0.55 * colour + 0.45 * cell)
    for freq, rot, off, salt in _DOTS:
        inside, dot = _dots(_affine(x, y, z, rot * freq, off), salt)
        out[inside] = dot[inside]
    return out


def texture_rgb(points: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """Colour of the scene's solid texture at world points.

    points: (N, 3) world points (world units, i.e. scene units times `scale`).
    Returns (N, 3) float64 linear rgb in [0, 1]. Deterministic, view independent; it is the
    exact colour the renderer gives a surface point.
    """
    p = np.asarray(points, np.float64).reshape(-1, 3)
    out = np.empty((len(p), 3))
    for s in range(0, len(p), _CHUNK):
        q = p[s : s + _CHUNK] / scale
        out[s : s + _CHUNK] = _texture_xyz(*(np.ascontiguousarray(q[:, k]) for k in range(3)))
    return out


_SKY_HORIZON = np.array([0.80, 0.84, 0.88])
_SKY_ZENITH = np.array([0.32, 0.52, 0.86])
_SKY_NADIR = np.array([0.52, 0.49, 0.45])


def sky_rgb(directions: np.ndarray) -> np.ndarray:
    """Background colour of rays that miss the scene.

    directions: (N, 3) ray directions (any length, world axes). Returns (N, 3) float64 in
    [0, 1], a smooth gradient in the direction's z component only (horizon -> zenith above,
    horizon -> nadir below).
    """
    d = np.asarray(directions, np.float64).reshape(-1, 3)
    return _sky(d[:, 0], d[:, 1], d[:, 2])


def _sky(dx: np.ndarray, dy: np.ndarray, dz: np.ndarray) -> np.ndarray:
    z = dz / np.sqrt(dx * dx + dy * dy + dz * dz)
    up = np.clip(z, 0.0, 1.0)[:, None]
    down = np.clip(-z, 0.0, 1.0)[:, None]
    return _SKY_HORIZON + up * (_SKY_ZENITH - _SKY_HORIZON) + down * (_SKY_NADIR - _SKY_HORIZON)


# ------------------------------------------------------------------------------------------
# scene: convex primitives with analytic ray intervals
# ------------------------------------------------------------------------------------------
# Every `interval(o, d)` takes the ray origin o and direction d as three components each
# (arrays (N,) or scalars; scene units) and returns (t_in, t_out), the ray parameters where
# the ray enters and leaves the solid (t_in > t_out: no intersection).
_TINY = 1e-300


def _safe(x: np.ndarray) -> np.ndarray:
    return np.where(np.abs(x) < _TINY, _TINY, x)


@dataclass(frozen=True)
class _Box:
    """Box centre (3,), half sizes (3,), turned by `yaw` radians about z."""

    center: tuple[float, float, float]
    half: tuple[float, float, float]
    yaw: float = 0.0

    def interval(self, o, d):
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        ox, oy, oz = o[0] - self.center[0], o[1] - self.center[1], o[2] - self.center[2]
        local_o = (c * ox + s * oy, c * oy - s * ox, oz)
        local_d = (c * d[0] + s * d[1], c * d[1] - s * d[0], d[2])
        t_in, t_out = -np.inf, np.inf
        for ol, dl, h in zip(local_o, local_d, self.half):
            inv = 1.0 / _safe(dl)
            t0, t1 = (-h - ol) * inv, (h - ol) * inv
            t_in = np.maximum(t_in, np.minimum(t0, t1))
            t_out = np.minimum(t_out, np.maximum(t0, t1))
        return t_in, t_out


@dataclass(frozen=True)
class _Sphere:
    center: tuple[float, float, float]
    radius: float

    def interval(self, o, d):
        oc = [o[k] - self.center[k] for k in range(3)]
        a = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
        b = oc[0] * d[0] + oc[1] * d[1] + oc[2] * d[2]
        c = oc[0] * oc[0] + oc[1] * oc[1] + oc[2] * oc[2] - self.radius**2
        disc = b * b - a * c
        ok = disc >= 0
        sq = np.sqrt(np.where(ok, disc, 0.0))
        return np.where(ok, (-b - sq) / a, np.inf), np.where(ok, (-b + sq) / a, -np.inf)


@dataclass(frozen=True)
class _Cylinder:
    """Upright cylinder with caps: axis through (x, y), z from z0 to z1."""

    center_xy: tuple[float, float]
    radius: float
    z0: float
    z1: float

    def interval(self, o, d):
        ox, oy = o[0] - self.center_xy[0], o[1] - self.center_xy[1]
        a = d[0] * d[0] + d[1] * d[1]
        b = ox * d[0] + oy * d[1]
        c = ox * ox + oy * oy - self.radius**2
        disc = b * b - a * c
        vertical = a <= 1e-24 * (a + d[2] * d[2])
        ok = (disc >= 0) & ~vertical
        sq = np.sqrt(np.where(ok, disc, 0.0))
        a_safe = np.where(ok, a, 1.0)
        inside = vertical & (c <= 0)  # vertical ray inside the infinite cylinder
        s0 = np.where(ok, (-b - sq) / a_safe, np.where(inside, -np.inf, np.inf))
        s1 = np.where(ok, (-b + sq) / a_safe, np.where(inside, np.inf, -np.inf))
        inv = 1.0 / _safe(d[2])
        tz0, tz1 = (self.z0 - o[2]) * inv, (self.z1 - o[2]) * inv
        return np.maximum(s0, np.minimum(tz0, tz1)), np.minimum(s1, np.maximum(tz0, tz1))


_SLAB = _Box((0.0, 0.0, -0.05), (1.2, 1.2, 0.05))
_SPHERE = _Sphere((0.55, 0.55, 0.2), 0.28)  # sunk into the slab, bottom at z = -0.08
_BOX = _Box((-0.55, 0.55, 0.3), (0.24, 0.24, 0.3))
_CYLINDER = _Cylinder((-0.55, -0.55), 0.24, 0.0, 0.75)
_TURNED_BOX = _Box((0.55, -0.55, 0.2), (0.3, 0.18, 0.2), yaw=math.radians(30.0))
_PRIMITIVES = (_SLAB, _SPHERE, _BOX, _CYLINDER, _TURNED_BOX)


def _first_hit(o, d) -> np.ndarray:
    """Ray parameter of the first surface point of the union (scene units): (N,), inf on miss.

    The union of convex solids is entered first where the earliest solid is entered, for
    rays starting outside all of them (every camera here).
    """
    t = np.full(len(d[0]), np.inf)
    for prim in _PRIMITIVES:
        t_in, t_out = prim.interval(o, d)
        t = np.where((t_in <= t_out) & (t_in > 0.0) & (t_in < t), t_in, t)
    return t


def cast_rays(origins: np.ndarray, directions: np.ndarray, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Cast rays into the scene.

    origins: (N, 3) or (3,) world points, directions: (N, 3) (any nonzero length), world units.
    Returns t (N,) float64 with the first hit at origin + t * direction (inf on a miss; t is
    in units of each direction's length, so it does not depend on `scale`) and rgb (N, 3)
    float64: texture_rgb at the hit, or sky_rgb(direction) on a miss.
    """
    d = np.asarray(directions, np.float64).reshape(-1, 3)
    o = np.asarray(origins, np.float64)
    single = o.ndim == 1
    o = o.reshape(-1, 3) / scale  # scene units
    t = np.empty(len(d))
    rgb = np.empty((len(d), 3))
    for s in range(0, len(d), _CHUNK):
        dc = [np.ascontiguousarray(d[s : s + _CHUNK, k]) for k in range(3)]
        oc = [o[0, k] if single else np.ascontiguousarray(o[s : s + _CHUNK, k]) for k in range(3)]
        tc = _first_hit(oc, dc)
        hit = np.flatnonzero(np.isfinite(tc))
        col = _sky(*dc)
        if len(hit):
            p = [(oc[k] if single else oc[k][hit]) + tc[hit] * dc[k][hit] for k in range(3)]
            col[hit] = _texture_xyz(*p)
        t[s : s + _CHUNK] = tc
        rgb[s : s + _CHUNK] = col
    return t, rgb


# ------------------------------------------------------------------------------------------
# cameras
# ------------------------------------------------------------------------------------------
def _look_at(centres: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(N, 4, 4) c2w, OpenCV axes, +z from each centre towards target, x horizontal, y down."""
    fwd = target - centres
    fwd /= np.linalg.norm(fwd, axis=1, keepdims=True)
    right = np.cross(fwd, np.array([0.0, 0.0, 1.0]))
    right /= np.linalg.norm(right, axis=1, keepdims=True)
    down = np.cross(fwd, right)
    c2w = np.tile(np.eye(4), (len(centres), 1, 1))
    c2w[:, :3, 0], c2w[:, :3, 1], c2w[:, :3, 2], c2w[:, :3, 3] = right, down, fwd, centres
    return c2w


def _orbit_azimuths(n_views: int, arc_deg: float) -> np.ndarray:
    """Azimuths in degrees: a full circle is split evenly (no repeated view), a partial arc
    runs from 0 to arc_deg inclusive."""
    if arc_deg >= 360.0 or n_views < 2:
        return np.arange(n_views) * (arc_deg / max(n_views, 1))
    return np.linspace(0.0, arc_deg, n_views)


def orbit_cameras(
    n_views: int,
    width: int,
    height: int,
    radius: float = 4.0,
    elevation_deg: float | Sequence[float] = 25.0,
    arc_deg: float = 360.0,
    scale: float = 1.0,
    focal_px: float | None = None,
    *,
    jitter_seed: int = 0,
) -> Cameras:
    """Cameras on a circle about the z axis (or on several), looking at LOOK_AT * scale.

    Camera k sits at azimuth a_k (degrees, from +x towards +y; `arc_deg` / n_views apart for a
    full circle, spread from 0 to `arc_deg` inclusive for a partial arc) and `elevation_deg`
    above the look-at point (negative: below it), at distance `radius * scale` from it. A
    sequence of R elevations gives R rings, one after the other in camera order, each with its
    share of the views (the first rings take one more where n_views is not a multiple of R) and
    its azimuths turned by r / R of its step, so the rings interleave. OpenCV axes: +z towards the
    look-at point, x horizontal, y pointing down in the image. Intrinsics in pixels:
    fx = fy = focal_px (default 1.2 * max(width, height), COLMAP's prior without EXIF),
    cx = width / 2, cy = height / 2.

    jitter_seed: 0 gives the exact orbit; another value perturbs every view deterministically
    (azimuth by up to a quarter step, elevation by up to 3 degrees, distance by up to 5 %),
    like a hand-held capture. The scene never depends on it.
    """
    rings = np.atleast_1d(np.asarray(elevation_deg, np.float64))
    sizes = [len(part) for part in np.array_split(np.arange(n_views), len(rings))]
    turn = [r / len(rings) * arc_deg / m if arc_deg >= 360.0 and m else 0.0 for r, m in enumerate(sizes)]
    az = np.concatenate([_orbit_azimuths(m, arc_deg) + t for m, t in zip(sizes, turn)])
    el = np.repeat(rings, sizes)
    dist = np.full(n_views, float(radius))
    if jitter_seed:
        rng = np.random.default_rng(jitter_seed)
        m = max(sizes)
        step = arc_deg / max(m, 1) if arc_deg >= 360 else arc_deg / max(m - 1, 1)
        az = az + rng.uniform(-0.25, 0.25, n_views) * step
        el = el + rng.uniform(-3.0, 3.0, n_views)
        dist = dist * rng.uniform(0.95, 1.05, n_views)
    a, e = np.radians(az), np.radians(el)
    target = LOOK_AT * scale
    offsets = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=1)
    centres = target + offsets * (dist * scale)[:, None]
    f = 1.2 * max(width, height) if focal_px is None else float(focal_px)
    return Cameras(_look_at(centres, target), f, f, width / 2.0, height / 2.0, width, height)


# ------------------------------------------------------------------------------------------
# renderer
# ------------------------------------------------------------------------------------------
@dataclass
class RenderedView:
    """One rendered camera, pixel grid (H, W).

    rgb: (H, W, 3) float32 in [0, 1], the photo (scene over the sky, supersampled average).
    depth: (H, W) float32 world units along the camera z axis: mean over the pixel's
        subsamples that hit the scene, inf where fewer than half of them do.
    alpha: (H, W) float32 in [0, 1], fraction of subsamples that hit the scene (coverage).
    fg: (H, W, 3) float32, mean colour of the subsamples that hit (0 where alpha is 0), so
        rgb = fg * alpha + mean sky colour * (1 - alpha).
    """

    rgb: np.ndarray
    depth: np.ndarray
    alpha: np.ndarray
    fg: np.ndarray


def _render_one(cameras: Cameras, i: int, scale: float, supersample: int) -> RenderedView:
    w, h, s = int(cameras.width[i]), int(cameras.height[i]), int(supersample)
    # subsample centres y + (k + 0.5) / s in pixel coordinates (pixel centres at +0.5)
    v, u = np.meshgrid((np.arange(h * s) + 0.5) / s, (np.arange(w * s) + 0.5) / s, indexing="ij")
    dirs_cam = np.stack(
        [(u.ravel() - cameras.cx[i]) / cameras.fx[i], (v.ravel() - cameras.cy[i]) / cameras.fy[i], np.ones(u.size)],
        axis=1,
    )
    # camera z component 1: the ray parameter is the depth along the camera axis
    rot = cameras.c2w[i, :3, :3]
    dirs = np.stack([dirs_cam[:, 0] * rot[k, 0] + dirs_cam[:, 1] * rot[k, 1] + rot[k, 2] for k in range(3)], axis=1)
    t, rgb = cast_rays(cameras.c2w[i, :3, 3], dirs, scale)
    hit = np.isfinite(t)

    def pix(x: np.ndarray) -> np.ndarray:  # (h*s*w*s, ...) -> (h, w, ...) mean over subsamples
        return x.reshape(h, s, w, s, *x.shape[1:]).mean(axis=(1, 3))

    alpha = pix(hit.astype(np.float64))
    fg_sum = pix(np.where(hit[:, None], rgb, 0.0))
    depth_sum = pix(np.where(hit, t * scale, 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        fg = np.where(alpha[..., None] > 0, fg_sum / alpha[..., None], 0.0)
        depth = np.where(alpha >= 0.5, depth_sum / alpha, np.inf)
    return RenderedView(
        rgb=pix(rgb).astype(np.float32),
        depth=depth.astype(np.float32),
        alpha=alpha.astype(np.float32),
        fg=fg.astype(np.float32),
    )


def render_views(cameras: Cameras, scale: float = 1.0, supersample: int = 2) -> Iterator[RenderedView]:
    """Render every camera lazily (one view in memory at a time); see RenderedView.

    supersample: s gives s x s subsamples per pixel, averaged (1: one ray per pixel centre).
    """
    for i in range(len(cameras)):
        yield _render_one(cameras, i, scale, supersample)


def render(cameras: Cameras, scale: float = 1.0, supersample: int = 2) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Render every camera: (rgbs, depths).

    rgbs: per camera (H, W, 3) float32 rgb in [0, 1].
    depths: per camera (H, W) float32, world units along the camera z axis, inf on background
        (pixels where fewer than half the subsamples hit the scene; RenderedView.depth).
    """
    views = list(render_views(cameras, scale, supersample))
    return [v.rgb for v in views], [v.depth for v in views]


# ------------------------------------------------------------------------------------------
# ground-truth mesh
# ------------------------------------------------------------------------------------------
_N_ROUND = 128  # segments around curved primitives (chord error < 1e-4 scene units)


def _subdivided_polygon(corners: np.ndarray, spacing: float) -> np.ndarray:
    """Closed polygon (K, 2) -> points along it, corners included, at most `spacing` apart."""
    pts = []
    for a, b in zip(corners, np.roll(corners, -1, axis=0)):
        n = max(1, int(math.ceil(np.linalg.norm(b - a) / spacing)))
        pts.append(a + (b - a) * (np.arange(n) / n)[:, None])
    return np.concatenate(pts)


def _circle(center_xy: Sequence[float], radius: float) -> np.ndarray:
    phi = 2 * np.pi * np.arange(_N_ROUND) / _N_ROUND
    return np.asarray(center_xy) + radius * np.stack([np.cos(phi), np.sin(phi)], axis=1)


def _box_ring(box: _Box, spacing: float) -> np.ndarray:
    hx, hy = box.half[0], box.half[1]
    local = _subdivided_polygon(np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]]), spacing)
    c, s = math.cos(box.yaw), math.sin(box.yaw)
    return local @ np.array([[c, s], [-s, c]]) + np.asarray(box.center[:2])


class _MeshBuilder:
    """Collects pieces sharing exact vertex coordinates; merges them exactly at the end."""

    def __init__(self) -> None:
        self.verts: list[np.ndarray] = []
        self.faces: list[np.ndarray] = []
        self.count = 0

    def add(self, v: np.ndarray, f: np.ndarray) -> None:
        self.verts.append(np.asarray(v, np.float64))
        self.faces.append(np.asarray(f, np.int64) + self.count)
        self.count += len(v)

    def wall(self, ring: np.ndarray, z0: float, z1: float) -> None:
        """Vertical wall on a counter-clockwise ring (K, 2), normals outward."""
        k = len(ring)
        v = np.concatenate([np.c_[ring, np.full(k, z0)], np.c_[ring, np.full(k, z1)]])
        i = np.arange(k)
        j = (i + 1) % k
        self.add(v, np.concatenate([np.stack([i, j, j + k], 1), np.stack([i, j + k, i + k], 1)]))

    def fan(self, centre: np.ndarray, ring: np.ndarray, z: float, up: bool) -> None:
        """Flat cap at height z: fan from centre (2,) to a counter-clockwise ring (K, 2)."""
        k = len(ring)
        v = np.concatenate([np.c_[ring, np.full(k, z)], [[centre[0], centre[1], z]]])
        i = np.arange(k)
        j = (i + 1) % k
        c = np.full(k, k)
        self.add(v, np.stack([c, i, j], 1) if up else np.stack([c, j, i], 1))

    def annulus(self, inner: np.ndarray, outer: np.ndarray, centre: np.ndarray, z: float) -> None:
        """Flat region at height z between two rings star-shaped about centre, facing +z."""
        ang_in = np.arctan2(*(inner - centre).T[::-1])
        ang_out = np.arctan2(*(outer - centre).T[::-1])
        inner, ang_in = inner[np.argsort(ang_in)], np.sort(ang_in)
        outer, ang_out = outer[np.argsort(ang_out)], np.sort(ang_out)
        ni, no = len(inner), len(outer)
        nxt_in = np.append(ang_in[1:], ang_in[0] + 2 * np.pi)
        nxt_out = np.append(ang_out[1:], ang_out[0] + 2 * np.pi)
        faces, i, j = [], 0, 0
        while i < ni or j < no:
            if j == no or (i < ni and nxt_in[i] <= nxt_out[j]):
                faces.append((i, ni + j % no, (i + 1) % ni))
                i += 1
            else:
                faces.append((i % ni, ni + j, ni + (j + 1) % no))
                j += 1
        faces = np.array(faces)
        v = np.concatenate([inner, outer])
        e1, e2 = v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]]
        area = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        if not (area > 0).all():  # all triangles counter-clockwise <=> a valid triangulation
            raise RuntimeError("annulus triangulation failed")
        self.add(np.c_[v, np.full(len(v), z)], faces)

    def build(self) -> tuple[np.ndarray, np.ndarray]:
        v = np.concatenate(self.verts)
        f = np.concatenate(self.faces)
        uniq, inv = np.unique(v, axis=0, return_inverse=True)
        return uniq, inv.reshape(-1)[f]


def _refine(v: np.ndarray, f: np.ndarray, max_edge: float) -> tuple[np.ndarray, np.ndarray]:
    """Split every edge longer than max_edge at its midpoint, keeping the mesh conforming.

    Midpoints lie on the existing facets, so the surface does not change.
    """
    while True:
        e = f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        keys, inv = np.unique(np.minimum(e[:, 0], e[:, 1]) * len(v) + np.maximum(e[:, 0], e[:, 1]), return_inverse=True)
        uniq = np.stack([keys // len(v), keys % len(v)], axis=1)
        long = np.sum((v[uniq[:, 0]] - v[uniq[:, 1]]) ** 2, axis=1) > max_edge**2
        if not long.any():
            return v, f
        mid = np.full(len(uniq), -1)
        mid[long] = len(v) + np.arange(long.sum())
        v = np.concatenate([v, 0.5 * (v[uniq[long, 0]] + v[uniq[long, 1]])])
        m = mid[inv.reshape(-1)].reshape(-1, 3)  # midpoint of edge (0,1), (1,2), (2,0)
        split = m >= 0
        nsplit = split.sum(axis=1)
        # roll each face so the pattern is canonical: 1 split on edge 0, 2 splits on edges 0, 1
        roll = np.where(nsplit == 1, np.argmax(split, axis=1), (np.argmin(split, axis=1) + 1) % 3)
        roll = np.where((nsplit == 1) | (nsplit == 2), roll, 0)
        idx = (np.arange(3)[None, :] + roll[:, None]) % 3
        fr = np.take_along_axis(f, idx, axis=1)
        mr = np.take_along_axis(m, idx, axis=1)
        a, b, c = fr.T
        m0, m1, m2 = mr.T
        out = [f[nsplit == 0]]
        s1 = nsplit == 1
        out += [np.stack([a, m0, c], 1)[s1], np.stack([m0, b, c], 1)[s1]]
        s2 = nsplit == 2
        out += [np.stack([m0, b, m1], 1)[s2], np.stack([a, m0, m1], 1)[s2], np.stack([a, m1, c], 1)[s2]]
        s3 = nsplit == 3
        out += [np.stack(t, 1)[s3] for t in ((a, m0, m2), (m0, b, m1), (m2, m1, c), (m0, m1, m2))]
        f = np.concatenate(out)


@lru_cache(maxsize=4)
def _unit_mesh(max_edge: float) -> tuple[np.ndarray, np.ndarray]:
    """Union surface of the scene in scene units: (V, 3) float64, (F, 3) int64, outward."""
    spacing = 0.03
    mb = _MeshBuilder()
    # footprints on the slab top (z = 0), shared exactly with the primitives' bottom rims
    ring_sphere = _circle(_SPHERE.center[:2], math.sqrt(_SPHERE.radius**2 - _SPHERE.center[2] ** 2))
    ring_box, ring_turned = _box_ring(_BOX, spacing), _box_ring(_TURNED_BOX, spacing)
    ring_cyl = _circle(_CYLINDER.center_xy, _CYLINDER.radius)
    # slab: outline and quadrant tiles on one grid of coordinates (identical floats)
    half = _SLAB.half[0]
    k = int(math.ceil(half / spacing))
    g = -half + 2 * half * np.arange(2 * k + 1) / (2 * k)

    def square(lo_x: int, lo_y: int, n: int) -> np.ndarray:  # ccw ring of grid indices
        xs = list(range(lo_x, lo_x + n)) + [lo_x + n] * n + list(range(lo_x + n, lo_x, -1)) + [lo_x] * n
        ys = [lo_y] * n + list(range(lo_y, lo_y + n)) + [lo_y + n] * n + list(range(lo_y + n, lo_y, -1))
        return np.stack([g[xs], g[ys]], axis=1)

    outline = square(0, 0, 2 * k)
    mb.wall(outline, -0.1, 0.0)
    mb.fan(np.zeros(2), outline, -0.1, up=False)
    tiles = {
        (1, 1): (ring_sphere, _SPHERE.center[:2]),
        (0, 1): (ring_box, _BOX.center[:2]),
        (0, 0): (ring_cyl, _CYLINDER.center_xy),
        (1, 0): (ring_turned, _TURNED_BOX.center[:2]),
    }
    for (qx, qy), (ring, centre) in tiles.items():
        mb.annulus(ring, square(qx * k, qy * k, k), np.asarray(centre), 0.0)
    # boxes and cylinder: walls from the footprint ring, flat tops
    for ring, prim, top in (
        (ring_box, _BOX, 2 * _BOX.half[2]),
        (ring_turned, _TURNED_BOX, 2 * _TURNED_BOX.half[2]),
        (ring_cyl, _CYLINDER, _CYLINDER.z1),
    ):
        centre = np.asarray(prim.center[:2] if isinstance(prim, _Box) else prim.center_xy)
        mb.wall(ring, 0.0, top)
        mb.fan(centre, ring, top, up=True)
    # sphere cap above z = 0: pole, latitude rings, last ring = footprint ring
    cx, cy, cz = _SPHERE.center
    r = _SPHERE.radius
    theta0 = math.acos(-cz / r)
    n_lat = int(math.ceil(theta0 / (2 * np.pi / _N_ROUND)))
    phi = 2 * np.pi * np.arange(_N_ROUND) / _N_ROUND
    th = theta0 * np.arange(1, n_lat) / n_lat
    rings = np.stack(
        [
            cx + r * np.sin(th)[:, None] * np.cos(phi),
            cy + r * np.sin(th)[:, None] * np.sin(phi),
            np.broadcast_to(cz + r * np.cos(th)[:, None], (n_lat - 1, _N_ROUND)),
        ],
        axis=-1,
    )
    rings = np.concatenate([rings, np.c_[ring_sphere, np.zeros(_N_ROUND)][None]]).reshape(-1, 3)
    v = np.concatenate([[[cx, cy, cz + r]], rings])
    j = np.arange(_N_ROUND)
    jn = (j + 1) % _N_ROUND
    faces = [np.stack([np.zeros(_N_ROUND, np.int64), 1 + j, 1 + jn], 1)]
    for row in range(n_lat - 1):
        up_, lo_ = 1 + row * _N_ROUND, 1 + (row + 1) * _N_ROUND
        faces += [np.stack([up_ + j, lo_ + j, lo_ + jn], 1), np.stack([up_ + j, lo_ + jn, up_ + jn], 1)]
    mb.add(v, np.concatenate(faces))
    v, f = _refine(*mb.build(), max_edge)
    v.flags.writeable = False
    f.flags.writeable = False
    return v, f


def true_mesh(scale: float = 1.0, max_edge: float = 0.05) -> trimesh.Trimesh:
    """The exact union surface of the scene as one closed, outward-facing triangle mesh.

    Flat faces are exact; curved ones have 128 segments around (chord error below 1e-4 scene
    units). Edges are split down to `max_edge` (scene units) so the vertex colours, RGBA uint8
    from texture_rgb at the vertices, sample the texture densely (its finer detail is lost:
    call texture_rgb on surface points for exact colour). Vertices in world units (times
    `scale`).
    """
    v, f = _unit_mesh(float(max_edge))
    rgb = to_uint8(texture_rgb(v))
    colours = np.c_[rgb, np.full(len(v), 255, np.uint8)]
    return trimesh.Trimesh(v * scale, f.copy(), vertex_colors=colours, process=False)


# ------------------------------------------------------------------------------------------
# layouts
# ------------------------------------------------------------------------------------------
LayoutWriter = Callable[..., list[str]]
"""A layout writer(out_dir, cameras, names, views, *, scale, **options) writes the rendered views
(consumed once, in camera order) and its own metadata under out_dir, and returns each view's image
file relative to out_dir. scale: the capture's `scale` (lengths in scene units times it); options:
layout-specific keywords from `make_capture` (a writer ignores those it does not use)."""

LAYOUTS: dict[str, LayoutWriter] = {}


def register_layout(name: str) -> Callable[[LayoutWriter], LayoutWriter]:
    """Decorator adding a writer to LAYOUTS under `name`."""

    def deco(writer: LayoutWriter) -> LayoutWriter:
        LAYOUTS[name] = writer
        return writer

    return deco


@register_layout("photos")
def _write_photos(
    out_dir: Path, cameras: Cameras, names: list[str], views: Iterable[RenderedView], **_: object
) -> list[str]:
    """images/<name>.jpg, JPEG quality 95, like a user's photo folder."""
    (out_dir / "images").mkdir(parents=True, exist_ok=True)
    files = []
    for name, view in zip(names, views):
        rel = f"images/{name}.jpg"
        Image.fromarray(to_uint8(view.rgb)).save(out_dir / rel, quality=95)
        files.append(rel)
    return files


def blender_split(n_views: int) -> dict[str, list[int]]:
    """NeRF-synthetic split of orbit views: every 8th (0, 8, ...) to val, every 4th from
    2 (2, 6, ...) to test, the rest to train."""
    idx = np.arange(n_views)
    val = idx % 8 == 0
    test = (idx % 4 == 2) & ~val
    return {"train": idx[~val & ~test].tolist(), "val": idx[val].tolist(), "test": idx[test].tolist()}


@register_layout("blender")
def _write_blender(
    out_dir: Path, cameras: Cameras, names: list[str], views: Iterable[RenderedView], **_: object
) -> list[str]:
    """NeRF-synthetic layout: transforms_{train,val,test}.json and {split}/r_<k>.png (RGBA,
    alpha = coverage, transparent background), c2w in OpenGL axes."""
    split_of = {}
    for split, members in blender_split(len(cameras)).items():
        (out_dir / split).mkdir(parents=True, exist_ok=True)
        for k, i in enumerate(members):
            split_of[i] = (split, f"{split}/r_{k}")
    files = []
    for i, view in enumerate(views):
        rel = split_of[i][1] + ".png"
        save_rgba(out_dir / rel, view.fg, view.alpha)
        files.append(rel)
    for split in ("train", "val", "test"):
        frames = [
            {
                "file_path": "./" + split_of[i][1],
                "transform_matrix": (cameras.c2w[i] @ OPENGL_TO_OPENCV).tolist(),
                "name": names[i],
            }
            for i in sorted(split_of)
            if split_of[i][0] == split
        ]
        write_transforms(out_dir / f"transforms_{split}.json", cameras, frames)
    return files


NSVF_PREFIX = {"train": "0_", "val": "1_", "test": "2_"}
"""NSVF / Tanks and Temples split prefixes of the rgb/ and pose/ file names."""


def write_nsvf(
    out_dir: Path,
    cameras: Cameras,
    stems: Sequence[str],
    images: Iterable[np.ndarray] | None = None,
    aabb: np.ndarray | None = None,
    trajectory: np.ndarray | None = None,
    voxel_size: float | None = None,
) -> list[str]:
    """Write a posed capture in the NSVF layout, as TensoRF's nsvf.py / tankstemple.py and NSVF read it.

    intrinsics.txt   K as a 4x4 matrix (fx 0 cx 0 / 0 fy cy 0 / 0 0 1 0 / 0 0 0 1), pixels of the
                     images as stored; every camera must share it (the layout has one K).
    pose/<stem>.txt  each camera's 4x4 camera-to-world, OpenCV axes (the layout's own convention:
                     TensoRF and NSVF use it unchanged).
    rgb/<stem>.png   images[i] (uint8, or float in [0, 1]; RGB or RGBA) when `images` is given.
    bbox.txt         "xmin ymin zmin xmax ymax zmax voxel_size" when `aabb` (2, 3) is given
                     (voxel size default: the box's longest side / 64).
    test_traj.txt    trajectory (M, 4, 4) camera-to-world, OpenCV axes, 4 rows of 4 numbers per
                     pose, when given (the intrinsics of intrinsics.txt apply).

    stems: file stems, one per camera; prefix them 0_ / 1_ / 2_ (NSVF_PREFIX) for the train / val
    / test split. TensoRF pairs rgb/ and pose/ by sorted name, so every image gets a pose file of
    the same stem. Returns each image file relative to out_dir (rgb/<stem>.png).

    Readers differ in two places: TensoRF's tankstemple.py scales K by its image size / 1920x1080
    (the Tanks and Temples photo size), so for TensoRF itself write 1920x1080 images (K is then
    the same for every reader); and TensoRF renders its own circle, not test_traj.txt, which
    NSVF's renderer and this project's loader read (reshape(-1, 4, 4)).
    """
    out_dir = Path(out_dir)
    k = np.array([cameras.fx, cameras.fy, cameras.cx, cameras.cy])
    if len(cameras) == 0 or not np.allclose(k, k[:, :1], rtol=0, atol=1e-9):
        raise ValueError("the NSVF layout has one intrinsic matrix: every camera must share fx, fy, cx, cy")
    if len(stems) != len(cameras) or len(set(stems)) != len(stems):
        raise ValueError(f"need {len(cameras)} unique stems, got {len(stems)} ({len(set(stems))} unique)")
    (out_dir / "pose").mkdir(parents=True, exist_ok=True)
    mat = np.eye(4)
    mat[0, 0], mat[1, 1], mat[0, 2], mat[1, 2] = cameras.fx[0], cameras.fy[0], cameras.cx[0], cameras.cy[0]
    np.savetxt(out_dir / "intrinsics.txt", mat, fmt="%.10g")
    for stem, c2w in zip(stems, cameras.c2w):
        np.savetxt(out_dir / "pose" / f"{stem}.txt", c2w, fmt="%.17g")
    files = [f"rgb/{stem}.png" for stem in stems]
    if images is not None:
        (out_dir / "rgb").mkdir(parents=True, exist_ok=True)
        n = 0
        for rel, img in zip(files, images):
            arr = np.asarray(img)
            Image.fromarray(arr if arr.dtype == np.uint8 else to_uint8(arr)).save(out_dir / rel)
            n += 1
        if n != len(files):
            raise ValueError(f"{n} images for {len(files)} cameras")
    if aabb is not None:
        box = np.asarray(aabb, np.float64).reshape(2, 3)
        voxel = float(np.max(box[1] - box[0]) / 64) if voxel_size is None else float(voxel_size)
        (out_dir / "bbox.txt").write_text(" ".join(f"{v:.10g}" for v in [*box.ravel(), voxel]) + "\n")
    if trajectory is not None:
        traj = np.asarray(trajectory, np.float64).reshape(-1, 4, 4)
        np.savetxt(out_dir / "test_traj.txt", traj.reshape(-1, 4), fmt="%.17g")
    return files


def nsvf_trajectory(n_poses: int, scale: float = 1.0) -> np.ndarray:
    """(n_poses, 4, 4) OpenCV camera-to-world: the render path the NSVF layout ships (test_traj.txt).

    A loop about the z axis looking at LOOK_AT * scale, unlike the capture orbit: closer (3.3
    instead of 4 scene units), starting 20 degrees further round, its elevation swinging between 15
    and 45 degrees twice per turn, like the smooth hand-made paths of Tanks and Temples.
    """
    from rtrf.camera_paths import look_at

    target = LOOK_AT * scale
    out = np.empty((n_poses, 4, 4))
    for k in range(n_poses):
        a = math.radians(20.0) + 2 * math.pi * k / n_poses
        e = math.radians(30.0 + 15.0 * math.sin(2 * a))
        eye = target + 3.3 * scale * np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
        out[k] = look_at(eye, target, (0.0, 0.0, 1.0))
    return out


NSVF_BOX_PADDING = 0.05
"""bbox.txt of the nsvf layout: SCENE_BOUNDS padded by this (scene units) on every side, times scale."""


@register_layout("nsvf")
def _write_nsvf(
    out_dir: Path,
    cameras: Cameras,
    names: list[str],
    views: Iterable[RenderedView],
    *,
    scale: float = 1.0,
    trajectory_poses: int = 60,
    **_: object,
) -> list[str]:
    """NSVF / Tanks and Temples layout (see `write_nsvf`): rgb/<p><k>.png, RGB masked to white (the
    sky replaced by white, edges by coverage, like the masked Tanks and Temples photos), with the
    split prefix p of `blender_split` (0_ train, 1_ val, 2_ test) and k the view number;
    pose/<p><k>.txt; intrinsics.txt; bbox.txt (SCENE_BOUNDS padded by NSVF_BOX_PADDING, times
    scale); test_traj.txt with `trajectory_poses` poses of `nsvf_trajectory` (0: no file)."""
    split_of = {i: s for s, members in blender_split(len(cameras)).items() for i in members}
    stems = [f"{NSVF_PREFIX[split_of[i]]}{i:04d}" for i in range(len(cameras))]
    masked = (v.fg * v.alpha[..., None] + (1.0 - v.alpha[..., None]) for v in views)
    box = (SCENE_BOUNDS + np.array([[-1.0], [1.0]]) * NSVF_BOX_PADDING) * scale
    traj = nsvf_trajectory(trajectory_poses, scale) if trajectory_poses > 0 else None
    return write_nsvf(out_dir, cameras, stems, masked, aabb=box, trajectory=traj)


# ------------------------------------------------------------------------------------------
# capture
# ------------------------------------------------------------------------------------------
def _rings_text(elevation_deg: float | Sequence[float]) -> str:
    """'an orbit 25 degrees above the scene', or 'orbits 25 and -20 degrees above the scene'."""
    rings = [f"{e:g}" for e in np.atleast_1d(elevation_deg)]
    if len(rings) == 1:
        return f"an orbit {rings[0]} degrees above the scene"
    return f"orbits {', '.join(rings[:-1])} and {rings[-1]} degrees above the scene (negative: below)"


def make_capture(
    out_dir: Path,
    n_views: int = 30,
    width: int = 400,
    height: int = 300,
    scale: float = 1.0,
    elevation_deg: float | Sequence[float] = 25.0,
    arc_deg: float = 360.0,
    seed: int = 0,
    layout: str = "photos",
    trajectory_poses: int = 60,
    radius: float = 4.0,
) -> Path:
    """Render an orbit capture of the scene into out_dir with its ground truth.

    Writes the layout's images and metadata (LAYOUTS[layout]; "photos": images/view_000.jpg
    ...; "blender": NeRF-synthetic transforms_*.json and RGBA PNGs; "nsvf": the NSVF / Tanks and
    Temples layout with `trajectory_poses` poses in test_traj.txt), then
    ground_truth/cameras.json (rtrf.cameras format, names view_000 ..., each frame's "file"
    the image written, extra keys scale, up, scene, layout, seed), ground_truth/mesh.ply
    (true_mesh, binary PLY, vertex colours) and README.txt. Lengths in scene units times
    `scale`. seed 0: the exact orbit; another seed jitters the camera poses
    (orbit_cameras(jitter_seed=seed)); the scene and its texture never change. Deterministic.
    radius: the cameras' distance from the look-at point, scene units (below SCENE_RADIUS, low
    enough, they stand inside the scene, as a phone does in a room). Returns out_dir.
    """
    if layout not in LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}; known: {sorted(LAYOUTS)}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cameras = orbit_cameras(
        n_views,
        width,
        height,
        radius=radius,
        elevation_deg=elevation_deg,
        arc_deg=arc_deg,
        scale=scale,
        jitter_seed=seed,
    )
    names = [f"view_{i:03d}" for i in range(n_views)]
    files = LAYOUTS[layout](
        out_dir, cameras, names, render_views(cameras, scale), scale=scale, trajectory_poses=trajectory_poses
    )
    gt = write_ground_truth_cameras(
        out_dir,
        names,
        cameras,
        files,
        SCENE_NAME,
        (LOOK_AT * scale).tolist(),
        seed,
        scale=scale,
        layout=layout,
        scene_radius=SCENE_RADIUS * scale,
    )
    true_mesh(scale).export(gt / "mesh.ply")
    (out_dir / "README.txt").write_text(
        f"Procedural test capture '{SCENE_NAME}' rendered by examples/procedural.py (layout '{layout}'): "
        f"{n_views} views of {width}x{height} pixels on {_rings_text(elevation_deg)}, "
        f"over {arc_deg:g} degrees of azimuth, of a textured ground slab with a sphere, two boxes and a "
        f"cylinder standing on it (z up, inside a radius of {SCENE_RADIUS * scale:g} world units, scale "
        f"{scale:g}, seed {seed}). Colours are a view-independent solid texture, the background a sky "
        f"gradient{' (masked to white in this layout)' if layout == 'nsvf' else ''}; pixels are 2x2 "
        f"supersampled. ground_truth/cameras.json holds the exact cameras "
        f"(camera-to-world 4x4 with OpenCV axes, pinhole intrinsics in pixels, focal length 1.2 times the "
        f"larger image side, as COLMAP assumes without EXIF) and ground_truth/mesh.ply the exact scene "
        f"surface with vertex colours, both in the same world units.\n"
    )
    return out_dir


def main(argv: list[str] | None = None) -> None:
    ap = capture_parser("python -m examples.procedural", __doc__, 400, 300, "0: exact orbit; other: jittered poses")
    ap.add_argument("--views", type=int, default=30)
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument(
        "--elevation",
        type=float,
        nargs="+",
        default=[25.0],
        help="degrees above the look-at point, one per ring of views (negative: below)",
    )
    ap.add_argument("--arc", type=float, default=360.0, help="degrees of azimuth covered")
    ap.add_argument(
        "--radius",
        type=float,
        default=4.0,
        help="camera distance from the look-at point (below 1.71: inside the scene)",
    )
    ap.add_argument("--layout", default="photos", choices=sorted(LAYOUTS))
    ap.add_argument("--trajectory-poses", type=int, default=60, help="nsvf layout: poses in test_traj.txt (0: none)")
    a = ap.parse_args(argv)
    out = make_capture(
        a.out, a.views, a.width, a.height, a.scale, a.elevation, a.arc, a.seed, a.layout, a.trajectory_poses, a.radius
    )
    print(out)


if __name__ == "__main__":
    main()
