"""Fresh NeRF-synthetic scenes for the benchmark panel, rendered as Blender's lego is.

Two objects nobody tunes on, inside [-1, 1]^3 (Blender coordinates, z up, centred on the origin),
opaque, their colours view-independent (a procedural albedo times a diffuse term, fixed light):

- "rings": thin structures with large empty space. A horizontal torus (major radius 0.72) with
  three upright tori (major radius 0.38) linked through it at 120 degrees, all of tube radius
  0.025; one upright rod along the z axis and two slanting ones, rod radius 0.018. No two parts
  touch. Each part's hue turns smoothly along it, with soft brightness bands.
- "bowl": a solid with a concavity. A spherical shell (radius 0.85, 0.08 thick) cut above its
  equator, standing on a disc foot, with two textured balls resting inside; glaze-like bands on
  the bowl, the solid texture of examples/procedural.py on the foot and the balls.

Rendering: sphere tracing of the union of exact signed distances (no step crosses a surface, so
no tube a pixel wide is stepped over), 2x2 supersampled; alpha = the fraction of subsample rays
that hit, colour = the mean over those.

Cameras as Blender's: CAMERA_RADIUS from the origin looking at it, at random on the upper
hemisphere (uniform in area over ELEVATION_DEG; one seeded draw per split), lego's field of view.
Layout: transforms_{train,val,test}.json and {split}/r_<k>.png (RGBA over a transparent
background) as examples/procedural.py writes it; ground_truth/cameras.json and scene.json.

    python -m examples.fresh_scenes OUT --scene rings [--width 400 --height 400 --seed 0]
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from examples.capture_io import capture_parser, save_rgba, write_ground_truth_cameras, write_transforms
from examples.dynamic import _pixels, _subsample_rays
from examples.procedural import _affine, _look_at, _rotation, _value_noise, texture_rgb
from rtrf.cameras import OPENGL_TO_OPENCV, Cameras

CAMERA_ANGLE_X = 0.6911112070083618
"""Horizontal field of view, radians (the NeRF-synthetic lego's)."""
CAMERA_RADIUS = 4.0
"""Distance of every camera from the origin, the point it looks at (lego's is 4.03)."""
ELEVATION_DEG = (5.0, 85.0)
"""Band of camera elevations, degrees above the x-y plane (short of the pole, where the
horizontal camera axis of a look-at with +z up is undefined)."""
SPLIT_VIEWS = {"train": 100, "val": 5, "test": 25}
"""Default views per split (lego's 100 training views; 25 test views where lego has 200)."""
LIGHT = np.array([0.4, -0.3, 0.866]) / np.linalg.norm([0.4, -0.3, 0.866])
"""Unit direction towards the fixed light of the diffuse term."""
AMBIENT = 0.55
"""Shade = AMBIENT + (1 - AMBIENT) * max(normal . LIGHT, 0): no surface is darker than this."""

_EPS = 1e-4  # hit when the distance to the surface falls below this (scene units, ~1/70 pixel at 400 px)
_MAX_STEPS = 1024  # sphere-tracing steps; rays still marching after this count as misses (grazing rays
# in the gaps of a few thousandths between the bowl and its balls need several hundred steps)
_GRAD_H = 1e-4  # central-difference step of the surface normal, scene units
SUPERSAMPLE = 2  # SUPERSAMPLE x SUPERSAMPLE rays per pixel
_CHUNK = 1 << 16  # rays per vectorised batch

Paint = Callable[["Shape", np.ndarray, np.ndarray, np.ndarray], np.ndarray]


# shapes: exact signed distances (components (N,) in, (N,) out; scene units) --------------
def _frame(axis: tuple[float, float, float]) -> np.ndarray:
    """(3, 3) rows e1, e2, a: an orthonormal frame whose third vector is the unit `axis`."""
    a = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    e1 = np.cross([1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0], a)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(a, e1), a])


