"""The fresh benchmark scenes (examples/fresh_scenes.py): the NeRF-synthetic dataset they write,
read back by the pipeline's own reader, and the geometry their images must show.

Image bounds are derived from the parts: every part holds a ball of known radius about each
point of a known set (a tube about its centre line, a shell about its middle surface, a ball about
its centre), so a ray passing close enough to one of those points must hit; a tube's surface lies
within its radius of the centre line, so nothing else may be covered.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from PIL import Image

from examples import fresh_scenes as F
from pipeline.formats import detect_format, load_posed
from rtrf.cameras import Cameras

# Tolerances: cameras are float64 geometry of a few dozen operations (rounding ~1e-15), so 1e-12
# on positions and directions, 1e-9 after a JSON round trip and an arctan.
FEW = {"train": 4, "val": 1, "test": 2}
SUB = math.sqrt(2.0) * 0.25
"""Distance (pixels) from a pixel's centre to each of its 2x2 subsample centres."""
FAR_SUB = math.sqrt(2.0) * 0.75
"""Largest distance (pixels) from a point of a pixel to one of its subsample centres."""
JACOBIAN = math.sqrt(1.0 + 2.0 * math.tan(0.5 * F.CAMERA_ANGLE_X) ** 2)
"""Norm of the projection's Jacobian times z / f, for points seen inside a square image: the
matrix (f / z) [[1, 0, -x], [0, 1, -y]] has norm (f / z) sqrt(1 + x^2 + y^2), |x|, |y| <= tan(fov / 2)."""
MARGIN = 1e-3
"""Depth (scene units) a ray must reach inside a part to count as certain to hit: ten times the
tracer's stopping distance, far below a pixel (0.007 units at 400 pixels, 4 units away)."""


def _alpha(path) -> np.ndarray:
    return np.asarray(Image.open(path))[..., 3].astype(np.float64) / 255.0


def _core(shape, spacing: float) -> np.ndarray:
    """(M, 3) points at most `spacing` apart along a tube's centre line (circle or segment)."""
    if isinstance(shape, F.Torus):
        n = math.ceil(2 * math.pi * shape.major / spacing)
        e1, e2, _ = F._frame(shape.axis)
        phi = np.arange(n) * (2 * math.pi / n)
        return np.asarray(shape.centre) + shape.major * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
    n = math.ceil(np.linalg.norm(np.subtract(shape.b, shape.a)) / spacing) + 1
    s = np.linspace(0.0, 1.0, n)[:, None]
    return np.asarray(shape.a) * (1 - s) + np.asarray(shape.b) * s


def _inner_balls(shape, spacing: float) -> tuple[np.ndarray, float]:
    """(M, 3) points and a radius: the ball of that radius about each point lies inside the part
    (none for the foot disc, which the bounds do not need)."""
    if isinstance(shape, (F.Torus, F.Rod)):
        return _core(shape, spacing), shape.tube if isinstance(shape, F.Torus) else shape.radius
    if isinstance(shape, F.Ball):
        return np.asarray(shape.centre)[None], shape.radius
    if isinstance(shape, F.Shell):  # Fibonacci points on the middle sphere, below the rim
        n = math.ceil(4 * math.pi * shape.radius**2 / spacing**2)
        z = 1.0 - (2.0 * np.arange(n) + 1.0) / n
        phi = np.arange(n) * math.pi * (3.0 - math.sqrt(5.0))
        p = shape.radius * np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], 1)
        return p[p[:, 2] <= shape.rim] + [0.0, 0.0, shape.centre_z], shape.half_thick
    return np.zeros((0, 3)), 0.0


