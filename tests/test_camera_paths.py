import numpy as np
import pytest

from rtrf.camera_paths import interpolate, look_at, push_outside_box, turntable
from rtrf.cameras import Cameras


def _check_rotations(c2w):
    r = c2w[:, :3, :3]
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
    assert np.allclose(x @ up_u, 0.0, atol=1e-12)  # no roll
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
        assert np.allclose(path.c2w[k * m], keys.c2w[k], atol=1e-9)
    _check_rotations(path.c2w)
    assert np.allclose(path.fx, 40.0)
    # smooth: no jumps bigger than a few times the mean step
    steps = np.linalg.norm(np.diff(path.centers, axis=0), axis=1)
    assert steps.max() < 2.0 * steps.mean()
    # halfway between two keys the rotation is halfway too (slerp)
    mid = path.c2w[m // 2 + 0, :3, 2]
    assert mid @ keys.forward[0] > np.cos(np.radians(45.0)) - 1e-9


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
    assert out.centers[0][0] == pytest.approx(-1.1, abs=1e-5)  # moved backwards along -x
    assert np.allclose(out.centers[0][1:], [0.1, 0.0])
    assert out.centers[2][2] == pytest.approx(-1.1, abs=1e-5)
    lo, hi = aabb[0] - 0.1, aabb[1] + 0.1
    for c in out.centers:
        assert not (np.all(c > lo) and np.all(c < hi))
    again, n2 = push_outside_box(out, aabb, margin=0.1)
    assert n2 == 0 and np.allclose(again.c2w, out.c2w)
