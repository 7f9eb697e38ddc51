"""The procedural capture: renderer, ground truth and the layouts written from it."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh
from PIL import Image

from examples import procedural as P
from rtrf.cameras import OPENGL_TO_OPENCV, Cameras, load_cameras_json

# Tolerances. Cameras and meshes are float64 geometry of a few dozen operations (rounding ~1e-15):
# 1e-12 on lengths, rotations and unit vectors, 1e-9 on lengths or degrees after arcsin / arctan2 of
# well-conditioned arguments or a JSON round trip; np.allclose's defaults (rtol 1e-7 for
# assert_allclose) where a value is copied. The renderer computes in float64 and stores float32:
# half an ulp is 6e-8 relative, so rel 1e-6 on depths and atol 1e-5 (1e-6) on colours in [0, 1].


def _camera(c2w: np.ndarray, width: int, height: int, focal: float) -> Cameras:
    return Cameras(c2w, focal, focal, width / 2.0, height / 2.0, width, height)


def _pixel_rays(cams: Cameras, i: int = 0) -> np.ndarray:
    """(H, W, 3) world directions through pixel centres with camera-z component 1."""
    w, h = int(cams.width[i]), int(cams.height[i])
    v, u = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
    d = np.stack([(u - cams.cx[i]) / cams.fx[i], (v - cams.cy[i]) / cams.fy[i], np.ones_like(u)], -1)
    return d @ cams.c2w[i, :3, :3].T


def test_top_down_depth_and_colour_are_exact():
    h, x0, y0 = 1.3, 0.07, -0.11
    # looking straight down: x -> +x, y (down in the image) -> -y, z -> -z
    c2w = np.eye(4)
    c2w[:3, :3] = np.diag([1.0, -1.0, -1.0])
    c2w[:3, 3] = [x0, y0, h]
    cams = _camera(c2w, 31, 21, 30.0)  # odd size: pixel (15, 10) is centred on the axis
    rgbs, depths = P.render(cams, supersample=1)
    rgb, depth = rgbs[0], depths[0]
    assert rgb.shape == (21, 31, 3) and rgb.dtype == np.float32
    assert depth.shape == (21, 31) and depth.dtype == np.float32
    assert depth[10, 15] == pytest.approx(h, rel=1e-6)  # float32 storage: 6e-8 relative
    np.testing.assert_allclose(rgb[10, 15], P.texture_rgb(np.array([[x0, y0, 0.0]]))[0], atol=1e-5)
    # every pixel sees the slab top (depth h) or something standing on it (nearer)
    assert np.isfinite(depth).all() and (depth <= h * (1 + 1e-6)).all()
    floor = np.abs(depth - h) < 1e-6 * h
    assert floor.mean() > 0.5  # most of a top-down view is the slab: the scene's objects cover less
    points = (cams.c2w[0, :3, 3] + h * _pixel_rays(cams))[floor]
    np.testing.assert_allclose(points[:, 2], 0.0, atol=1e-9)
    np.testing.assert_allclose(rgb[floor], P.texture_rgb(points), atol=1e-5)


def test_texture_is_a_deterministic_solid_texture():
    rng = np.random.default_rng(1)
    p = rng.uniform(-1.3, 1.3, (5000, 3))
    c = P.texture_rgb(p)
    assert c.shape == (5000, 3) and c.min() >= 0.0 and c.max() <= 1.0
    np.testing.assert_array_equal(c, P.texture_rgb(p.copy()))
    assert c.std(axis=0).min() > 0.15  # strong contrast in every channel (a requirement on the texture)
    # fine detail: points 0.02 apart already differ noticeably on average
    assert np.abs(P.texture_rgb(p + [0.02, 0.0, 0.0]) - c).mean() > 0.05  # a requirement: 13 grey levels


def test_rays_that_miss_get_sky_and_infinite_depth():
    # outside the scene, looking away from it and upwards
    centre = np.array([4.0, 0.5, 1.0])
    fwd = np.array([1.0, 0.2, 0.4]) / np.linalg.norm([1.0, 0.2, 0.4])
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = right, np.cross(fwd, right), fwd, centre
    cams = _camera(c2w, 24, 16, 20.0)
    rgbs, depths = P.render(cams, supersample=1)
    assert np.isinf(depths[0]).all()
    dirs = _pixel_rays(cams).reshape(-1, 3)
    np.testing.assert_allclose(rgbs[0].reshape(-1, 3), P.sky_rgb(dirs), atol=1e-6)
    # the sky depends on the direction only
    t, rgb = P.cast_rays(centre + [50.0, -20.0, 3.0], dirs)
    assert np.isinf(t).all()
    np.testing.assert_allclose(rgb, P.sky_rgb(dirs), atol=1e-12)  # float64 both, the same formula
    t2, rgb2 = P.cast_rays(np.broadcast_to(centre, dirs.shape), dirs)  # one origin per ray
    assert np.isinf(t2).all()
    np.testing.assert_allclose(rgb2, rgbs[0].reshape(-1, 3), atol=1e-6)
    # the sky is smooth: low texture
    assert np.abs(np.diff(rgbs[0], axis=1)).max() < 0.02  # a requirement: under 5 grey levels a pixel


def test_orbit_rings_split_the_views_and_interleave():
    """Elevations (30, -20) on 7 views: a ring of 4 at 30 degrees, then one of 3 at -20 degrees, its
    azimuths turned by half its step (60 degrees), all at the same distance."""
    cams = P.orbit_cameras(7, 200, 150, radius=3.0, elevation_deg=[30.0, -20.0])
    off = cams.centers - P.LOOK_AT
    np.testing.assert_allclose(np.linalg.norm(off, axis=1), 3.0, rtol=1e-12)
    np.testing.assert_allclose(np.degrees(np.arcsin(off[:, 2] / 3.0)), [30.0] * 4 + [-20.0] * 3, atol=1e-9)
    az = np.degrees(np.arctan2(off[:, 1], off[:, 0])) % 360
    np.testing.assert_allclose(az, [0, 90, 180, 270, 60, 180, 300], atol=1e-9)


def test_orbit_cameras_geometry():
    n, radius, elev, scale = 12, 3.0, 30.0, 2.0
    cams = P.orbit_cameras(n, 200, 150, radius=radius, elevation_deg=elev, scale=scale)
    target = P.LOOK_AT * scale
    assert len(cams) == n
    off = cams.centers - target
    np.testing.assert_allclose(np.linalg.norm(off, axis=1), radius * scale, rtol=1e-12)
    np.testing.assert_allclose(np.degrees(np.arcsin(off[:, 2] / (radius * scale))), elev, atol=1e-9)
    az = np.degrees(np.arctan2(off[:, 1], off[:, 0])) % 360
    np.testing.assert_allclose(np.sort(az), np.arange(n) * 360.0 / n, atol=1e-9)
    np.testing.assert_allclose(cams.forward, -off / np.linalg.norm(off, axis=1, keepdims=True), atol=1e-12)
    rot = cams.c2w[:, :3, :3]
    np.testing.assert_allclose(np.einsum("nji,njk->nik", rot, rot), np.broadcast_to(np.eye(3), (n, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    np.testing.assert_allclose(rot[:, 2, 0], 0.0, atol=1e-12)  # image x is horizontal (no roll)
    assert (rot[:, 2, 1] < 0).all()  # image y points down in the world
    np.testing.assert_array_equal(cams.c2w[:, 3], np.broadcast_to([0.0, 0.0, 0.0, 1.0], (n, 4)))
    np.testing.assert_allclose(cams.fx, 1.2 * 200)
    np.testing.assert_allclose(cams.fy, 1.2 * 200)
    np.testing.assert_allclose(cams.cx, 100.0)
    np.testing.assert_allclose(cams.cy, 75.0)
    # a partial arc runs from 0 to arc_deg inclusive
    arc = P.orbit_cameras(5, 40, 30, arc_deg=90.0)
    off = arc.centers - P.LOOK_AT
    np.testing.assert_allclose(np.degrees(np.arctan2(off[:, 1], off[:, 0])), [0, 22.5, 45, 67.5, 90], atol=1e-9)
    # jitter: deterministic, small, and off only when the seed is 0
    a = P.orbit_cameras(8, 40, 30, jitter_seed=3)
    b = P.orbit_cameras(8, 40, 30, jitter_seed=3)
    plain = P.orbit_cameras(8, 40, 30)
    np.testing.assert_array_equal(a.c2w, b.c2w)
    moved = np.linalg.norm(a.centers - plain.centers, axis=1)
    assert (moved > 0).all() and (moved < 0.6).all()  # jitter: a fifth of the radius 3 at most
    np.testing.assert_allclose(
        a.forward, -(a.centers - P.LOOK_AT) / np.linalg.norm(a.centers - P.LOOK_AT, axis=1, keepdims=True), atol=1e-12
    )


def test_true_mesh_is_the_closed_union_surface():
    mesh = P.true_mesh()
    assert mesh.is_watertight and mesh.is_winding_consistent
    np.testing.assert_allclose(mesh.bounds, P.SCENE_BOUNDS, atol=1e-12)
    # analytic volume of the union (the cylinder and the sphere cap are slightly smaller as polygons)
    sphere_cap_h = P._SPHERE.radius + P._SPHERE.center[2]
    volume = (
        2.4 * 2.4 * 0.1
        + 0.48 * 0.48 * 0.6
        + math.pi * 0.24**2 * 0.75
        + 0.6 * 0.36 * 0.4
        + math.pi * sphere_cap_h**2 * (3 * P._SPHERE.radius - sphere_cap_h) / 3
    )
    # 128 segments around: an inscribed polygon falls short of a curved solid's cross-section by
    # (2 pi / 128)^2 / 6 = 4e-4 of it, and the curved solids are part of the total: below 1e-3
    assert mesh.volume == pytest.approx(volume, rel=1e-3)
    assert mesh.volume < volume
    # max_edge, + float64 slack
    assert np.sqrt((np.diff(mesh.vertices[mesh.edges_unique], axis=1) ** 2).sum(-1)).max() <= 0.05 + 1e-12
    colours = mesh.visual.vertex_colors
    np.testing.assert_array_equal(colours[:, :3], P.to_uint8(P.texture_rgb(mesh.vertices)))
    # sphere vertices lie on the sphere
    c, r = np.array(P._SPHERE.center), P._SPHERE.radius
    # selects the sphere's vertices: its chord error is below 1e-4 (true_mesh), the other solids are
    # order 0.1 away
    on_sphere = np.abs(np.linalg.norm(mesh.vertices - c, axis=1) - r) < 1e-3
    assert on_sphere.sum() > 1000
    assert (mesh.vertices[on_sphere, 2] >= -1e-12).all()


def test_mesh_and_renderer_agree():
    cams = P.orbit_cameras(8, 160, 120).subset([1])
    _, depths = P.render(cams, supersample=1)
    depth = depths[0]
    verts = P.true_mesh().vertices
    w2c = np.linalg.inv(cams.c2w[0])
    cam = verts @ w2c[:3, :3].T + w2c[:3, 3]
    u = cams.fx[0] * cam[:, 0] / cam[:, 2] + cams.cx[0]
    v = cams.fy[0] * cam[:, 1] / cam[:, 2] + cams.cy[0]
    inside = (cam[:, 2] > 0) & (u >= 0) & (u < 160) & (v >= 0) & (v < 120)
    verts, cam, u, v = verts[inside], cam[inside], u[inside], v[inside]
    # the exact ray through each vertex: hits at t = 1 if the vertex is visible, before it if
    # hidden; never beyond it (that would put the vertex outside the rendered solids)
    centre = cams.centers[0]
    t, _ = P.cast_rays(centre, verts - centre)
    # the vertices lie on the analytic solids: a float64 ray-surface solve gives t = 1 to ~1e-12, so 1e-6;
    # a vertex on a solid's rim, where rays graze (a quadratic solved at conditioning 1 / angle), may
    # land past it: 0.2 % allowed. A quarter visible: a view sees about half of a convex scene
    assert np.mean(t <= 1 + 1e-6) > 0.998
    visible = np.abs(t - 1) < 1e-6
    assert visible.mean() > 0.25
    # visible vertices land on pixels whose rendered depth is the vertex depth
    px = np.floor(u[visible]).astype(int), np.floor(v[visible]).astype(int)
    rendered = depth[px[1], px[0]]
    # the pixel centre's depth is not the vertex's: half a pixel (3 / 192 / 2 world units at distance 3)
    # on a surface at 60 degrees changes the depth by 0.5 %; 1 % on 95 % of them
    assert np.mean(np.abs(rendered / cam[visible, 2] - 1) < 0.01) > 0.95


def test_make_capture_photos(tmp_path):
    out = P.make_capture(tmp_path / "cap", n_views=8, width=160, height=120)
    assert out == tmp_path / "cap"
    names, cams, data = load_cameras_json(out / "ground_truth" / "cameras.json")
    assert names == [f"view_{i:03d}" for i in range(8)]
    assert len(cams) == 8 and (cams.width == 160).all() and (cams.height == 120).all()
    assert [f["file"] for f in data["frames"]] == [f"images/{n}.jpg" for n in names]
    assert data["scale"] == 1.0 and data["up"] == [0, 0, 1] and data["scene"] == "procedural-v1"
    expected = P.orbit_cameras(8, 160, 120)
    np.testing.assert_allclose(cams.c2w, expected.c2w, atol=1e-12)
    rgbs, _ = P.render(expected.subset([0, 5]))
    for k, i in enumerate([0, 5]):
        img = np.asarray(Image.open(out / "images" / f"view_{i:03d}.jpg"))
        assert img.shape == (120, 160, 3) and img.dtype == np.uint8
        # the JPEG is the render: quality 95 on a textured image errs by a few grey levels on average,
        # and 8-bit rounding by 0.5 / 255; 0.03 is 7.6 levels
        assert np.abs(img / 255.0 - rgbs[k]).mean() < 0.03
    assert len(list((out / "images").glob("*.jpg"))) == 8
    mesh = trimesh.load(out / "ground_truth" / "mesh.ply", process=False)
    ref = P.true_mesh()
    assert len(mesh.vertices) == len(ref.vertices) and len(mesh.faces) == len(ref.faces)
    np.testing.assert_array_equal(mesh.visual.vertex_colors, ref.visual.vertex_colors)
    assert (out / "ground_truth" / "mesh.ply").read_bytes().startswith(b"ply\nformat binary")
    assert "procedural" in (out / "README.txt").read_text()


def test_make_capture_blender(tmp_path):
    out = P.make_capture(tmp_path / "nerf", n_views=8, width=80, height=60, layout="blender")
    cams = P.orbit_cameras(8, 80, 60)
    views = list(P.render_views(cams))
    seen = {}
    for split in ("train", "val", "test"):
        meta = json.loads((out / f"transforms_{split}.json").read_text())
        fx = 0.5 * 80 / math.tan(0.5 * meta["camera_angle_x"])
        assert fx == pytest.approx(cams.fx[0], rel=1e-12)  # tan(atan(x)) in float64: a few eps
        assert len(meta["frames"]) == len(P.blender_split(8)[split]) > 0
        for k, frame in enumerate(meta["frames"]):
            assert frame["file_path"] == f"./{split}/r_{k}"
            i = P.blender_split(8)[split][k]
            seen[i] = True
            c2w = np.array(frame["transform_matrix"]) @ OPENGL_TO_OPENCV
            np.testing.assert_allclose(c2w, cams.c2w[i], atol=1e-9)
            png = Image.open(out / (frame["file_path"][2:] + ".png"))
            assert png.mode == "RGBA" and png.size == (80, 60)
            rgba = np.asarray(png)
            np.testing.assert_array_equal(rgba[..., 3], P.to_uint8(views[i].alpha))
            background = views[i].alpha == 0
            assert background.any() and (rgba[..., 3][background] == 0).all()
            assert (rgba[..., 3] == 255).mean() > 0.2  # the scene fills a fifth of the frame at least
    assert sorted(seen) == list(range(8))
    names, gt, data = load_cameras_json(out / "ground_truth" / "cameras.json")
    np.testing.assert_allclose(gt.c2w, cams.c2w, atol=1e-12)
    assert all((out / f["file"]).exists() for f in data["frames"])


@pytest.mark.parametrize("scale", [1e-3, 1e3])
def test_scale_multiplies_lengths_only(scale):
    ref = P.orbit_cameras(3, 64, 48)
    cams = P.orbit_cameras(3, 64, 48, scale=scale)
    np.testing.assert_allclose(cams.centers, ref.centers * scale, rtol=1e-12)
    np.testing.assert_allclose(cams.c2w[:, :3, :3], ref.c2w[:, :3, :3], atol=1e-12)
    rgb0, depth0 = P.render(ref)
    rgb1, depth1 = P.render(cams, scale=scale)
    for a, b, da, db in zip(rgb0, rgb1, depth0, depth1):
        # float32 colours of float64 hits that differ by ~1e-13 relative: 1e-4 only loose slack for a
        # texture of steep slope; depths: two float32 roundings (1.2e-7 relative), so rtol 1e-6
        np.testing.assert_allclose(b, a, atol=1e-4)
        np.testing.assert_array_equal(np.isfinite(db), np.isfinite(da))
        finite = np.isfinite(da)
        np.testing.assert_allclose(db[finite] / scale, da[finite], rtol=1e-6)
    p = np.random.default_rng(0).uniform(-1, 1, (100, 3))
    np.testing.assert_allclose(P.texture_rgb(p * scale, scale), P.texture_rgb(p), atol=1e-12)
    np.testing.assert_allclose(P.true_mesh(scale).vertices, P.true_mesh().vertices * scale, rtol=1e-12)


def test_command_line(tmp_path):
    P.main([str(tmp_path / "c"), "--views", "3", "--width", "40", "--height", "30", "--layout", "photos"])
    assert len(list((tmp_path / "c" / "images").glob("view_*.jpg"))) == 3
    assert (tmp_path / "c" / "ground_truth" / "cameras.json").exists()


def test_command_line_radius_puts_the_cameras_inside_the_scene(tmp_path):
    """--radius 1.3: every camera at 1.3 from the look-at point (the ground truth's c2w, float64
    through JSON: ~1e-15, bound 1e-9), inside the scene: within its radius of the z axis and between
    the slab and the tallest primitive."""
    from rtrf.cameras import load_cameras_json

    P.main(
        [str(tmp_path / "c"), "--views", "4", "--width", "40", "--height", "30", "--radius", "1.3", "--elevation", "20"]
    )
    _, cams, _ = load_cameras_json(tmp_path / "c" / "ground_truth" / "cameras.json")
    centres = cams.c2w[:, :3, 3]
    assert np.abs(np.linalg.norm(centres - P.LOOK_AT, axis=1) - 1.3).max() < 1e-9
    assert (np.linalg.norm(centres[:, :2], axis=1) < P.SCENE_RADIUS).all()
    assert ((centres[:, 2] > P.SCENE_BOUNDS[0, 2]) & (centres[:, 2] < P.SCENE_BOUNDS[1, 2])).all()
