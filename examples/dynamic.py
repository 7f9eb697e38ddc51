"""An animated capture the project renders itself, in the D-NeRF layout, with exact ground truth.

A numpy ray caster (the primitives and solid texture of examples/procedural.py) renders a scene
whose parts move, turn, change colour and appear over the time range [0, 1]. Every frame has its
own camera and its own time, as in D-NeRF: the cameras lie on the upper hemisphere about the
origin, the training times are evenly spaced through [0, 1] (first and last included) and the test
and val frames sit half way between two training times.

Scene frame: z up, everything inside the box [-1.1, 1.1]^2 x [-0.45, 0.25] (so inside D-NeRF's
[-1.5, 1.5]^3, and between 2 and 6 units from every camera: D-NeRF's near / far). Parts, with the
ids `part_ids` returns (every colour view independent):

0 slab      static base, x, y in [-1.1, 1.1], z in [-0.45, -0.35], the solid texture (must not
            flicker in a good reconstruction);
1 dome      large smooth shape: a half ball of radius 0.5 on the slab at (-0.55, 0.55), a smooth
            colour gradient;
2 pillar    changes colour without moving: an upright box at (0.55, 0.55), its hue turning once
            through the colour wheel over [0, 1];
3 turntable rotating fine detail: a low cylinder at (-0.55, -0.55) with 24 angular stripes turning
            half a revolution about its axis over [0, 1] (its shape never changes);
4 body      fast mover: an orange textured ball of radius 0.1 circling (0.55, -0.55) at radius 0.3, 6
            revolutions over [0, 1], so its centre moves 0.225 (more than its diameter 0.2)
            between consecutive training frames of a 50-frame capture (ghosting);
5 popper    appears and vanishes: a textured box at the centre, present for POP_TIMES[0] <= t <
            POP_TIMES[1] only.

Slab and dome are static (STATIC_PARTS): a pixel that sees only them at two times has the same
colour at both (`static_mask`).

    python -m examples.dynamic OUT --train 50 --test 20 --width 200 --height 200
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from examples.capture_io import capture_parser, save_rgba, write_ground_truth_cameras, write_transforms
from examples.procedural import _Box, _Cylinder, _look_at, _safe, _Sphere, _texture_xyz
from rtrf.cameras import OPENGL_TO_OPENCV, Cameras

SCENE_NAME = "dynamic-v1"
SCENE_BOUNDS = np.array([[-1.1, -1.1, -0.45], [1.1, 1.1, 0.25]])
"""Tight axis-aligned bounds (min, max) of everything at every time, scene units."""
CAMERA_RADIUS = 4.0
"""Distance of every camera from the origin, the point they look at (D-NeRF uses about 4)."""
ELEVATION_DEG = (10.0, 70.0)
"""Band of camera elevations above the z = 0 plane, degrees (the upper hemisphere)."""
FOCAL = 1.0
"""Focal length in units of the smaller image side (a half field of view of 26.6 degrees across
it). From any camera of the ELEVATION_DEG band, the box SCENE_BOUNDS subtends at most 0.443 of the
focal length from the optical axis, so it projects within 0.443 of the smaller side from the image
centre: everything is in view, at least 0.057 of the side away from the border."""

_TOP = -0.35  # slab top, the floor every part stands on
_SLAB = _Box((0.0, 0.0, -0.4), (1.1, 1.1, 0.05))
_DOME_CENTER, _DOME_RADIUS = (-0.55, 0.55, _TOP), 0.5
_PILLAR = _Box((0.55, 0.55, _TOP + 0.3), (0.2, 0.2, 0.3))
_TURNTABLE = _Cylinder((-0.55, -0.55), 0.42, _TOP, _TOP + 0.12)
TURNTABLE_STRIPES = 24
TURNTABLE_TURNS = 0.5
"""Revolutions of the turntable's stripes over [0, 1] (a quarter of a stripe's width per training
frame of a 50-frame capture: slow enough that the motion is not ambiguous)."""
_BODY_PATH_CENTER, _BODY_PATH_RADIUS, BODY_RADIUS, BODY_TURNS = (0.55, -0.55, _TOP + 0.25), 0.3, 0.1, 6
_BODY_TINT = 0.6 * np.array([1.0, 0.55, 0.1])
_POPPER = _Box((0.0, 0.0, _TOP + 0.22), (0.14, 0.14, 0.22), yaw=math.radians(45.0))
POP_TIMES = (0.3, 0.7)
"""The popper is present for POP_TIMES[0] <= time < POP_TIMES[1]."""

PART_NAMES = ("slab", "dome", "pillar", "turntable", "body", "popper")
STATIC_PARTS = (0, 1)
"""Ids (index in PART_NAMES) of the parts whose shape and colour never change."""
MISS = -1
"""Part id of a ray that hits nothing (a transparent pixel)."""

_CHUNK = 1 << 14  # rays per vectorised batch


# ------------------------------------------------------------------------------------------
# parts as functions of time
# ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Dome:
    """Upper half (z >= centre z) of a ball: a sphere interval clipped to a half space."""

    center: tuple[float, float, float]
    radius: float

    def interval(self, o, d):
        t_in, t_out = _Sphere(self.center, self.radius).interval(o, d)
        t_plane = (self.center[2] - o[2]) / _safe(d[2])
        # going up: above the plane after t_plane; going down: before it; level: above or not
        t_in = np.where(d[2] > 0, np.maximum(t_in, t_plane), t_in)
        t_out = np.where(d[2] < 0, np.minimum(t_out, t_plane), t_out)
        below = (d[2] == 0) & (o[2] < self.center[2])
        return np.where(below, np.inf, t_in), np.where(below, -np.inf, t_out)


_DOME = _Dome(_DOME_CENTER, _DOME_RADIUS)


def body_center(time: float) -> np.ndarray:
    """(3,) centre of the moving body at `time` in [0, 1], scene units."""
    a = 2.0 * math.pi * BODY_TURNS * time
    cx, cy, cz = _BODY_PATH_CENTER
    return np.array([cx + _BODY_PATH_RADIUS * math.cos(a), cy + _BODY_PATH_RADIUS * math.sin(a), cz])


def popper_present(time: float) -> bool:
    """Whether the appearing and vanishing box exists at `time`."""
    return POP_TIMES[0] <= time < POP_TIMES[1]


def _parts_at(time: float) -> list:
    """Primitives in part-id order; None for a part absent at `time`."""
    body = _Sphere(tuple(body_center(time)), BODY_RADIUS)
    return [_SLAB, _DOME, _PILLAR, _TURNTABLE, body, _POPPER if popper_present(time) else None]


def pillar_rgb(time: float) -> np.ndarray:
    """(3,) base colour of the pillar at `time`: the hue turns once round the wheel over [0, 1]
    (each channel a cosine, a third of a turn apart); the pillar darkens towards its foot."""
    return 0.5 + 0.4 * np.cos(2.0 * math.pi * (time - np.arange(3) / 3.0))


def _dome_rgb(x, y, z):
    """Smooth colour of the dome: gradients of wavelength above twice its radius."""
    return np.stack(
        [0.55 + 0.35 * np.cos(2.2 * x + 0.4), 0.5 + 0.3 * np.sin(2.6 * y - 0.3), 0.45 + 0.4 * np.cos(3.0 * (z - _TOP))],
        axis=1,
    )


def _turntable_rgb(x, y, time):
    """Angular stripes of the turntable, turned by TURNTABLE_TURNS revolutions per unit time."""
    phi = np.arctan2(y - _TURNTABLE.center_xy[1], x - _TURNTABLE.center_xy[0]) - 2 * math.pi * TURNTABLE_TURNS * time
    light = np.floor(phi * (TURNTABLE_STRIPES / (2 * math.pi))).astype(np.int64) % 2 == 0
    return np.where(light[:, None], np.array([0.95, 0.88, 0.7]), np.array([0.1, 0.15, 0.45]))


def _part_rgb(part: int, x, y, z, time: float) -> np.ndarray:
    """Colour of part `part` at surface points (components (N,), scene units): (N, 3)."""
    if part == 0:
        return _texture_xyz(x, y, z)
    if part == 1:
        return _dome_rgb(x, y, z)
    if part == 2:
        shade = 0.7 + 0.3 * (z - _TOP) / (2 * _PILLAR.half[2])
        return shade[:, None] * pillar_rgb(time)
    if part == 3:
        return _turntable_rgb(x, y, time)
    if part == 4:  # the texture moves with the body, tinted orange to stand out from the slab
        c = body_center(time)
        return 0.4 * _texture_xyz(x - c[0] + 2.3, y - c[1] - 1.7, z - c[2] + 0.9) + _BODY_TINT
    return _texture_xyz(x - 3.1, y + 1.3, z + 0.7)


# ------------------------------------------------------------------------------------------
# ray casting
# ------------------------------------------------------------------------------------------
def _check_time(time: float) -> float:
    time = float(time)
    if not 0.0 <= time <= 1.0:
        raise ValueError(f"time {time} outside [0, 1]")
    return time


def _trace(origins: np.ndarray, dirs: np.ndarray, time: float, colour: bool = True):
    """First hit of each ray at `time`: t (N,) (inf on a miss), part (N,) int (MISS on a miss) and,
    when `colour`, rgb (N, 3) (0 on a miss); else None."""
    d = np.asarray(dirs, np.float64).reshape(-1, 3)
    o = np.broadcast_to(np.asarray(origins, np.float64).reshape(-1, 3), d.shape)
    parts = _parts_at(time)
    t, part = np.full(len(d), np.inf), np.full(len(d), MISS)
    rgb = np.zeros((len(d), 3)) if colour else None
    for s in range(0, len(d), _CHUNK):
        dc = [np.ascontiguousarray(d[s : s + _CHUNK, k]) for k in range(3)]
        oc = [np.ascontiguousarray(o[s : s + _CHUNK, k]) for k in range(3)]
        tc, pc = t[s : s + _CHUNK], part[s : s + _CHUNK]
        for pid, prim in enumerate(parts):
            if prim is None:
                continue
            t_in, t_out = prim.interval(oc, dc)
            closer = (t_in <= t_out) & (t_in > 0.0) & (t_in < tc)
            tc[closer], pc[closer] = t_in[closer], pid
        if colour:
            for pid in np.unique(pc[pc != MISS]):
                idx = np.flatnonzero(pc == pid)
                p = [oc[k][idx] + tc[idx] * dc[k][idx] for k in range(3)]
                rgb[s + idx] = _part_rgb(int(pid), *p, time)
    return t, part, rgb


def cast_rays_at(origins: np.ndarray, dirs: np.ndarray, time: float) -> tuple[np.ndarray, np.ndarray]:
    """Cast rays into the scene as it is at `time` in [0, 1].

    origins: (N, 3) or (3,) points, dirs: (N, 3) (any nonzero length), scene units; every origin
    outside all parts (the cameras are). Returns t (N,) float64 with the first hit at
    origin + t * dir (inf on a miss) and rgb (N, 3) float64 in [0, 1], the hit part's colour (0 on
    a miss: the background is transparent).
    """
    t, _, rgb = _trace(origins, dirs, _check_time(time))
    return t, rgb


def part_ids(origins: np.ndarray, dirs: np.ndarray, time: float) -> np.ndarray:
    """(N,) int id (index in PART_NAMES, MISS for none) of the part each ray hits first at `time`."""
    return _trace(origins, dirs, _check_time(time), colour=False)[1]


# ------------------------------------------------------------------------------------------
# views
# ------------------------------------------------------------------------------------------
@dataclass
class TimedView:
    """One camera rendered at one time, pixel grid (H, W).

    rgb: (H, W, 3) float32 in [0, 1], composited over white (what a D-NeRF reader sees).
    alpha: (H, W) float32 in [0, 1], the fraction of subsamples that hit the scene (coverage).
    fg: (H, W, 3) float32, mean colour of the subsamples that hit (0 where alpha is 0), so
        rgb = fg * alpha + (1 - alpha).
    depth: (H, W) float32, scene units along the camera z axis: mean over the subsamples that
        hit, inf where fewer than half of them do.
    time: the scene time in [0, 1].
    """

    rgb: np.ndarray
    alpha: np.ndarray
    fg: np.ndarray
    depth: np.ndarray
    time: float


def _subsample_rays(cameras: Cameras, i: int, supersample: int) -> tuple[np.ndarray, np.ndarray]:
    """Origin (3,) and (H*s*W*s, 3) directions with camera-z component 1 (t = depth) through the
    centres of s x s subsamples of every pixel, row-major in the subsampled grid."""
    w, h, s = int(cameras.width[i]), int(cameras.height[i]), int(supersample)
    v, u = np.meshgrid((np.arange(h * s) + 0.5) / s, (np.arange(w * s) + 0.5) / s, indexing="ij")
    x, y = (u.ravel() - cameras.cx[i]) / cameras.fx[i], (v.ravel() - cameras.cy[i]) / cameras.fy[i]
    rot = cameras.c2w[i, :3, :3]
    dirs = np.stack([x * rot[k, 0] + y * rot[k, 1] + rot[k, 2] for k in range(3)], axis=1)
    return cameras.c2w[i, :3, 3], dirs


def _pixels(x: np.ndarray, h: int, w: int, s: int) -> np.ndarray:
    """(h*s*w*s, ...) subsample values -> (h, w, ...) their mean over each pixel."""
    return x.reshape(h, s, w, s, *x.shape[1:]).mean(axis=(1, 3))


def render_view(cameras: Cameras, i: int, time: float, supersample: int = 2) -> TimedView:
    """Render camera i at `time` in [0, 1] with supersample x supersample rays per pixel."""
    time = _check_time(time)
    h, w, s = int(cameras.height[i]), int(cameras.width[i]), int(supersample)
    t, _, rgb = _trace(*_subsample_rays(cameras, i, s), time)
    hit = np.isfinite(t)
    alpha = _pixels(hit.astype(np.float64), h, w, s)
    fg_sum = _pixels(rgb, h, w, s)  # rgb is 0 on a miss
    depth_sum = _pixels(np.where(hit, t, 0.0), h, w, s)
    with np.errstate(invalid="ignore", divide="ignore"):
        fg = np.where(alpha[..., None] > 0, fg_sum / alpha[..., None], 0.0)
        depth = np.where(alpha >= 0.5, depth_sum / alpha, np.inf)
    rgb_white = fg * alpha[..., None] + (1.0 - alpha[..., None])
    return TimedView(
        rgb=rgb_white.astype(np.float32),
        alpha=alpha.astype(np.float32),
        fg=fg.astype(np.float32),
        depth=depth.astype(np.float32),
        time=time,
    )


def static_mask(cameras: Cameras, i: int, time_a: float, time_b: float, supersample: int = 2) -> np.ndarray:
    """(H, W) bool ground-truth static mask of camera i between two times: True where every
    subsample ray hits a static part (STATIC_PARTS) or nothing, at both times. Such a pixel has the
    same colour at both times (in render_view with the same supersample); a pixel that sees a
    moving, turning, recolouring or appearing part at either time is False."""
    h, w, s = int(cameras.height[i]), int(cameras.width[i]), int(supersample)
    o, d = _subsample_rays(cameras, i, s)
    ok = np.ones(len(d), bool)
    for time in (time_a, time_b):
        part = part_ids(o, d, time)
        ok &= (part == MISS) | np.isin(part, STATIC_PARTS)
    return ok.reshape(h, s, w, s).all(axis=(1, 3))


# ------------------------------------------------------------------------------------------
# frames: cameras and times
# ------------------------------------------------------------------------------------------
SPLITS = ("train", "val", "test")


def frame_times(n_train: int, n_test: int, n_val: int) -> dict[str, np.ndarray]:
    """Times in [0, 1] per split: train k / (n_train - 1), k = 0 .. n_train - 1 (first 0, last 1);
    test and val half way between two consecutive training times, their n_test (n_val) intervals
    spread evenly over the n_train - 1 (an interval repeats when there are more frames than
    intervals)."""
    if n_train < 2 or n_test < 0 or n_val < 0:
        raise ValueError(f"need n_train >= 2 and n_test, n_val >= 0, got {n_train}, {n_test}, {n_val}")
    gaps = n_train - 1

    def between(n: int) -> np.ndarray:
        return (np.floor((np.arange(n) + 0.5) * gaps / n) + 0.5) / gaps if n else np.zeros(0)

    return {"train": np.arange(n_train) / gaps, "val": between(n_val), "test": between(n_test)}


_R2 = 1.0 / 1.32471795724474602596  # inverse plastic number: the R2 low-discrepancy sequence


def hemisphere_cameras(n_views: int, width: int, height: int, seed: int = 0) -> Cameras:
    """n_views cameras CAMERA_RADIUS from the origin looking at it, spread over the upper
    hemisphere: view k at azimuth 2 pi frac(u0 + k / g) and sin(elevation) uniform over the
    ELEVATION_DEG band by frac(v0 + k / g^2) (the R2 sequence, g the plastic number: any run of
    consecutive views, and every other view, covers the band evenly, with no tie between a view's
    place and its index, hence its time). seed 0: u0 = v0 = 0.5; another seed draws u0, v0.
    OpenCV axes; fx = fy = FOCAL * min(width, height), principal point at the image centre."""
    u0, v0 = (0.5, 0.5) if seed == 0 else np.random.default_rng(seed).uniform(0.0, 1.0, 2)
    k = np.arange(n_views)
    az = 2 * np.pi * ((u0 + k * _R2) % 1.0)
    lo, hi = (math.sin(math.radians(e)) for e in ELEVATION_DEG)
    sin_el = lo + (hi - lo) * ((v0 + k * _R2 * _R2) % 1.0)
    cos_el = np.sqrt(1.0 - sin_el**2)
    centres = CAMERA_RADIUS * np.stack([cos_el * np.cos(az), cos_el * np.sin(az), sin_el], axis=1)
    f = FOCAL * min(width, height)
    return Cameras(_look_at(centres, np.zeros(3)), f, f, width / 2.0, height / 2.0, width, height)


def capture_frames(
    n_train: int = 50, n_test: int = 20, n_val: int = 5, width: int = 200, height: int = 200, seed: int = 0
) -> tuple[Cameras, np.ndarray, list[str]]:
    """Every frame of a capture in file order (train, val, test): its camera (each frame its own
    place on the hemisphere), its time in [0, 1] (frame_times) and its split."""
    times = frame_times(n_train, n_test, n_val)
    splits = [s for s in SPLITS for _ in times[s]]
    cams = hemisphere_cameras(len(splits), width, height, seed)
    return cams, np.concatenate([times[s] for s in SPLITS]), splits


# ------------------------------------------------------------------------------------------
# capture
# ------------------------------------------------------------------------------------------
def scene_description() -> dict:
    """The scene as JSON-ready data: bounds, the parts with their shapes, motion and colours."""
    return {
        "name": SCENE_NAME,
        "up": [0.0, 0.0, 1.0],
        "bounds": SCENE_BOUNDS.tolist(),
        "time_range": [0.0, 1.0],
        "static_parts": [PART_NAMES[p] for p in STATIC_PARTS],
        "parts": {
            "slab": {
                "shape": "box",
                "center": list(_SLAB.center),
                "half_size": list(_SLAB.half),
                "colour": "solid texture (examples.procedural.texture_rgb)",
                "changes": "nothing",
            },
            "dome": {
                "shape": "half ball above z = center z",
                "center": list(_DOME_CENTER),
                "radius": _DOME_RADIUS,
                "colour": "smooth gradient",
                "changes": "nothing",
            },
            "pillar": {
                "shape": "box",
                "center": list(_PILLAR.center),
                "half_size": list(_PILLAR.half),
                "colour": "0.5 + 0.4 cos(2 pi (t - c / 3)) for channel c, darker at the foot",
                "changes": "colour only",
            },
            "turntable": {
                "shape": "cylinder",
                "center_xy": list(_TURNTABLE.center_xy),
                "radius": _TURNTABLE.radius,
                "z": [_TURNTABLE.z0, _TURNTABLE.z1],
                "colour": f"{TURNTABLE_STRIPES} angular stripes, light and dark",
                "changes": f"stripes turn {TURNTABLE_TURNS} revolutions about z over [0, 1]",
            },
            "body": {
                "shape": "ball",
                "radius": BODY_RADIUS,
                "path_center": list(_BODY_PATH_CENTER),
                "path_radius": _BODY_PATH_RADIUS,
                "colour": "0.4 solid texture moving with it + 0.6 orange",
                "changes": f"circles its path {BODY_TURNS} times over [0, 1], counter-clockwise from +x",
            },
            "popper": {
                "shape": "box",
                "center": list(_POPPER.center),
                "half_size": list(_POPPER.half),
                "yaw_deg": 45.0,
                "colour": "solid texture",
                "present": list(POP_TIMES),
                "changes": "present for present[0] <= t < present[1] only",
            },
        },
    }


def _write_split(
    out_dir: Path, split: str, cameras: Cameras, idx: list[int], times: np.ndarray, supersample: int
) -> list[str]:
    """Render frames idx of one split to {split}/r_<k>.png (RGBA, alpha = coverage, transparent
    background) and write transforms_{split}.json; returns the image files relative to out_dir."""
    (out_dir / split).mkdir(parents=True, exist_ok=True)
    frames, files = [], []
    for k, i in enumerate(idx):
        view = render_view(cameras, i, float(times[i]), supersample)
        rel = f"{split}/r_{k:03d}"
        save_rgba(out_dir / f"{rel}.png", view.fg, view.alpha)
        files.append(f"{rel}.png")
        frames.append(
            {
                "file_path": f"./{rel}",
                "time": float(times[i]),
                "transform_matrix": (cameras.c2w[i] @ OPENGL_TO_OPENCV).tolist(),
            }
        )
    write_transforms(out_dir / f"transforms_{split}.json", cameras, frames)
    return files


def make_dynamic_capture(
    out_dir: Path,
    n_train: int = 50,
    n_test: int = 20,
    n_val: int = 5,
    width: int = 200,
    height: int = 200,
    seed: int = 0,
    supersample: int = 2,
) -> Path:
    """Render the animated scene into out_dir in the D-NeRF layout, with its ground truth.

    Writes transforms_{train,val,test}.json (camera_angle_x, OpenGL camera-to-world, each frame's
    "time" in [0, 1]; a split with no frames gets no file) and {split}/r_<k>.png (RGBA over a
    transparent background); ground_truth/cameras.json (rtrf.cameras format, names train_000 ...,
    each frame with its "file", "time" and "split"), ground_truth/scene.json (scene_description)
    and README.txt. Cameras and times: capture_frames. Deterministic. Returns out_dir.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cameras, times, splits = capture_frames(n_train, n_test, n_val, width, height, seed)
    files: list[str] = []
    for split in SPLITS:
        idx = [i for i, s in enumerate(splits) if s == split]
        if idx:
            files += _write_split(out_dir, split, cameras, idx, times, supersample)
    names = [f"{s}_{k:03d}" for s in SPLITS for k in range(splits.count(s))]
    gt = write_ground_truth_cameras(
        out_dir, names, cameras, files, SCENE_NAME, [0.0, 0.0, 0.0], seed, time_range=[0.0, 1.0]
    )
    data = json.loads((gt / "cameras.json").read_text())
    for frame, t, s in zip(data["frames"], times, splits):
        frame["time"], frame["split"] = float(t), s
    (gt / "cameras.json").write_text(json.dumps(data, indent=1))
    (gt / "scene.json").write_text(json.dumps(scene_description(), indent=1))
    (out_dir / "README.txt").write_text(
        f"Animated test capture '{SCENE_NAME}' rendered by examples/dynamic.py in the D-NeRF layout: "
        f"{n_train} training frames at times evenly spaced through [0, 1] (first and last included), "
        f"{n_test} test and {n_val} val frames half way between two training times, {width}x{height} pixels, "
        f"{supersample}x{supersample} supersampled, RGBA with alpha = coverage over a transparent background "
        f"(composite on white). Each frame has its own camera, {CAMERA_RADIUS:g} units from the origin and "
        f"looking at it, spread over the upper hemisphere ({ELEVATION_DEG[0]:g} to {ELEVATION_DEG[1]:g} degrees "
        f"of elevation; seed {seed}). The scene (z up, inside {SCENE_BOUNDS.tolist()}, view-independent "
        f"colours): a static textured slab; a static smooth dome; a pillar that changes colour without "
        f"moving; a striped turntable turning {TURNTABLE_TURNS:g} revolutions; a small orange textured ball circling "
        f"{BODY_TURNS} times, moving more than its diameter between consecutive frames of a 50-frame "
        f"sequence; a box present only for {POP_TIMES[0]:g} <= t < {POP_TIMES[1]:g}. ground_truth/cameras.json "
        f"holds the exact cameras (camera-to-world 4x4 with OpenCV axes, pinhole intrinsics in pixels) with "
        f"each frame's time and split, ground_truth/scene.json the parts and their motion.\n"
    )
    return out_dir


def main(argv: list[str] | None = None) -> None:
    ap = capture_parser(
        "python -m examples.dynamic", __doc__, 200, 200, "0: the fixed camera sequence; other: another start"
    )
    ap.add_argument("--train", type=int, default=50)
    ap.add_argument("--test", type=int, default=20)
    ap.add_argument("--val", type=int, default=5)
    a = ap.parse_args(argv)
    print(make_dynamic_capture(a.out, a.train, a.test, a.val, a.width, a.height, a.seed))


if __name__ == "__main__":
    main()
