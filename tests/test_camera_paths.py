import numpy as np
import pytest

from rtrf.camera_paths import flythrough, interpolate, look_at, push_outside_box, tour_order, turntable
from rtrf.cameras import Cameras

# Tolerances. The paths are float64 geometry of at most a few hundred operations (rounding ~1e-13),
# so np.allclose's defaults (rtol 1e-5, atol 1e-8), used without arguments below, sit far above the
# rounding and far below any real error (a wrong axis or frame is off by order 1). The ratios of
# step lengths and angles are requirements on smoothness, not measured figures.


def _check_rotations(c2w):
    r = c2w[:, :3, :3]
    # float64 rotations (look-at cross products, or unit quaternions turned back into matrices):
    # orthonormal to a few eps (1e-15); 1e-9 leaves a margin of 1e6
    assert np.allclose(np.einsum("nji,njk->nik", r, r), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(r), 1.0)


@pytest.mark.parametrize("up", [(0, 0, 1), (0, -1, 0), (0.3, 0.2, 0.9)])
def test_turntable_geometry(up):
    center = np.array([0.5, -1.0, 2.0])
    up_u = np.asarray(up, float) / np.linalg.norm(up)
    cams = turntable(center, up, radius=3.0, elevation_deg=25.0, n_frames=12, width=64, height=48, fx=50.0)
    assert len(cams) == 12
    assert np.all(cams.width == 64) and np.all(cams.height == 48)
    assert np.allclose(cams.fy, 50.0) and np.allclose(cams.cx, 32.0) and np.allclose(cams.cy, 24.0)
    off = cams.centers - center
    assert np.allclose(np.linalg.norm(off, axis=1), 3.0)
    elev = np.degrees(np.arcsin(off @ up_u / 3.0))
    assert np.allclose(elev, 25.0)
    # every camera's +z points at the centre
    assert np.allclose(cams.forward, -off / 3.0)
    _check_rotations(cams.c2w)
    y = cams.c2w[:, :3, 1]
    x = cams.c2w[:, :3, 0]
    assert np.all(y @ up_u < -0.5)  # image y (down) points against world up
    # no roll: a dot of float64 unit vectors, ~3 eps, exactly 0 in exact arithmetic
    assert np.allclose(x @ up_u, 0.0, atol=1e-12)
    # evenly spaced azimuths, no repeated frame
    horiz = off - np.outer(off @ up_u, up_u)
    horiz /= np.linalg.norm(horiz, axis=1, keepdims=True)
    cosines = np.sum(horiz * np.roll(horiz, -1, axis=0), axis=1)
    assert np.allclose(cosines, np.cos(np.radians(30.0)))


def test_look_at_and_degenerate_up():
    c2w = look_at([0, 0, 5], [0, 0, 0], [0, 1, 0])
    assert np.allclose(c2w[:3, 2], [0, 0, -1])
    assert np.allclose(c2w[:3, 1], [0, -1, 0])
    assert np.allclose(c2w[:3, 0], [1, 0, 0])  # x = y cross z (right-handed)
    assert np.allclose(c2w[:3, 3], [0, 0, 5])
    with pytest.raises(ValueError):
        look_at([0, 0, 5], [0, 0, 0], [0, 0, 1])


