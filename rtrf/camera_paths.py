"""Camera paths for videos: turntables, fly-throughs through given cameras, keeping out of the box.

All poses are camera-to-world 4x4 matrices with OpenCV camera axes (x right, y down, z forward),
world units, as in `rtrf.cameras.Cameras`; intrinsics in pixels.
"""

from __future__ import annotations

import numpy as np

from .cameras import Cameras
from .quaternions import matrix_from_quat, nearer, quat_from_matrix, slerp, squad, squad_control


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


def turntable(
    center,
    up,
    radius: float,
    elevation_deg: float,
    n_frames: int,
    width: int,
    height: int,
    fx: float,
    fy: float | None = None,
    start_deg: float = 0.0,
) -> Cameras:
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


def _catmull_rom(p0, p1, p2, p3, t: float) -> np.ndarray:
    """Uniform Catmull-Rom between p1 (t=0) and p2 (t=1)."""
    t2, t3 = t * t, t * t * t
    return 0.5 * (2 * p1 + (-p0 + p2) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t2 + (-p0 + 3 * p1 - 3 * p2 + p3) * t3)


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
    quats = [quat_from_matrix(cameras.c2w[i, :3, :3]) for i in range(k)]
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
        c2w[j, :3, :3] = matrix_from_quat(slerp(quats[seg], quats[seg + 1], t))
        c2w[j, :3, 3] = pos
    return Cameras(c2w, cameras.fx[0], cameras.fy[0], cameras.cx[0], cameras.cy[0], cameras.width[0], cameras.height[0])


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
    return Cameras(c2w, cameras.fx, cameras.fy, cameras.cx, cameras.cy, cameras.width, cameras.height), moved


# -- fly-through: a tour of given cameras --------------------------------------------------


def nearest_to_axes(cameras: Cameras) -> tuple[np.ndarray, float]:
    """Least-squares point nearest all optical axes, and the smallest eigenvalue of the system
    (per camera; near 0 means the axes are close to parallel and the point is ill-defined, NaN
    when it cannot be solved at all)."""
    a = np.zeros((3, 3))
    b = np.zeros(3)
    for o, d in zip(cameras.centers, cameras.forward):
        p = np.eye(3) - np.outer(d, d)
        a += p
        b += p @ o
    try:
        point = np.linalg.solve(a, b)
    except np.linalg.LinAlgError:
        point = np.full(3, np.nan)
    return point, float(np.linalg.eigvalsh(a)[0] / max(1, len(cameras)))


def _point_nearest_axes(cameras: Cameras) -> np.ndarray | None:
    """`nearest_to_axes`, or None when the axes are close to parallel (or fewer than two)."""
    point, conditioning = nearest_to_axes(cameras)
    return None if len(cameras) < 2 or conditioning < 1e-3 else point