@dataclass(frozen=True)
class Torus:
    """Points within `tube` of the circle of radius `major` about `centre` in the plane normal to
    `axis`. along: the angle round the circle from the frame's e1, in turns [0, 1)."""

    centre: tuple[float, float, float]
    axis: tuple[float, float, float]
    major: float
    tube: float

    def local(self, x, y, z) -> list[np.ndarray]:
        return _affine(x - self.centre[0], y - self.centre[1], z - self.centre[2], _frame(self.axis), np.zeros(3))

    def sdf(self, x, y, z) -> np.ndarray:
        u, v, w = self.local(x, y, z)
        return np.hypot(np.hypot(u, v) - self.major, w) - self.tube

    def along(self, x, y, z) -> np.ndarray:
        u, v, _ = self.local(x, y, z)
        return (np.arctan2(v, u) / (2 * np.pi)) % 1.0

    def bound(self) -> float:
        return float(np.linalg.norm(self.centre)) + self.major + self.tube


@dataclass(frozen=True)
class Rod:
    """Points within `radius` of the segment a-b (a capsule). along: position on it, 0 at a, 1 at b."""

    a: tuple[float, float, float]
    b: tuple[float, float, float]
    radius: float

    def along(self, x, y, z) -> np.ndarray:
        ba = np.subtract(self.b, self.a)
        return np.clip(sum((c - self.a[k]) * ba[k] for k, c in enumerate((x, y, z))) / float(ba @ ba), 0.0, 1.0)

    def sdf(self, x, y, z) -> np.ndarray:
        s, ba = self.along(x, y, z), np.subtract(self.b, self.a)
        dx, dy, dz = (c - self.a[k] - s * ba[k] for k, c in enumerate((x, y, z)))
        return np.sqrt(dx * dx + dy * dy + dz * dz) - self.radius

    def bound(self) -> float:
        return max(float(np.linalg.norm(self.a)), float(np.linalg.norm(self.b))) + self.radius


@dataclass(frozen=True)
class Ball:
    centre: tuple[float, float, float]
    radius: float

    def sdf(self, x, y, z) -> np.ndarray:
        return np.sqrt((x - self.centre[0]) ** 2 + (y - self.centre[1]) ** 2 + (z - self.centre[2]) ** 2) - self.radius

    def bound(self) -> float:
        return float(np.linalg.norm(self.centre)) + self.radius


@dataclass(frozen=True)
class Disc:
    """Upright solid cylinder of `radius` about the z axis, z0 <= z <= z1."""

    radius: float
    z0: float
    z1: float

    def sdf(self, x, y, z) -> np.ndarray:
        dr, dz = np.hypot(x, y) - self.radius, np.abs(z - 0.5 * (self.z0 + self.z1)) - 0.5 * (self.z1 - self.z0)
        return np.minimum(np.maximum(dr, dz), 0.0) + np.hypot(np.maximum(dr, 0.0), np.maximum(dz, 0.0))

    def bound(self) -> float:
        return math.hypot(self.radius, max(abs(self.z0), abs(self.z1)))


@dataclass(frozen=True)
class Shell:
    """A bowl: the part of the sphere of `radius` about (0, 0, centre_z) below the plane `rim`
    above its centre, thickened by `half_thick` to each side (Quilez's cut hollow sphere)."""

    centre_z: float
    radius: float
    rim: float
    half_thick: float

    def sdf(self, x, y, z) -> np.ndarray:
        q, h, w = np.hypot(x, y), z - self.centre_z, math.sqrt(self.radius**2 - self.rim**2)
        to_rim = np.hypot(q - w, h - self.rim)
        return np.where(self.rim * q < w * h, to_rim, np.abs(np.hypot(q, h) - self.radius)) - self.half_thick

    def bound(self) -> float:
        return abs(self.centre_z) + self.radius + self.half_thick


Shape = Torus | Rod | Ball | Disc | Shell


# paints: albedo (N, 3) in [0, 1] at surface points ---------------------------------------
def banded(phase: float, cycles: float, bands: int) -> Paint:
    """Hue turning `cycles` times along the part (from `phase`, in turns) under `bands` soft
    brightness bands: 0.5 + 0.4 cos(2 pi (cycles s + phase - c / 3)) for channel c at s = along."""

    def paint(shape, x, y, z):
        s = shape.along(x, y, z)
        hue = 0.5 + 0.4 * np.cos(2 * np.pi * (cycles * s[:, None] + phase - np.arange(3) / 3.0))
        return hue * (0.72 + 0.28 * np.cos(2 * np.pi * bands * s))[:, None]

    return paint


