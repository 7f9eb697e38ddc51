"""The animated capture (examples/dynamic.py): D-NeRF layout, times, and what each part does over time."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from PIL import Image

from examples import dynamic as D
from pipeline.formats import detect_format, load_posed
from rtrf.cameras import Cameras, load_cameras_json


def _top_down(x: float, y: float, height: float = 2.0, size: int = 32, focal: float = 64.0) -> Cameras:
    """One camera straight above (x, y) at z = height, looking down (image x -> +x, image y -> -y)."""
    c2w = np.eye(4)
    c2w[:3, :3] = np.diag([1.0, -1.0, -1.0])
    c2w[:3, 3] = [x, y, height]
    return Cameras(c2w, focal, focal, size / 2.0, size / 2.0, size, size)


def _parts(cams: Cameras, time: float) -> np.ndarray:
    """(H, W) part id at each pixel centre."""
    o, d = D._subsample_rays(cams, 0, 1)
    return D.part_ids(o, d, time).reshape(int(cams.height[0]), int(cams.width[0]))


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    return D.make_dynamic_capture(
        tmp_path_factory.mktemp("dyn") / "cap", n_train=6, n_test=4, n_val=2, width=24, height=20
    )


def test_layout_is_detected_as_dnerf_and_loads_with_times(capture):
    assert detect_format(capture) == "dnerf"
    ds = load_posed(capture)
    assert ds.format == "dnerf" and len(ds.files) == 12
    names, gt_cams, gt = load_cameras_json(capture / "ground_truth" / "cameras.json")
    gt_times = np.array([f["time"] for f in gt["frames"]])
    assert [f["split"] for f in gt["frames"]] == ds.split
    # loader order (train, val, test, each in file order) is the ground truth's order
    np.testing.assert_array_equal(ds.times, 2.0 * gt_times - 1.0)
    assert ds.times.min() == -1.0 and ds.times.max() == 1.0
    # the loader snaps each rotation to the nearest exact one (an SVD: a few ulps of the unit
    # entries, 1e-15) and the focal goes through tan(atan(.)) (a few ulps)
    np.testing.assert_allclose(ds.cameras.c2w, gt_cams.c2w, rtol=0, atol=1e-14)
    np.testing.assert_allclose(ds.cameras.fx, gt_cams.fx, rtol=1e-12)
    img = Image.open(ds.files[0])
    assert img.mode == "RGBA" and img.size == (24, 20)
    scene = json.loads((capture / "ground_truth" / "scene.json").read_text())
    assert set(scene["parts"]) == set(D.PART_NAMES)
    assert "D-NeRF" in (capture / "README.txt").read_text()


def test_train_times_evenly_spaced_and_test_times_between_them():
    for n_train, n_test, n_val in ((50, 20, 5), (6, 4, 2), (3, 7, 1), (2, 1, 0)):
        times = D.frame_times(n_train, n_test, n_val)
        train = times["train"]
        assert train[0] == 0.0 and train[-1] == 1.0
        np.testing.assert_allclose(np.diff(train), 1.0 / (n_train - 1), rtol=1e-12)  # float64 linspace: a few eps
        for split, n in (("test", n_test), ("val", n_val)):
            assert len(times[split]) == n
            k = np.searchsorted(train, times[split])  # train[k - 1] < t <= train[k]
            assert (k >= 1).all() and (k < n_train).all()
            assert (train[k - 1] < times[split]).all() and (times[split] < train[k]).all()
    with pytest.raises(ValueError):
        D.frame_times(1, 1, 1)


def test_each_frame_has_its_own_camera_and_the_scene_fits_every_view():
    cams, times, splits = D.capture_frames(50, 20, 5, 24, 24)
    assert splits.count("train") == 50 and splits.count("test") == 20 and splits.count("val") == 5
    centres = cams.c2w[:, :3, 3]
    gaps = np.linalg.norm(centres[:, None] - centres[None], axis=-1) + np.eye(len(cams)) * 10
    assert gaps.min() > 0.1  # no two frames share a camera (a tenth of a unit: far from rounding)
    for seed in (0, 1):  # another seed: another start of the same sequence, the same band
        c = D.capture_frames(50, 20, 5, 24, 24, seed)[0].c2w[:, :3, 3]
        assert seed == 0 or np.abs(c - centres).max() > 0.5
        # float64 positions on the sphere: a few eps relative; the band's ends get 1e-9 degrees of slack,
        # arcsin of a float64 ratio away from +-1 (a few eps times ~60 degrees per radian)
        np.testing.assert_allclose(np.linalg.norm(c, axis=1), D.CAMERA_RADIUS, rtol=1e-12)
        elevation = np.degrees(np.arcsin(c[:, 2] / D.CAMERA_RADIUS))
        assert (elevation >= D.ELEVATION_DEG[0] - 1e-9).all() and (elevation <= D.ELEVATION_DEG[1] + 1e-9).all()
    # D-NeRF's box and near / far hold the whole scene
    assert (np.abs(D.SCENE_BOUNDS) <= 1.5).all()
    corners = np.array(np.meshgrid(*D.SCENE_BOUNDS.T, indexing="ij")).reshape(3, -1).T
    dist = np.linalg.norm(centres[:, None] - corners[None], axis=-1)
    assert dist.min() > 2.0 and dist.max() < 6.0  # D-NeRF's near / far, 2 and 6
    # nothing touches the image border (FOCAL keeps 0.057 of the side, 1.4 pixels here, free)
    for i in range(len(cams)):
        alpha = D.render_view(cams, i, times[i], supersample=1).alpha
        assert alpha.max() == 1.0
        assert alpha[[0, -1]].max() == 0.0 and alpha[:, [0, -1]].max() == 0.0


def test_the_body_moves_more_than_its_size_while_the_static_base_stays_identical():
    train = D.frame_times(50, 0, 0)["train"]
    step = np.linalg.norm(np.diff([D.body_center(t) for t in train], axis=0), axis=1)
    # chord 2 r sin(pi * turns / 49) = 0.2249 against the diameter 0.2
    assert step.min() > 2 * D.BODY_RADIUS
    cams = _top_down(D._BODY_PATH_CENTER[0], D._BODY_PATH_CENTER[1], size=48, focal=40.0)
    a, b = float(train[10]), float(train[11])
    pa, pb = _parts(cams, a), _parts(cams, b)
    body_a, body_b = pa == D.PART_NAMES.index("body"), pb == D.PART_NAMES.index("body")
    assert body_a.sum() > 10 and body_b.sum() > 10 and not (body_a & body_b).any()  # disjoint: ghosting
    va, vb = D.render_view(cams, 0, a), D.render_view(cams, 0, b)
    # changed by more than one 8-bit level (1 / 255) on 90 % of the pixels the body left: a requirement
    assert (np.abs(va.rgb - vb.rgb).max(axis=-1)[body_a & (pb == 0)] > 1 / 255).mean() > 0.9
    # where only static parts are seen at both times, the same operations on the same values
    # give the same floats: equal, not close
    still = D.static_mask(cams, 0, a, b)
    assert still.mean() > 0.5
    np.testing.assert_array_equal(va.rgb[still], vb.rgb[still])
    np.testing.assert_array_equal(va.depth[still], vb.depth[still])


def test_static_mask_of_an_orbit_view_matches_the_renders():
    cams, times, _ = D.capture_frames(50, 0, 0, 40, 40)
    a, b = 0.1, 0.5  # the popper appears, everything else moves or recolours
    va, vb = D.render_view(cams, 3, a), D.render_view(cams, 3, b)
    still = D.static_mask(cams, 3, a, b)
    assert 0.05 < still.mean() < 0.95
    np.testing.assert_array_equal(va.rgb[still], vb.rgb[still])
    np.testing.assert_array_equal(va.alpha[still], vb.alpha[still])
    assert (np.abs(va.rgb - vb.rgb).max(axis=-1)[~still] > 1 / 255).mean() > 0.5  # one 8-bit level, as above


def test_the_popper_is_absent_at_the_ends_and_present_mid_sequence():
    cams = _top_down(0.0, 0.0, size=24, focal=40.0)
    popper = D.PART_NAMES.index("popper")
    for time, present in (
        (0.0, False),
        (D.POP_TIMES[0] - 0.01, False),
        (D.POP_TIMES[0], True),
        (0.5, True),
        (D.POP_TIMES[1] - 0.01, True),
        (D.POP_TIMES[1], False),
        (1.0, False),
    ):
        assert D.popper_present(time) == present
        assert (_parts(cams, time) == popper).any() == present
    # seen from above the popper covers the slab: same coverage, nearer surface
    v0, v5 = D.render_view(cams, 0, 0.0), D.render_view(cams, 0, 0.5)
    centre = (slice(10, 14), slice(10, 14))
    np.testing.assert_array_equal(v0.alpha, v5.alpha)
    assert (v5.depth[centre] < v0.depth[centre] - 0.4).all()  # its top is 0.44 above the slab


def test_the_pillar_changes_colour_but_not_coverage():
    # sees the slab within 0.37 of the pillar's axis: the pillar and the slab only
    cams = _top_down(D._PILLAR.center[0], D._PILLAR.center[1], height=1.5, size=32, focal=80.0)
    pillar = _parts(cams, 0.0) == D.PART_NAMES.index("pillar")
    assert pillar.sum() > 300 and set(np.unique(_parts(cams, 0.5))) == {0, 2}
    views = [D.render_view(cams, 0, t) for t in (0.0, 0.25, 0.5)]
    for v in views[1:]:
        np.testing.assert_array_equal(v.alpha, views[0].alpha)
        np.testing.assert_array_equal(v.depth, views[0].depth)
        np.testing.assert_array_equal(_parts(cams, v.time), _parts(cams, 0.0))
        assert (np.abs(v.fg - views[0].fg).max(axis=-1)[pillar] > 0.2).all()  # a quarter hue turn or more
    # one hue turn over [0, 1]: the colour at 1 is the colour at 0
    np.testing.assert_allclose(D.pillar_rgb(1.0), D.pillar_rgb(0.0), atol=1e-12)  # float64 cos(2 pi) = 1 to 1 eps


def test_the_turntable_stripes_turn_while_its_shape_stays():
    cams = _top_down(*D._TURNTABLE.center_xy, height=1.5, size=40, focal=40.0)
    table = _parts(cams, 0.0) == D.PART_NAMES.index("turntable")
    assert table.sum() > 100
    # a quarter of one stripe's sweep time: a stripe is 1 / 24 turn, the table turns 0.5 per unit time
    dt = 1.0 / (4 * D.TURNTABLE_STRIPES * D.TURNTABLE_TURNS)
    v0, v1 = D.render_view(cams, 0, 0.2), D.render_view(cams, 0, 0.2 + dt)
    np.testing.assert_array_equal(v0.alpha, v1.alpha)
    changed = np.abs(v0.fg - v1.fg).max(axis=-1)[table] > 0.1
    assert 0.1 < changed.mean() < 0.9  # stripe edges swept, stripe middles unchanged
    # after a light and a dark stripe have gone by (2 / 24 turn) the pattern repeats
    period = 2.0 / (D.TURNTABLE_STRIPES * D.TURNTABLE_TURNS)
    o, d = D._subsample_rays(cams, 0, 1)
    _, rgb_a = D.cast_rays_at(o, d, 0.2)
    _, rgb_b = D.cast_rays_at(o, d, 0.2 + period)
    same = (np.abs(rgb_a - rgb_b).max(axis=-1) < 1e-9)[table.ravel()]
    assert same.mean() > 0.95  # all but rays on a stripe edge (rounding of the angle)


def test_capture_is_deterministic_and_the_cli_writes_the_same(tmp_path):
    a = D.make_dynamic_capture(tmp_path / "a", n_train=3, n_test=2, n_val=1, width=16, height=12)
    D.main([str(tmp_path / "b"), "--train", "3", "--test", "2", "--val", "1", "--width", "16", "--height", "12"])
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert len(files) == 3 + 2 + 1 + 3 + 3  # images, transforms, cameras / scene / README
    assert files == sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*") if p.is_file())
    for rel in files:
        assert (a / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel


def test_cast_rays_at_gives_exact_hits_and_refuses_times_outside_the_range():
    o, d = np.array([0.0, 0.0, 3.0]), np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]])
    t, rgb = D.cast_rays_at(o, d, 1.0)  # down onto the slab top; up into nothing
    assert t[0] == pytest.approx(3.0 - D._TOP, rel=1e-15) and t[1] == math.inf  # one float64 rounding: 4.5 eps
    np.testing.assert_array_equal(rgb[1], 0.0)
    t, _ = D.cast_rays_at(o, d, 0.5)  # the popper's top, 0.44 above the slab
    assert t[0] == pytest.approx(3.0 - D._TOP - 2 * D._POPPER.half[2], rel=1e-15)
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError):
            D.cast_rays_at(o, d, bad)