def _azimuths(centers: np.ndarray, center: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Angle (radians, [0, 2 pi)) of each centre about the `up` axis through `center`."""
    e1, e2 = _perpendicular_basis(up)
    rel = centers - center
    return np.mod(np.arctan2(rel @ e2, rel @ e1), 2 * np.pi)


def _path_length(p: np.ndarray, order: list[int]) -> float:
    return float(np.linalg.norm(np.diff(p[order], axis=0), axis=1).sum())


def _nearest_tour(p: np.ndarray) -> list[int]:
    """An open tour through points p (K, 3): greedy nearest neighbour from the point farthest from
    the centroid, then 2-opt (segment reversals) until no reversal shortens it."""
    k = len(p)
    start = int(np.argmax(np.linalg.norm(p - p.mean(0), axis=1)))
    order, left = [start], set(range(k)) - {start}
    while left:
        last = p[order[-1]]
        nxt = min(left, key=lambda j: (float(np.linalg.norm(p[j] - last)), j))
        order.append(nxt)
        left.remove(nxt)
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    improved = True
    while improved:
        improved = False
        for i in range(1, k - 1):
            for j in range(i + 1, k):
                # reverse order[i..j]: edges (i-1, i) and (j, j+1) become (i-1, j) and (i, j+1)
                before = d[order[i - 1], order[i]] + (d[order[j], order[j + 1]] if j + 1 < k else 0.0)
                after = d[order[i - 1], order[j]] + (d[order[i], order[j + 1]] if j + 1 < k else 0.0)
                if after < before - 1e-12:
                    order[i : j + 1] = order[i : j + 1][::-1]
                    improved = True
    return order


def tour_order(cameras: Cameras, up=(0.0, 0.0, 1.0), center=None, order: str = "auto") -> tuple[list[int], bool]:
    """The order in which `flythrough` visits `cameras`, and whether the tour closes into a loop.

    order: "angle" sorts the cameras by azimuth about the `up` axis through `center`
    (counter-clockwise seen from above, like `turntable`); the tour is a loop when the cameras
    surround the centre (the largest azimuth gap is under 2.5 times the median gap), otherwise it
    starts after the largest gap and ends before it. "nearest": an open nearest-neighbour tour
    improved by 2-opt (for captures that do not surround anything: forward-facing, walk-throughs).
    "given": the input order, open. "auto": "angle" when the cameras cover at least 90 degrees of
    azimuth about the centre, else "nearest" (also when `center` is not given and the optical axes
    are close to parallel). center: (3,) world point; default the point nearest every optical axis
    (the centroid of the camera centres when the axes are close to parallel).
    """
    k = len(cameras)
    if order not in ("auto", "angle", "nearest", "given"):
        raise ValueError(f"order must be 'auto', 'angle', 'nearest' or 'given', got {order!r}")
    if k <= 2 or order == "given":
        return list(range(k)), False
    u = _unit(up, "up")
    if center is None:
        center = _point_nearest_axes(cameras)
        if center is None:  # optical axes close to parallel: nothing the cameras surround
            if order == "auto":
                return _nearest_tour(cameras.centers), False
            center = cameras.centers.mean(0)
    center = np.asarray(center, np.float64).reshape(3)
    az = _azimuths(cameras.centers, center, u)
    idx = np.lexsort((np.linalg.norm(cameras.centers - center, axis=1), az))  # by azimuth, then distance
    gaps = np.diff(np.append(az[idx], az[idx[0]] + 2 * np.pi))  # gaps[i]: from idx[i] to idx[i+1]
    widest = int(np.argmax(gaps))
    if order == "auto":
        order = "angle" if 2 * np.pi - gaps[widest] >= np.pi / 2 else "nearest"
    if order == "nearest":
        return _nearest_tour(cameras.centers), False
    closed = bool(gaps[widest] < 2.5 * np.median(gaps))
    ring = [int(i) for i in idx]
    if not closed:
        ring = ring[widest + 1 :] + ring[: widest + 1]
    return ring, closed


def _allocate(weights: np.ndarray, total: int) -> np.ndarray:
    """Split `total` frames over segments in proportion to `weights`, at least one each."""
    s = len(weights)
    w = np.asarray(weights, np.float64)
    w = np.ones(s) if not (w.sum() > 0 and np.isfinite(w).all()) else w
    ideal = w / w.sum() * total
    counts = np.maximum(1, np.floor(ideal)).astype(int)
    while counts.sum() < total:
        counts[int(np.argmax(ideal - counts))] += 1
    while counts.sum() > total:
        over = np.where(counts > 1, counts - ideal, -np.inf)
        counts[int(np.argmax(over))] -= 1
    return counts


def _knot_tangents(p: np.ndarray, chord: np.ndarray, closed: bool) -> np.ndarray:
    """(k, 3) unit tangent directions at the knots `p` (k, 3): the mean of the unit chords in and
    out (one-sided at the ends of an open path); zero where the chords cancel or vanish."""
    k = len(p)

    def unit_chord(i: int) -> np.ndarray:
        n = chord[i]
        return (p[(i + 1) % k] - p[i]) / n if n > 1e-12 else np.zeros(3)

    tangent = np.zeros((k, 3))
    for j in range(k):
        parts = []
        if closed or j > 0:
            parts.append(unit_chord((j - 1) % k))
        if closed or j < k - 1:
            parts.append(unit_chord(j))
        v = np.sum(parts, axis=0)
        n = np.linalg.norm(v)
        tangent[j] = v / n if n > 1e-12 else 0.0
    return tangent


def _spline_path(cameras: Cameras, ring: list[int], closed: bool, n_frames: int, center) -> np.ndarray:
    """(F, 4, 4) camera-to-world frames of `flythrough` through cameras[ring] (k >= 2 cameras)."""
    k = len(ring)
    p = cameras.centers[ring]
    quats = [quat_from_matrix(cameras.c2w[i, :3, :3]) for i in ring]
    for i in range(1, k):  # consecutive keys in one hemisphere: the short arc between them
        quats[i] = nearer(quats[i], quats[i - 1])
    segs = k if closed else k - 1

    def nxt(i: int) -> int:
        return (i + 1) % k

    chord = np.array([np.linalg.norm(p[nxt(i)] - p[i]) for i in range(segs)])
    angle = np.array([2 * np.arccos(min(1.0, abs(float(quats[i] @ quats[nxt(i)])))) for i in range(segs)])
    if center is None:
        center_pt = _point_nearest_axes(cameras)
        center_pt = cameras.centers.mean(0) if center_pt is None else center_pt
    else:
        center_pt = np.asarray(center, np.float64).reshape(3)
    radius = float(np.linalg.norm(cameras.centers - center_pt, axis=1).mean())
    if not radius > 0:
        radius = 1.0
    counts = _allocate(chord + radius * angle, max(n_frames - (0 if closed else 1), segs))
    tangent = _knot_tangents(p, chord, closed)
    ctrl = [
        quats[j] if not closed and j in (0, k - 1) else squad_control(quats[(j - 1) % k], quats[j], quats[nxt(j)])
        for j in range(k)
    ]

    frames = []
    for i in range(segs):
        j = nxt(i)
        q0, q1 = quats[i], nearer(quats[j], quats[i])
        s0, s1 = nearer(ctrl[i], q0), nearer(ctrl[j], q1)
        m0, m1 = chord[i] * tangent[i], chord[i] * tangent[j]
        for step in range(counts[i]):
            t = step / counts[i]
            h00, h10, h01, h11 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t, -2 * t**3 + 3 * t**2, t**3 - t**2
            m = np.eye(4)
            m[:3, :3] = matrix_from_quat(squad(q0, q1, s0, s1, t))
            m[:3, 3] = h00 * p[i] + h10 * m0 + h01 * p[j] + h11 * m1
            frames.append(m)
    if not closed:
        frames.append(cameras.c2w[ring[-1]].copy())
    return np.array(frames)


def flythrough(
    cameras: Cameras,
    n_frames: int,
    up=(0.0, 0.0, 1.0),
    center=None,
    order: str = "auto",
    closed: bool | None = None,
    reference: int = 0,
    aabb=None,
    margin: float = 0.0,
) -> Cameras:
    """A smooth camera path through every camera of `cameras`, about n_frames poses long.

    The cameras are visited in the order of `tour_order(cameras, up, center, order)` (a loop when
    they surround the centre; `closed` overrides whether the tour returns to its start). Every
    camera is a frame of the path exactly (a knot); between knots:

    - positions follow a cubic Hermite spline whose tangent at each knot is the mean of the unit
      chords to its neighbours (a Catmull-Rom spline with chord-length scaling: no overshoot on
      uneven spacing, coincident cameras stay put), scaled by the segment's chord length;
    - rotations follow squad (Shoemake's spherical quadrangle between the key quaternions, with
      slerp's shorter arc), whose tangent is continuous across knots (no kink in the turning,
      unlike slerp; the rate follows each segment's frame count);
    - each segment gets frames in proportion to its length plus its rotation angle times the
      cameras' mean distance from the centre (at least one), so the speed is even.

    A closed path has n_frames frames and does not repeat its first frame (the video loops); an
    open one has n_frames frames and ends on its last camera. n_frames is raised to the number of
    segments (plus one when open) when smaller, so that every camera is a frame.
    Intrinsics (fx, fy, cx, cy, width, height) are those of cameras[reference]; near/far unknown.
    aabb: (2, 3) box: frames whose centre lies inside it (padded by `margin`) are moved back along
    their viewing axis out of it (`push_outside_box`), which can move knots off their camera.
    Poses: camera-to-world, OpenCV axes, like `turntable`.
    """
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    k = len(cameras)
    if k == 0:
        raise ValueError("flythrough needs at least one camera")
    if not -k <= reference < k:
        raise ValueError(f"reference {reference} is not one of the {k} cameras")
    ref = cameras.subset([reference])
    if k == 1:
        c2w = np.repeat(cameras.c2w[:1], n_frames, axis=0)
    else:
        ring, auto_closed = tour_order(cameras, up, center, order)
        closed = (auto_closed if closed is None else bool(closed)) and k > 2
        c2w = _spline_path(cameras, ring, closed, n_frames, center)
    path = Cameras(c2w, ref.fx[0], ref.fy[0], ref.cx[0], ref.cy[0], ref.width[0], ref.height[0])
    if aabb is not None:
        path, _ = push_outside_box(path, aabb, margin)
    return path