_GLAZE_NOISE = (9.0 * _rotation([1, 2, 2], 0.8), np.array([0.37, 0.11, 0.73]))  # lattice of the mottling


def glaze(shape, x, y, z) -> np.ndarray:
    """Bowl glaze: deep blue at the bottom to cream at the rim (by height), 12 soft petals round
    the axis and a mottling of value noise (about 9 cells per scene unit)."""
    height = np.clip((z - shape.centre_z + shape.radius) / (shape.radius + shape.rim), 0.0, 1.0)[:, None]
    colour = (1 - height) * np.array([0.12, 0.22, 0.55]) + height * np.array([0.93, 0.86, 0.7])
    petals = 0.5 + 0.5 * np.cos(12 * np.arctan2(y, x))[:, None] * np.sin(np.pi * height)
    mottle = _value_noise(_affine(x, y, z, *_GLAZE_NOISE), salt=41)[:, :1] / 65535.0
    return np.clip((0.45 + 0.55 * petals) * colour * (0.7 + 0.6 * mottle), 0.0, 1.0)


def solid(shape, x, y, z) -> np.ndarray:
    """The solid texture of examples/procedural.py."""
    return texture_rgb(np.stack([x, y, z], axis=1))


@dataclass(frozen=True)
class Part:
    name: str
    shape: Shape
    paint: Paint = field(compare=False)


def _upright_ring(azimuth_deg: float, lift: float) -> Torus:
    """Upright torus centred 0.5 out along `azimuth_deg`, its plane holding the z axis: it passes
    through the horizontal ring's hole (at 0.12 from the axis) and round its tube (at 0.88)."""
    a = math.radians(azimuth_deg)
    radial = (math.cos(a), math.sin(a), 0.0)
    return Torus((0.5 * radial[0], 0.5 * radial[1], lift), (-radial[1], radial[0], 0.0), 0.38, 0.025)


