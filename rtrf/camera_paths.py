"""Camera paths for videos: turntables, fly-throughs through given cameras, keeping out of the box.

All poses are camera-to-world 4x4 matrices with OpenCV camera axes (x right, y down, z forward),
world units, as in `rtrf.cameras.Cameras`; intrinsics in pixels.
"""
from __future__ import annotations

import numpy as np

from .cameras import Cameras


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    v = np.asarray(v, np.float64).reshape(3)
    n = np.linalg.norm(v)
    if not n > 1e-12:
        raise ValueError(f"{what} must be a non-zero 3-vector, got {v.tolist()}")
    return v / n


def look_at(eye, target, up) -> np.ndarray:
    """(4, 4) float64 camera-to-world, OpenCV axes, of a camera at `eye` looking at `target`.

    eye, target: (3,) world points; up: (3,) world up direction (need not be unit). The camera's
    +z points from eye to target, +x (image right) is horizontal (perpendicular to `up`, no roll)
    and +y (image down) points against `up` as far as it can. Raises ValueError when the viewing
    direction is parallel to `up`.
    """
    eye = np.asarray(eye, np.float64).reshape(3)
    z = _unit(np.asarray(target, np.float64).reshape(3) - eye, "target - eye")
    u = _unit(up, "up")
    x = np.cross(z, u)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: the viewing direction is parallel to `up`, so the roll is undefined")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = x, y, z, eye
    return c2w


