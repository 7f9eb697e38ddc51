"""The scene frame (pipeline/stages/frame.py): up vector and its sign, per-camera near/far, and the
cameras' bounds through the similarity transform."""

from __future__ import annotations

import numpy as np
import torch

from examples.procedural import orbit_cameras
from pipeline.stages.frame import camera_bounds, estimate_up
from rtrf.cameras import Cameras
from rtrf.sampling import ray_aabb


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """The angle between two vectors, degrees: atan2(|a x b|, a . b), accurate to a few eps at every
    angle. (An arccos of the cosine carries sqrt(2 eps) = 2.1e-8 rad = 1.2e-6 degrees near 0, above
    the 1e-6 degrees the upright cases below allow.)"""
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), a @ b)))


def _roll(cams: Cameras, degrees: np.ndarray) -> Cameras:
    """Each camera rolled about its own optical axis."""
    c2w = cams.c2w.copy()
    for i, a in enumerate(np.radians(degrees)):
        r = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        c2w[i, :3, :3] = c2w[i, :3, :3] @ r
    return Cameras(c2w, cams.fx, cams.fy, cams.cx, cams.cy, cams.width, cams.height)


def test_up_of_an_upright_orbit_is_z():
    """Upright cameras on a 120 degree arc: up within 1e-6 degrees of +z, no note."""
    up, notes = estimate_up(orbit_cameras(8, 320, 240, arc_deg=120.0))
    assert _angle_deg(up, np.array([0, 0, 1.0])) < 1e-6 and notes == []  # float64 up of exact axes: ~1e-13 degrees


def test_half_upside_down_cameras_take_the_sign_from_the_points():
    """Every other camera upside down (rolled 180 degrees): the x axes still lie level, so the axis
    is right, but the mean camera y says nothing about the sign; the sparse points (below the
    cameras) decide, and a note says so."""
    cams = orbit_cameras(12, 320, 240, jitter_seed=3)
    rolled = _roll(cams, np.where(np.arange(12) % 2, 180.0, 0.0))
    points = np.random.default_rng(0).uniform(-0.5, 0.5, (500, 3))  # the object, below the cameras
    up, notes = estimate_up(rolled, points)
    assert _angle_deg(up, np.array([0, 0, 1.0])) < 1.0  # jittered cameras: a degree, a requirement
    assert any("sparse points" in n for n in notes)
    down, _ = estimate_up(rolled, points + [0, 0, 5.0])  # points above every camera: the other sign
    assert _angle_deg(down, np.array([0, 0, -1.0])) < 1.0


def test_cameras_and_points_disagreeing_is_noted():
    """Upright cameras that look up at points above them: the cameras' sign is kept, with a note."""
    cams = orbit_cameras(8, 320, 240, elevation_deg=-20.0)
    points = np.random.default_rng(0).uniform(-0.5, 0.5, (500, 3)) + [0, 0, 3.0]
    up, notes = estimate_up(cams, points)
    assert _angle_deg(up, np.array([0, 0, 1.0])) < 1e-6
    assert any("disagree" in n for n in notes)


def test_camera_bounds_bracket_the_points_and_follow_the_similarity():
    """near < every point depth < far for points in front of each camera (up to the percentiles);
    a camera that sees no points keeps 0 / inf; scaling the world by 3 scales near and far by 3."""
    cams = orbit_cameras(6, 320, 240, radius=4.0)
    points = np.random.default_rng(1).uniform(-1.0, 1.0, (2000, 3))
    near, far = camera_bounds(cams, points)
    # the points fill [-1, 1]^3: the nearest lies within the ball of radius sqrt(3) about the centre 4 away
    assert np.all(near > 0) and np.all(near < 4.0 - np.sqrt(3)) and np.all(far > 4.0 + 1.0)
    away = cams.subset([0]).transformed(np.diag([1.0, 1.0, 1.0, 1.0]))
    away.c2w[0, :3, 2] *= -1  # looking away from every point
    away.c2w[0, :3, 0] *= -1
    n0, f0 = camera_bounds(away, points)
    assert n0[0] == 0.0 and np.isinf(f0[0])
    t = np.diag([3.0, 3.0, 3.0, 1.0])
    scaled = cams.with_bounds(near, far).transformed(t)
    assert np.allclose(scaled.near, 3 * near) and np.allclose(scaled.far, 3 * far)  # float64 x 3: defaults
    back = Cameras.from_dicts(scaled.to_dicts())
    assert np.allclose(back.near, scaled.near) and np.allclose(back.far, scaled.far)
    assert np.all(Cameras.from_dicts(cams.to_dicts()).far == np.inf)


def test_extreme_per_ray_near_far_clip_the_box_interval():
    """ray_aabb with per-ray near/far tensors: the interval is the box's cut to [near, far]; a far
    before the box entry leaves the ray without samples (hit False, t_far == t_near)."""
    aabb = torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
    o = torch.tensor([[0.0, 0.0, -5.0]]).repeat(3, 1)
    d = torch.tensor([[0.0, 0.0, 1.0]]).repeat(3, 1)
    near = torch.tensor([0.0, 4.5, 0.0])
    far = torch.tensor([float("inf"), 5.5, 3.0])
    t0, t1, hit = ray_aabb(o, d, aabb, near, far)
    # axis-aligned, exact in float32: the defaults (rtol 1e-5) hold with room
    assert torch.allclose(t0[:2], torch.tensor([4.0, 4.5])) and torch.allclose(t1[:2], torch.tensor([6.0, 5.5]))
    assert hit.tolist() == [True, True, False] and t1[2] == t0[2]


def test_project_puts_points_on_the_pixels_their_rays_came_from():
    """Cameras.project inverts Cameras.rays: a point along the ray through pixel (u, v) at any
    distance projects to that pixel's centre, at the depth of the point along the viewing axis;
    a point behind the camera has z < 0."""
    from rtrf.camera_paths import look_at

    cams = Cameras(look_at((2.0, -1.0, 1.5), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0))[None], 30.0, 25.0, 7.5, 5.0, 15, 10)
    o, d = (t.double().numpy() for t in cams.rays(0))
    pts = o + d * np.linspace(0.5, 4.0, len(d))[:, None]
    u, v, z = cams.project(0, pts)
    grid_v, grid_u = np.meshgrid(np.arange(10) + 0.5, np.arange(15) + 0.5, indexing="ij")
    # the rays are float32: directions off by ~6e-8 relative, so a pixel offset of 6e-8 x focal 30 =
    # 2e-6 px per unit of direction; 1e-4 px. The centre (2, -1, 1.5) is exact in float32, so z is a
    # float64 dot product of exact inputs: 1e-9
    np.testing.assert_allclose(u, grid_u.ravel(), atol=1e-4)
    np.testing.assert_allclose(v, grid_v.ravel(), atol=1e-4)
    np.testing.assert_allclose(z, (pts - o) @ cams.forward[0], atol=1e-9)
    assert cams.project(0, o[:1] - cams.forward[:1])[2][0] < 0