RINGS = (
    Part("ring", Torus((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 0.72, 0.025), banded(0.0, 2, 9)),
    Part("ring_090", _upright_ring(90.0, 0.0), banded(0.3, 1, 6)),
    Part("ring_210", _upright_ring(210.0, 0.02), banded(0.55, 1, 6)),
    Part("ring_330", _upright_ring(330.0, 0.04), banded(0.8, 1, 6)),
    Part("axis_rod", Rod((0.0, 0.0, -0.82), (0.0, 0.0, 0.82), 0.018), banded(0.15, 1, 4)),
    Part("rod_a", Rod((-0.8, 0.5, -0.4), (0.75, 0.3, 0.6), 0.018), banded(0.45, 1, 4)),
    Part("rod_b", Rod((0.48, -0.8, -0.6), (-0.1, 0.62, 0.7), 0.018), banded(0.7, 1, 4)),
)
"""The rings scene; every part within 1.12 of the origin."""

_BOWL = Shell(0.1, 0.85, 0.2, 0.04)


def _resting(direction: tuple[float, float, float], radius: float) -> Ball:
    """A ball 0.005 clear of the bowl's inner surface, along `direction` from the bowl's centre."""
    reach = _BOWL.radius - _BOWL.half_thick - radius - 0.005
    return Ball(tuple(float(c) for c in np.array([0.0, 0.0, _BOWL.centre_z]) + reach * _frame(direction)[2]), radius)


BOWL = (
    Part("bowl", _BOWL, glaze),
    Part("foot", Disc(0.32, -0.9, -0.74), solid),
    Part("ball_big", _resting((0.35, 0.1, -0.93), 0.28), solid),
    Part("ball_small", _resting((-0.5, -0.35, -0.79), 0.2), solid),
)
"""The bowl scene; every part within 0.99 of the origin."""

SCENES = {"rings": RINGS, "bowl": BOWL}


# sphere tracing and shading ---------------------------------------------------------------
MISS = -1  # part index of a ray that hits nothing


def scene_radius(parts: tuple[Part, ...]) -> float:
    """Radius of a sphere about the origin that holds every part, scene units."""
    return max(p.shape.bound() for p in parts)


def trace(parts: tuple[Part, ...], origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First surface along each ray from `origin` (3,) along `dirs` (N, 3) (any length).

    Returns t (N,), the distance along the unit direction to a point less than _EPS outside the
    surface (inf on a miss), and part (N,), the index into `parts` of the surface hit (MISS on a
    miss). Rays march from the sphere `scene_radius` by the distance to the nearest part."""
    d = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    b = d @ origin
    disc = b * b - (origin @ origin - scene_radius(parts) ** 2)
    root = np.sqrt(np.maximum(disc, 0.0))
    t, part = np.maximum(-b - root, 0.0), np.full(len(d), MISS)
    idx = np.flatnonzero(disc > 0)
    tl, t_out, dl = t[idx], (-b + root)[idx], d[idx]
    for _ in range(_MAX_STEPS):
        if not idx.size:
            break
        dist = np.stack([p.shape.sdf(*(origin[k] + tl * dl[:, k] for k in range(3))) for p in parts])
        near = dist.min(axis=0)
        hit = near < _EPS
        part[idx[hit]] = dist[:, hit].argmin(axis=0)
        t[idx[hit]] = tl[hit]
        go = ~hit & (tl + near < t_out)
        idx, tl, t_out, dl = idx[go], (tl + near)[go], t_out[go], dl[go]
    t[part == MISS] = np.inf
    return t, part


def _shade(parts: tuple[Part, ...], points: np.ndarray, part: np.ndarray) -> np.ndarray:
    """(N, 3) colour at surface `points` (N, 3) of parts `part` (N,): the part's albedo times
    AMBIENT + (1 - AMBIENT) max(n . LIGHT, 0), n the unit gradient of the part's distance
    (central differences)."""
    rgb = np.zeros((len(points), 3))
    for k, p in enumerate(parts):
        m = part == k
        if not m.any():
            continue
        xyz, step = np.ascontiguousarray(points[m].T), _GRAD_H * np.eye(3)[:, :, None]
        grad = np.stack([p.shape.sdf(*(xyz + step[a])) - p.shape.sdf(*(xyz - step[a])) for a in range(3)], axis=1)
        x, y, z = xyz
        lambert = np.maximum(grad @ LIGHT / np.maximum(np.linalg.norm(grad, axis=1), 1e-300), 0.0)
        rgb[m] = p.paint(p.shape, x, y, z) * (AMBIENT + (1.0 - AMBIENT) * lambert)[:, None]
    return rgb


def render_view(parts: tuple[Part, ...], cameras: Cameras, i: int) -> tuple[np.ndarray, np.ndarray]:
    """Camera i of `cameras`, SUPERSAMPLE^2 rays per pixel: (fg (H, W, 3), the mean colour of
    the subsamples that hit, 0 where none does; alpha (H, W), the fraction that hit), float32."""
    h, w, s = int(cameras.height[i]), int(cameras.width[i]), SUPERSAMPLE
    origin, dirs = _subsample_rays(cameras, i, s)
    rgb, hit = np.zeros((len(dirs), 3)), np.zeros(len(dirs), bool)
    for c in range(0, len(dirs), _CHUNK):
        t, part = trace(parts, origin, dirs[c : c + _CHUNK])
        ok = part != MISS
        d = dirs[c : c + _CHUNK][ok]
        points = origin + t[ok, None] * d / np.linalg.norm(d, axis=1, keepdims=True)
        rgb[c : c + _CHUNK][ok] = _shade(parts, points, part[ok])
        hit[c : c + _CHUNK] = ok
    alpha = _pixels(hit.astype(np.float64), h, w, s)
    with np.errstate(invalid="ignore", divide="ignore"):
        fg = np.where(alpha[..., None] > 0, _pixels(rgb, h, w, s) / alpha[..., None], 0.0)
    return fg.astype(np.float32), alpha.astype(np.float32)


# cameras and the dataset ------------------------------------------------------------------
def split_cameras(views: dict[str, int], width: int, height: int, seed: int = 0) -> tuple[Cameras, list[str]]:
    """Cameras of every split in file order (`views`: split -> count) and each one's split.

    Split j draws its cameras from numpy's generator seeded (seed, j): azimuth uniform in
    [0, 2 pi), sin(elevation) uniform over ELEVATION_DEG (uniform in area on that band of the
    sphere), at CAMERA_RADIUS from the origin, looking at it. OpenCV axes; fx = fy =
    W / (2 tan(CAMERA_ANGLE_X / 2)) pixels, principal point at the image centre."""
    lo, hi = (math.sin(math.radians(e)) for e in ELEVATION_DEG)
    centres, splits = [], []
    for j, (split, n) in enumerate(views.items()):
        rng = np.random.default_rng([seed, j])
        az, sin_el = rng.uniform(0.0, 2 * np.pi, n), rng.uniform(lo, hi, n)
        cos_el = np.sqrt(1.0 - sin_el**2)
        centres.append(CAMERA_RADIUS * np.stack([cos_el * np.cos(az), cos_el * np.sin(az), sin_el], axis=1))
        splits += [split] * n
    f = 0.5 * width / math.tan(0.5 * CAMERA_ANGLE_X)
    c2w = _look_at(np.concatenate(centres), np.zeros(3))
    return Cameras(c2w, f, f, width / 2.0, height / 2.0, width, height), splits


def check_in_view(parts: tuple[Part, ...], width: int, height: int) -> None:
    """Raise ValueError unless every camera of split_cameras sees the whole scene with a pixel to
    spare on each side: its bounding sphere (radius R at distance D, seen under asin(R / D) from
    the optical axis) projects within f tan(asin(R / D)) <= min(W, H) / 2 - 1 pixels of the centre."""
    f = 0.5 * width / math.tan(0.5 * CAMERA_ANGLE_X)
    reach = f * math.tan(math.asin(scene_radius(parts) / CAMERA_RADIUS))
    if reach > min(width, height) / 2.0 - 1.0:
        raise ValueError(
            f"{width}x{height}: the object reaches {reach:.1f} pixels from the image centre, more than "
            f"min(W, H) / 2 - 1; use a height of at least {math.ceil(2 * reach + 2)} pixels"
        )


def make_scene(
    out_dir: Path,
    scene: str,
    width: int = 400,
    height: int = 400,
    seed: int = 0,
    views: dict[str, int] = SPLIT_VIEWS,
) -> Path:
    """Render `scene` (a key of SCENES) into out_dir in the NeRF-synthetic layout: for each split
    with views, {split}/r_<k>.png (RGBA, alpha = coverage, transparent background) and
    transforms_{split}.json (camera_angle_x, OpenGL camera-to-world per frame); ground_truth/
    cameras.json (names train_000 ...) and scene.json (the parts). Deterministic; returns out_dir."""
    out_dir, parts = Path(out_dir), SCENES[scene]
    check_in_view(parts, width, height)
    cameras, splits = split_cameras(views, width, height, seed)
    names, files = [], []
    for split in (s for s, n in views.items() if n):
        (out_dir / split).mkdir(parents=True, exist_ok=True)
        frames = []
        for k, i in enumerate(j for j, s in enumerate(splits) if s == split):
            rel = f"{split}/r_{k}"
            save_rgba(out_dir / f"{rel}.png", *render_view(parts, cameras, i))
            frames.append({"file_path": f"./{rel}", "transform_matrix": (cameras.c2w[i] @ OPENGL_TO_OPENCV).tolist()})
            names.append(f"{split}_{k:03d}")
            files.append(f"{rel}.png")
        write_transforms(out_dir / f"transforms_{split}.json", cameras, frames)
    gt = write_ground_truth_cameras(out_dir, names, cameras, files, f"fresh-{scene}-v1", [0.0, 0.0, 0.0], seed)
    shapes = [{"name": p.name, "shape": type(p.shape).__name__, **asdict(p.shape)} for p in parts]
    (gt / "scene.json").write_text(json.dumps({"radius": scene_radius(parts), "parts": shapes}, indent=1))
    return out_dir


def main(argv: list[str] | None = None) -> None:
    ap = capture_parser("python -m examples.fresh_scenes", __doc__, 400, 400, "camera draws, one stream per split")
    ap.add_argument("--scene", choices=sorted(SCENES), required=True)
    for split, n in SPLIT_VIEWS.items():
        ap.add_argument(f"--{split}", type=int, default=n, help=f"{split} views (default {n})")
    a = ap.parse_args(argv)
    start = time.perf_counter()
    views = {s: getattr(a, s) for s in SPLIT_VIEWS}
    out = make_scene(a.out, a.scene, a.width, a.height, a.seed, views)
    print(f"{out}: {sum(views.values())} views of '{a.scene}' in {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