def _project(cams: Cameras, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel positions (M, 2) (x right, y down, pixel centres at +0.5) and depths (M,) in camera 0."""
    w2c = np.linalg.inv(cams.c2w[0])
    p = points @ w2c[:3, :3].T + w2c[:3, 3]
    uv = np.stack([cams.fx[0] * p[:, 0] / p[:, 2] + cams.cx[0], cams.fy[0] * p[:, 1] / p[:, 2] + cams.cy[0]], 1)
    return uv, p[:, 2]


def _mark(mask: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> None:
    """Set the grid points (index coordinates: column x, row y) of `mask` (H, W) within radii (M,)
    of centres (M, 2)."""
    k = int(np.ceil(radii.max())) + 1
    off = np.arange(-k, k + 1)
    base = np.round(centres).astype(int)
    shape = (len(centres), len(off), len(off))
    gx = np.broadcast_to(base[:, 0, None, None] + off[None, None, :], shape)
    gy = np.broadcast_to(base[:, 1, None, None] + off[None, :, None], shape)
    near = (gx - centres[:, 0, None, None]) ** 2 + (gy - centres[:, 1, None, None]) ** 2 <= radii[:, None, None] ** 2
    ok = near & (gx >= 0) & (gx < mask.shape[1]) & (gy >= 0) & (gy < mask.shape[0])
    mask[gy[ok], gx[ok]] = True


def _certain_coverage(parts, cams: Cameras) -> float:
    """Fraction of camera 0's 2x2 subsample rays that must hit. The subsample ray through image
    point q passes within |q - pi(c)| z / f of a point c at depth z (their offset at that depth),
    so inside the ball of radius rr about c when |q - pi(c)| < (rr - MARGIN) f / z."""
    w, h, f = int(cams.width[0]), int(cams.height[0]), float(cams.fx[0])
    hits = np.zeros((2 * h, 2 * w), bool)  # subsample (k + 0.5) / 2 pixels has index k
    for part in parts:
        points, rr = _inner_balls(part.shape, 0.02)
        if len(points):
            uv, z = _project(cams, points)
            _mark(hits, 2.0 * uv - 0.5, 2.0 * (rr - MARGIN) * f / z)
    return float(hits.mean())


@pytest.fixture(scope="module", params=sorted(F.SCENES))
def small(request, tmp_path_factory):
    """Each scene at 48x48 pixels with a few views per split."""
    out = tmp_path_factory.mktemp(request.param)
    return request.param, F.make_scene(out, request.param, 48, 48, seed=3, views=FEW)


def test_dataset_loads_through_the_ingest_reader(small):
    """detect_format and load_posed (what the ingest stage calls) read the folder as Blender data
    with the cameras it was rendered from."""
    _, out = small
    assert detect_format(out) == "blender"
    ds = load_posed(out)
    assert [ds.split.count(s) for s in FEW] == list(FEW.values())
    assert ds.background == "white"
    truth, _ = F.split_cameras(FEW, 48, 48, seed=3)
    np.testing.assert_allclose(ds.cameras.c2w, truth.c2w, atol=1e-12)
    np.testing.assert_allclose(ds.cameras.fx, truth.fx, rtol=1e-9)
    meta = json.loads((out / "transforms_train.json").read_text())
    assert meta["camera_angle_x"] == pytest.approx(F.CAMERA_ANGLE_X, abs=1e-9)
    for f in ds.files:
        with Image.open(f) as im:
            assert im.mode == "RGBA" and im.size == (48, 48)


def test_every_camera_sees_the_whole_object(small):
    """No coverage on the border rows and columns (check_in_view keeps the bounding sphere a pixel
    inside), and coverage between what the geometry allows: at most the projected bounding disc
    plus one pixel of anti-aliasing all round, at least the subsample rays that must hit
    (_certain_coverage), less the 8-bit rounding of alpha (half of 1 / 255 per pixel)."""
    name, out = small
    ds = load_posed(out)
    f = float(ds.cameras.fx[0])
    reach = f * math.tan(math.asin(F.scene_radius(F.SCENES[name]) / F.CAMERA_RADIUS))
    for i, path in enumerate(ds.files):
        a = _alpha(path)
        assert a[0].max() == a[-1].max() == a[:, 0].max() == a[:, -1].max() == 0.0, path
        assert a.mean() <= math.pi * (reach + 1.0) ** 2 / a.size, path
        lower = _certain_coverage(F.SCENES[name], ds.cameras.subset([i]))
        assert lower > 0.01 and a.mean() >= lower - 0.5 / 255, path


def test_cameras_on_the_upper_hemisphere_looking_at_the_centre():
    cams, splits = F.split_cameras(F.SPLIT_VIEWS, 400, 400, seed=0)
    assert splits.count("train") == 100 and splits.count("test") == 25 and splits.count("val") == 5
    np.testing.assert_allclose(np.linalg.norm(cams.centers, axis=1), F.CAMERA_RADIUS, rtol=1e-12)
    np.testing.assert_allclose(np.einsum("nk,nk->n", cams.forward, -cams.centers / F.CAMERA_RADIUS), 1.0, atol=1e-12)
    elevation = np.degrees(np.arcsin(cams.centers[:, 2] / F.CAMERA_RADIUS))
    assert elevation.min() >= F.ELEVATION_DEG[0] - 1e-9 and elevation.max() <= F.ELEVATION_DEG[1] + 1e-9
    # each split its own draw: the first train and the first test camera differ
    assert not np.allclose(cams.centers[0], cams.centers[splits.index("test")])


def test_an_image_too_flat_for_the_object_is_refused():
    with pytest.raises(ValueError, match="reaches"):
        F.check_in_view(F.RINGS, 100, 60)


def test_rings_show_thin_continuous_structures():
    """One known camera (azimuth 30, elevation 35 degrees), 224x224 pixels, against the parts'
    centre lines sampled `spacing` apart:

    - opaque on the centre lines: every subsample ray of the pixel holding the projection of a
      centre-line point c (depth z) is at most FAR_SUB pixels from it, so passes within
      FAR_SUB z / f of c: inside the tube where that is below its radius r (true of every part at
      this size), so it hits, whatever lies in front, and the pixel has alpha 1;
    - thin: a hit point lies within r of the centre line, so within r + spacing / 2 of a sample
      c_j, and projects within rho_j = JACOBIAN f (r + spacing / 2) / (z_j - r - spacing / 2)
      pixels of c_j's projection; a pixel with any coverage has a subsample there, so its centre
      lies within rho_j + SUB. That band, hence the coverage, is under 30 % of the image."""
    w = 224
    a, e = math.radians(30.0), math.radians(35.0)
    centre = F.CAMERA_RADIUS * np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    f = 0.5 * w / math.tan(0.5 * F.CAMERA_ANGLE_X)
    cams = Cameras(F._look_at(centre[None], np.zeros(3)), f, f, w / 2.0, w / 2.0, w, w)
    _, alpha = F.render_view(F.RINGS, cams, 0)
    spacing, band = 0.004, np.zeros((w, w), bool)
    for part in F.RINGS:
        points, r = _inner_balls(part.shape, spacing)
        uv, z = _project(cams, points)
        assert ((uv >= 0) & (uv < w)).all(), part.name  # the whole centre line is in view
        assert (FAR_SUB * z / f < r - MARGIN).all(), part.name  # so every centre-line pixel is opaque
        pix = np.floor(uv).astype(int)
        assert (alpha[pix[:, 1], pix[:, 0]] == 1.0).all(), part.name
        _mark(band, uv - 0.5, JACOBIAN * f * (r + spacing / 2) / (z - r - spacing / 2) + SUB)
    assert not (alpha[~band] > 0).any()
    assert band.mean() < 0.3
    assert _certain_coverage(F.RINGS, cams) <= alpha.mean() <= band.mean()


def test_same_seed_same_bytes(tmp_path):
    views = {"train": 2, "val": 0, "test": 1}
    a = F.make_scene(tmp_path / "a", "rings", 32, 32, seed=5, views=views)
    b = F.make_scene(tmp_path / "b", "rings", 32, 32, seed=5, views=views)
    c = F.make_scene(tmp_path / "c", "rings", 32, 32, seed=6, views=views)
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert "transforms_val.json" not in {str(p) for p in files}  # a split with no views has no file
    assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    for rel in files:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    assert (a / "transforms_train.json").read_bytes() != (c / "transforms_train.json").read_bytes()


def test_command_line(tmp_path, capsys):
    argv = ["--scene", "bowl", "--width", "24", "--height", "24", "--train", "2", "--val", "1", "--test", "1"]
    F.main([str(tmp_path / "bowl"), *argv, "--seed", "2"])
    assert "4 views of 'bowl'" in capsys.readouterr().out
    scene = json.loads((tmp_path / "bowl" / "ground_truth" / "scene.json").read_text())
    assert [p["name"] for p in scene["parts"]] == [p.name for p in F.BOWL]
    assert len(load_posed(tmp_path / "bowl").files) == 4