@pytest.mark.parametrize("method", ["catmull_rom", "linear"])
def test_interpolate_passes_through_keys(method):
    keys = turntable([0, 0, 0], [0, 0, 1], 2.0, 10.0, 8, 64, 48, 40.0).subset([0, 1, 2, 3])
    keys.fx[1:] = 99.0  # intrinsics come from the first camera
    m = 5
    path = interpolate(keys, m * (len(keys) - 1) + 1, method=method)
    assert len(path) == 16
    for k in range(len(keys)):
        # a knot: the key itself, through a float64 quaternion round trip (~1e-15)
        assert np.allclose(path.c2w[k * m], keys.c2w[k], atol=1e-9)
    _check_rotations(path.c2w)
    assert np.allclose(path.fx, 40.0)
    # smooth: no jumps bigger than a few times the mean step
    steps = np.linalg.norm(np.diff(path.centers, axis=0), axis=1)
    assert steps.max() < 2.0 * steps.mean()  # a requirement: no step over twice the mean
    # halfway between two keys the rotation is halfway too (slerp)
    mid = path.c2w[m // 2 + 0, :3, 2]
    assert mid @ keys.forward[0] > np.cos(np.radians(45.0)) - 1e-9  # float64 slack on a cosine of ~1: 1e-9 >> eps


def test_interpolate_single_camera():
    key = turntable([0, 0, 0], [0, 0, 1], 2.0, 10.0, 1, 64, 48, 40.0)
    path = interpolate(key, 4)
    assert len(path) == 4 and np.allclose(path.c2w, key.c2w[0])


def test_push_outside_box():
    inside = look_at([0.2, 0.1, 0.0], [2.0, 0.1, 0.0], [0, 0, 1])  # looks along +x from inside
    outside = look_at([0.0, -3.0, 0.0], [0, 0, 0], [0, 0, 1])
    near_edge = look_at([0.0, 0.0, 1.05], [0, 0, 3], [0, 1, 0])  # inside only once the margin pads
    cams = Cameras(np.stack([inside, outside, near_edge]), 50.0, 50.0, 32.0, 24.0, 64, 48)
    aabb = np.array([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
    out, n = push_outside_box(cams, aabb, margin=0.1)
    assert n == 2
    assert np.allclose(out.c2w[1], cams.c2w[1])  # untouched
    assert np.allclose(out.c2w[:, :3, :3], cams.c2w[:, :3, :3])  # rotations kept
    # pushed out 1e-6 of the padded box's diagonal (3.8e-6) beyond the padded face, by design: so 1e-5
    assert out.centers[0][0] == pytest.approx(-1.1, abs=1e-5)  # moved backwards along -x
    assert np.allclose(out.centers[0][1:], [0.1, 0.0])
    assert out.centers[2][2] == pytest.approx(-1.1, abs=1e-5)
    lo, hi = aabb[0] - 0.1, aabb[1] + 0.1
    for c in out.centers:
        assert not (np.all(c > lo) and np.all(c < hi))
    again, n2 = push_outside_box(out, aabb, margin=0.1)
    assert n2 == 0 and np.allclose(again.c2w, out.c2w)


# -- fly-through ---------------------------------------------------------------------------


def _jittered_orbit(n, seed=0, arc_deg=360.0, radius=3.0):
    """n cameras looking at (0, 0, 0.2) from a jittered orbit (azimuth, elevation, distance), shuffled."""
    rng = np.random.default_rng(seed)
    step = arc_deg / n if arc_deg >= 360 else arc_deg / (n - 1)
    az = np.radians(np.arange(n) * step + rng.uniform(-0.2, 0.2, n) * step)
    el = np.radians(25.0 + rng.uniform(-5, 5, n))
    dist = radius * rng.uniform(0.9, 1.1, n)
    target = np.array([0.0, 0.0, 0.2])
    eyes = target + dist[:, None] * np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], 1)
    c2w = np.stack([look_at(e, target, [0, 0, 1]) for e in eyes])
    perm = rng.permutation(n)
    return Cameras(c2w[perm], 50.0 + perm, 51.0, 32.0, 24.0, 64, 48), perm


def _knot_frames(path, keys, tol=1e-6):
    """For each key camera, the index of the path frame equal to it (to tol), asserting one exists.

    A knot is the key itself after a float64 round trip through a quaternion (~1e-15); tol 1e-6
    is loose, and far below the 1e-2 that separates neighbouring frames."""
    out = []
    for i in range(len(keys)):
        err = np.abs(path.c2w - keys.c2w[i]).max(axis=(1, 2))
        assert err.min() < tol, (i, err.min())
        out.append(int(np.argmin(err)))
    return out


def _angle_steps(c2w):
    r = np.einsum("nji,njk->nik", c2w[:-1, :3, :3], c2w[1:, :3, :3])
    return np.degrees(np.arccos(np.clip((np.trace(r, axis1=1, axis2=2) - 1) / 2, -1, 1)))


def test_flythrough_orbit_loop_through_every_camera():
    keys, perm = _jittered_orbit(9)
    path = flythrough(keys, 90, up=(0, 0, 1), reference=2)
    assert len(path) == 90
    _check_rotations(path.c2w)
    knots = _knot_frames(path, keys)
    # a loop in azimuth order (counter-clockwise from above): knots in the order of the orbit
    by_orbit = np.array(knots)[np.argsort(perm)]
    assert np.all(np.diff(np.append(by_orbit, by_orbit[0] + 90) - by_orbit[0]) > 0)
    order, closed = tour_order(keys)
    assert closed and sorted(order) == list(range(9))
    # intrinsics of the reference camera (keys.fx differ per camera)
    assert np.all(path.fx == keys.fx[2]) and np.all(path.width == 64) and np.all(path.height == 48)
    # smooth: steps (wrap-around included) even in length and in rotation, no jump
    loop = np.concatenate([path.c2w, path.c2w[:1]])
    steps = np.linalg.norm(np.diff(loop[:, :3, 3], axis=0), axis=1)
    # requirements on even speed: no step over 1.6x the mean, in length and in angle, and at most
    # 1.6x the circumference per frame of the orbit's largest radius (3 * 1.1 = 3.3)
    assert steps.max() < 1.6 * steps.mean()
    assert steps.max() < 2 * np.pi * 3.3 / 90 * 1.6  # about the orbit's circumference per frame
    ang = _angle_steps(loop)
    assert ang.max() < 1.6 * ang.mean() and ang.max() < 8.0  # 360 / 90 = 4 degrees a frame, twice that at most
    # squad: the rotation speed does not jump at a knot (compare the steps either side)
    for k in knots:
        before, after = ang[(k - 1) % 90], ang[k % 90]
        # a requirement; 1e-9: slack for two equal float64 angles
        assert abs(before - after) < 0.5 * max(before, after) + 1e-9
    # positions stay near the orbit: no overshoot of the spline
    d = np.linalg.norm(path.centers - [0, 0, 0.2], axis=1)
    # the cameras lie within 0.9..1.1 of 3: 5 % more for the spline
    assert d.min() > 0.85 * 3.0 and d.max() < 1.15 * 3.0


def test_flythrough_open_arc_starts_and_ends_on_the_arc_ends():
    keys, perm = _jittered_orbit(6, seed=3, arc_deg=120.0)
    order, closed = tour_order(keys)
    assert not closed
    assert [int(perm[i]) for i in order] == list(range(6))  # along the arc, not across the gap
    path = flythrough(keys, 31)
    assert len(path) == 31
    assert np.allclose(path.c2w[0], keys.c2w[order[0]], atol=1e-6)  # knots: as in _knot_frames
    assert np.allclose(path.c2w[-1], keys.c2w[order[-1]], atol=1e-6)
    _knot_frames(path, keys)
    _check_rotations(path.c2w)
    steps = np.linalg.norm(np.diff(path.centers, axis=0), axis=1)
    assert steps.max() < 2.0 * steps.mean()  # a requirement: no step over twice the mean
    # fewer frames than cameras: raised so that every camera is still a frame
    short = flythrough(keys, 2)
    assert len(short) == 6
    _knot_frames(short, keys)


def test_flythrough_forward_facing_nearest_tour():
    """Cameras on a line looking the same way (no orbit to sort by angle): a nearest-neighbour tour
    from one end to the other, with no jump back and forth."""
    xs = np.array([0.0, 0.4, 0.8, 1.2, 1.6, 2.0])
    c2w = [look_at([x, -5.0, 0.1 * x], [x, 0.0, 0.0], [0, 0, 1]) for x in xs]
    shuffled = [3, 0, 5, 1, 4, 2]
    keys = Cameras(np.stack([c2w[i] for i in shuffled]), 40.0, 40.0, 32.0, 24.0, 64, 48)
    order, closed = tour_order(keys)
    assert not closed
    visited = [shuffled[i] for i in order]
    assert visited in (list(range(6)), list(range(5, -1, -1)))
    path = flythrough(keys, 26)
    _knot_frames(path, keys)
    x = path.centers[:, 0]
    assert np.all(np.diff(x) > 0) or np.all(np.diff(x) < 0)  # monotone: never turns back
    steps = np.linalg.norm(np.diff(path.centers, axis=0), axis=1)
    assert steps.max() < 1.5 * steps.mean()  # a requirement: even cameras on a line give even steps


def test_flythrough_pushes_cameras_out_of_the_box():
    """Two cameras either side of the box, visited in the given order: the straight segment between
    them crosses the box; with `aabb` every frame inside it is moved back out along its view axis."""
    a = look_at([-3.0, 0.0, 0.0], [0, 0, 0], [0, 0, 1])
    b = look_at([3.0, 0.5, 0.0], [0, 0.5, 0], [0, 0, 1])
    keys = Cameras(np.stack([a, b]), 40.0, 40.0, 32.0, 24.0, 64, 48)
    aabb = np.array([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])

    def inside(cams):
        return np.all((cams.centers > aabb[0]) & (cams.centers < aabb[1]), axis=1)

    free = flythrough(keys, 21, order="given")
    assert inside(free).any()
    pushed = flythrough(keys, 21, order="given", aabb=aabb)
    assert not inside(pushed).any()
    # rotations kept (rtol 1e-7: copied, not recomputed)
    np.testing.assert_allclose(pushed.c2w[:, :3, :3], free.c2w[:, :3, :3])
    assert np.allclose(pushed.c2w[~inside(free)], free.c2w[~inside(free)])  # the rest untouched
    assert np.allclose(pushed.c2w[0], a) and np.allclose(pushed.c2w[-1], b)


def test_flythrough_single_and_coincident_cameras():
    key = turntable([0, 0, 0], [0, 0, 1], 2.0, 10.0, 1, 64, 48, 40.0)
    path = flythrough(key, 5)
    assert len(path) == 5 and np.allclose(path.c2w, key.c2w[0])
    # two cameras at one place looking different ways: the path turns on the spot
    turned = look_at([0, -2, 0], [1, 0, 0], [0, 0, 1])
    keys = Cameras(np.stack([key.c2w[0], turned]), 40.0, 40.0, 32.0, 24.0, 64, 48)
    keys.c2w[1, :3, 3] = keys.c2w[0, :3, 3]
    path = flythrough(keys, 9, order="given")
    assert np.allclose(path.centers, keys.centers[0])
    _check_rotations(path.c2w)
    _knot_frames(path, keys)
    with pytest.raises(ValueError):
        flythrough(keys, 0)
    with pytest.raises(ValueError):
        flythrough(keys, 5, order="zigzag")