def _perpendicular_basis(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors e1, e2 with (e1, e2, up) right-handed orthonormal."""
    axis = np.eye(3)[int(np.argmin(np.abs(up)))]
    e1 = axis - up * float(axis @ up)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    return e1, e2


def turntable(center, up, radius: float, elevation_deg: float, n_frames: int, width: int, height: int,
              fx: float, fy: float | None = None, start_deg: float = 0.0) -> Cameras:
    """n_frames cameras evenly spaced on a circle about the `up` axis through `center`.

    center: (3,) world point looked at; up: (3,) world up; radius: distance from each camera
    centre to `center`, world units; elevation_deg: angle of the cameras above the plane through
    `center` perpendicular to `up` (positive = above, looking down), |elevation| < 90.
    Azimuths are start_deg + 360 k / n_frames, turning counter-clockwise seen from above (right
    hand about `up`); the last frame is not a repeat of the first, so the video loops.
    Every camera looks at `center` with no roll (image up = world up, see `look_at`).
    width, height: pixels; fx, fy: focal lengths in pixels (fy defaults to fx); the principal
    point is the image centre.
    """
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    if not abs(elevation_deg) < 90:
        raise ValueError(f"elevation_deg must lie strictly between -90 and 90, got {elevation_deg}")
    if not radius > 0:
        raise ValueError(f"radius must be positive, got {radius}")
    center = np.asarray(center, np.float64).reshape(3)
    u = _unit(up, "up")
    e1, e2 = _perpendicular_basis(u)
    el = np.deg2rad(elevation_deg)
    az = np.deg2rad(start_deg) + 2 * np.pi * np.arange(n_frames) / n_frames
    c2w = np.empty((n_frames, 4, 4))
    for k, a in enumerate(az):
        eye = center + radius * (np.cos(el) * (np.cos(a) * e1 + np.sin(a) * e2) + np.sin(el) * u)
        c2w[k] = look_at(eye, center, u)
    fy = fx if fy is None else fy
    return Cameras(c2w, fx, fy, width / 2.0, height / 2.0, width, height)


# -- rotations as quaternions (w, x, y, z) -------------------------------------------------

def _quat_from_matrix(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a 3x3 rotation (Shepperd's method)."""
    tr = np.trace(r)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def _matrix_from_quat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _slerp(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    d = float(q0 @ q1)
    if d < 0:  # shorter arc
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + t * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(min(d, 1.0))
    return (np.sin((1 - t) * theta) * q0 + np.sin(t * theta) * q1) / np.sin(theta)


def _catmull_rom(p0, p1, p2, p3, t: float) -> np.ndarray:
    """Uniform Catmull-Rom between p1 (t=0) and p2 (t=1)."""
    t2, t3 = t * t, t * t * t
    return 0.5 * (2 * p1 + (-p0 + p2) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t2
                  + (-p0 + 3 * p1 - 3 * p2 + p3) * t3)


def interpolate(cameras: Cameras, n_frames: int, method: str = "catmull_rom") -> Cameras:
    """A smooth fly-through through `cameras` in their order, n_frames poses long.

    Frame j sits at parameter s = j (K - 1) / (n_frames - 1) along the K key cameras, so key k is
    frame k (n_frames - 1) / (K - 1) (exactly, when that is an integer: pick
    n_frames = m (K - 1) + 1 to hit every key). Positions follow a uniform Catmull-Rom spline
    through the key centres (method="catmull_rom", end tangents from repeated end points) or
    straight segments (method="linear"); rotations are slerped between consecutive keys.
    Intrinsics (fx, fy, cx, cy, width, height) are those of the first camera.
    """
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    if method not in ("catmull_rom", "linear"):
        raise ValueError(f"method must be 'catmull_rom' or 'linear', got {method!r}")
    k = len(cameras)
    if k == 0:
        raise ValueError("interpolate needs at least one camera")
    centers = cameras.centers
    quats = [_quat_from_matrix(cameras.c2w[i, :3, :3]) for i in range(k)]
    for i in range(1, k):  # consistent hemisphere so consecutive slerps take the short arc
        if quats[i] @ quats[i - 1] < 0:
            quats[i] = -quats[i]
    c2w = np.tile(np.eye(4), (n_frames, 1, 1))
    for j in range(n_frames):
        if k == 1 or n_frames == 1:
            c2w[j] = cameras.c2w[0]
            continue
        s = j * (k - 1) / (n_frames - 1)
        seg = min(int(np.floor(s)), k - 2)
        t = s - seg
        if method == "linear":
            pos = (1 - t) * centers[seg] + t * centers[seg + 1]
        else:
            p0 = centers[max(seg - 1, 0)]
            p3 = centers[min(seg + 2, k - 1)]
            pos = _catmull_rom(p0, centers[seg], centers[seg + 1], p3, t)
        c2w[j, :3, :3] = _matrix_from_quat(_slerp(quats[seg], quats[seg + 1], t))
        c2w[j, :3, 3] = pos
    return Cameras(c2w, cameras.fx[0], cameras.fy[0], cameras.cx[0], cameras.cy[0],
                   cameras.width[0], cameras.height[0])


def push_outside_box(cameras: Cameras, aabb, margin: float = 0.0) -> tuple[Cameras, int]:
    """Move cameras whose centre lies inside the box back along their viewing direction.

    aabb: (2, 3) [[min xyz], [max xyz]] world units (array or tensor); margin: world units added
    on every side. A camera whose centre is strictly inside the padded box is moved along its
    -z (backwards, keeping its rotation) to just outside the padded box (its exit point plus
    1e-6 of the box diagonal); the others are unchanged. Returns (new Cameras, number moved).
    """
    if hasattr(aabb, "detach"):
        aabb = aabb.detach().cpu().numpy()
    box = np.asarray(aabb, np.float64).reshape(2, 3).copy()
    box[0] -= margin
    box[1] += margin
    eps = 1e-6 * float(np.linalg.norm(box[1] - box[0]))
    c2w = cameras.c2w.copy()
    moved = 0
    for i in range(len(cameras)):
        c = c2w[i, :3, 3]
        if not (np.all(c > box[0]) and np.all(c < box[1])):
            continue
        back = -c2w[i, :3, 2]
        t_exit = np.inf
        for a in range(3):
            if back[a] > 1e-12:
                t_exit = min(t_exit, (box[1, a] - c[a]) / back[a])
            elif back[a] < -1e-12:
                t_exit = min(t_exit, (box[0, a] - c[a]) / back[a])
        c2w[i, :3, 3] = c + (t_exit + eps) * back
        moved += 1
    return Cameras(c2w, cameras.fx, cameras.fy, cameras.cx, cameras.cy, cameras.width,
                   cameras.height), moved
