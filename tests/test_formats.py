"""Dataset-format loaders: synthetic scenes in each exact layout, real datasets, bad input, exports."""

from __future__ import annotations

import json
import math
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
import pytest

from pipeline.errors import PipelineError
from pipeline.formats import (
    FORMATS,
    PosedDataset,
    detect_format,
    export_colmap,
    export_nerfstudio,
    load_posed,
)
from rtrf.camera_paths import look_at
from rtrf.cameras import OPENGL_TO_OPENCV, Cameras

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
W, H = 16, 12
rng = np.random.default_rng(0)


# -- ground truth ------------------------------------------------------------------------------


def random_c2ws(n: int, radius: float = 4.0) -> np.ndarray:
    out = []
    for _ in range(n):
        d = rng.normal(size=3)
        d[2] = abs(d[2]) + 0.2
        d /= np.linalg.norm(d)
        target = rng.normal(scale=0.1, size=3)
        m = look_at(d * radius, target, (0.0, 0.0, 1.0))
        # roll the camera about its axis by a random angle so the rotation is generic
        a = rng.uniform(-0.5, 0.5)
        roll = np.eye(4)
        roll[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
        out.append(m @ roll)
    return np.array(out)


def write_png(path: Path, alpha: bool = False, w: int = W, h: int = H) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    img = rng.integers(0, 255, size=(h, w, 4 if alpha else 3), dtype=np.uint8)
    imageio.imwrite(path, img)


def project(cams: Cameras, i: int, point) -> np.ndarray:
    """(u, v, z) of a world point in camera i (OpenCV pinhole)."""
    w2c = np.linalg.inv(cams.c2w[i])
    p = w2c[:3, :3] @ np.asarray(point, float) + w2c[:3, 3]
    return np.array([cams.fx[i] * p[0] / p[2] + cams.cx[i], cams.fy[i] * p[1] / p[2] + cams.cy[i], p[2]])


def assert_cameras_match(got: Cameras, gt: Cameras, tol: float = 1e-6) -> None:
    """Every layout stores float64 exactly (JSON, repr in COLMAP text, savetxt's %.18e); reading one
    back costs a quaternion or tan(atan(.)) round trip, a few eps on values up to ~1e3 (1e-13). So
    tol 1e-6 (absolute) and 1e-6 pixels on the projections are loose, and far below what a wrong axis
    convention or a swapped intrinsic gives (order 1)."""
    assert len(got) == len(gt)
    np.testing.assert_allclose(got.c2w, gt.c2w, atol=tol, rtol=0)
    for key in ("fx", "fy", "cx", "cy"):
        np.testing.assert_allclose(getattr(got, key), getattr(gt, key), atol=tol, rtol=0, err_msg=key)
    np.testing.assert_array_equal(got.width, gt.width)
    np.testing.assert_array_equal(got.height, gt.height)
    # OpenCV convention: a point the cameras look at is in front (z > 0) and projects where expected
    probe = np.array([0.05, -0.03, 0.02])
    for i in range(len(gt)):
        uvz_got, uvz_gt = project(got, i, probe), project(gt, i, probe)
        assert uvz_got[2] > 0
        np.testing.assert_allclose(uvz_got, uvz_gt, atol=1e-6)


# -- writers for each layout ---------------------------------------------------------------------

FOV = 0.8


def blender_gt(n_per_split=(3, 2, 2)):
    c2w = random_c2ws(sum(n_per_split))
    f = 0.5 * W / math.tan(0.5 * FOV)
    return Cameras(c2w, f, f, W / 2, H / 2, W, H)


def write_blender(root: Path, gt: Cameras, n_per_split=(3, 2, 2), times=None) -> None:
    k = 0
    for split, n in zip(("train", "val", "test"), n_per_split):
        frames = []
        for j in range(n):
            write_png(root / split / f"r_{j}.png", alpha=True)
            fr = {
                "file_path": f"./{split}/r_{j}",
                "rotation": 0.1,
                "transform_matrix": (gt.c2w[k] @ OPENGL_TO_OPENCV).tolist(),
            }
            if times is not None:
                fr["time"] = float(times[k])
            frames.append(fr)
            k += 1
        (root / f"transforms_{split}.json").write_text(json.dumps({"camera_angle_x": FOV, "frames": frames}))


def write_llff(root: Path, gt: Cameras, bounds) -> None:
    rows = []
    for i in range(len(gt)):
        r = gt.c2w[i, :3, :3]
        pose = np.stack([r[:, 1], r[:, 0], -r[:, 2], gt.c2w[i, :3, 3], [H, W, gt.fx[i]]], 1)  # down right back t hwf
        rows.append(np.concatenate([pose.reshape(-1), bounds[i]]))
        write_png(root / "images" / f"IMG_{i:04d}.png")
    np.save(root / "poses_bounds.npy", np.array(rows))


def qvec_xyzw_to_wxyz(q):
    return [q[3], q[0], q[1], q[2]]


def write_colmap_model(model: Path, gt: Cameras, names: list[str]) -> None:
    import pycolmap

    model.mkdir(parents=True, exist_ok=True)
    (model / "cameras.txt").write_text(
        f"1 PINHOLE {W} {H} " + " ".join(repr(float(v)) for v in [gt.fx[0], gt.fy[0], gt.cx[0], gt.cy[0]]) + "\n"
    )
    lines = []
    for i, name in enumerate(names):  # every image sees point 1 (its keypoint 0); the second also point 2
        w2c = np.linalg.inv(gt.c2w[i])
        q = qvec_xyzw_to_wxyz(pycolmap.Rotation3d(w2c[:3, :3]).quat)
        seen = "5.0 5.0 1" + (" 7.0 6.0 2" if i == 1 else "")
        lines += [f"{i + 1} " + " ".join(repr(float(v)) for v in (*q, *w2c[:3, 3])) + f" 1 {name}", seen]
    (model / "images.txt").write_text("\n".join(lines) + "\n")
    track1 = " ".join(f"{i + 1} 0" for i in range(len(names)))
    (model / "points3D.txt").write_text(f"1 0.1 0.2 0.3 255 0 0 0.5 {track1}\n2 -0.1 0.0 0.4 0 255 0 0.5 2 1\n")


# -- loaders on synthetic scenes -------------------------------------------------------------------


def test_blender_synthetic(tmp_path):
    gt = blender_gt()
    write_blender(tmp_path, gt)
    assert detect_format(tmp_path) == "blender"
    ds = load_posed(tmp_path)
    assert isinstance(ds, PosedDataset) and ds.format == "blender"
    assert_cameras_match(ds.cameras, gt)
    assert ds.split == ["train"] * 3 + ["val"] * 2 + ["test"] * 2
    assert ds.names[0] == "train/r_0" and ds.stems[0] == "r_0"  # stems collide across splits
    assert all(f.is_absolute() and f.is_file() for f in ds.files)
    assert ds.background == "white" and ds.near_far == (2.0, 6.0) and ds.times is None
    np.testing.assert_allclose(ds.aabb, [[-1.5] * 3, [1.5] * 3])  # rtol 1e-7: a constant of the layout
    np.testing.assert_array_equal(ds.indices("val"), [3, 4])


def test_dnerf_synthetic(tmp_path):
    gt = blender_gt()
    t = np.linspace(0, 1, len(gt))
    write_blender(tmp_path, gt, times=t)
    assert detect_format(tmp_path) == "dnerf"
    ds = load_posed(tmp_path)
    assert ds.format == "dnerf"
    assert_cameras_match(ds.cameras, gt)
    np.testing.assert_allclose(ds.times, 2 * t - 1)  # rtol 1e-7: one float64 affine map


def test_nerfstudio_synthetic(tmp_path):
    c2w = random_c2ws(5)
    gt = Cameras(
        c2w,
        [20.0, 20.0, 20.0, 21.0, 22.0],
        [19.0, 19.0, 19.0, 21.5, 22.5],
        [7.9, 7.9, 7.9, 8.2, 8.0],
        [6.1, 6.1, 6.1, 5.8, 6.0],
        W,
        H,
    )
    frames = []
    for i in range(5):
        name = f"images/frame_{i:05d}.png"
        write_png(tmp_path / name)
        fr = {
            "file_path": name if i != 1 else name[:-4],  # one entry without extension
            "transform_matrix": (c2w[i] @ OPENGL_TO_OPENCV).tolist(),
        }
        if i >= 3:  # per-frame intrinsics override the shared ones
            fr.update(fl_x=gt.fx[i], fl_y=gt.fy[i], cx=gt.cx[i], cy=gt.cy[i])
        frames.append(fr)
    frames.append({"file_path": "images/gone.png", "transform_matrix": np.eye(4).tolist()})
    data = {
        "fl_x": 20.0,
        "fl_y": 19.0,
        "cx": 7.9,
        "cy": 6.1,
        "w": W,
        "h": H,
        "k1": 0.01,
        "k2": -0.002,
        "p1": 0.0,
        "p2": 0.0,
        "camera_model": "OPENCV",
        "frames": frames,
        "train_filenames": ["images/frame_00000.png", "images/frame_00002.png"],
        "test_filenames": ["images/frame_00004.png"],
    }
    (tmp_path / "transforms.json").write_text(json.dumps(data))
    assert detect_format(tmp_path) == "nerfstudio"
    assert detect_format(tmp_path / "transforms.json") == "nerfstudio"
    ds = load_posed(tmp_path)
    assert ds.format == "nerfstudio"
    assert_cameras_match(ds.cameras, gt)
    assert ds.names == [f"frame_{i:05d}" for i in range(5)]
    assert ds.skipped == ["images/gone.png: file missing"]
    assert any("1 of 6 entries have no image file" in n for n in ds.notes)
    assert ds.distortion == {"model": "OPENCV", "k1": 0.01, "k2": -0.002, "p1": 0.0, "p2": 0.0}
    assert ds.split == ["train", "", "train", "", "test"]
    assert ds.background == "none" and ds.aabb is None


def test_nerfstudio_downscaled_images_and_fov(tmp_path):
    """w/h for 32x24 but 16x12 files: intrinsics scale to the files; camera_angle_x alone gives fx = fy."""
    c2w = random_c2ws(2)
    for i in range(2):
        write_png(tmp_path / f"{i}.png")
    frames = [{"file_path": f"{i}.png", "transform_matrix": (c2w[i] @ OPENGL_TO_OPENCV).tolist()} for i in range(2)]
    (tmp_path / "transforms.json").write_text(json.dumps({"camera_angle_x": FOV, "w": 32, "h": 24, "frames": frames}))
    ds = load_posed(tmp_path)
    f = 0.5 * W / math.tan(0.5 * FOV)
    assert_cameras_match(ds.cameras, Cameras(c2w, f, f, W / 2, H / 2, W, H))
    assert any("intrinsics scaled" in n for n in ds.notes)


def test_colmap_synthetic_picks_largest_model(tmp_path):
    c2w = random_c2ws(4)
    gt = Cameras(c2w, 18.0, 18.5, 8.1, 5.9, W, H)
    names = [f"im{i}.png" for i in range(4)]
    for n in names:
        write_png(tmp_path / "images" / n)
    write_png(tmp_path / "images" / "unregistered.png")
    write_colmap_model(tmp_path / "sparse" / "0", Cameras(c2w[:2], 18.0, 18.5, 8.1, 5.9, W, H), names[:2])
    write_colmap_model(tmp_path / "sparse" / "1", gt, names)
    assert detect_format(tmp_path) == "colmap"
    ds = load_posed(tmp_path)
    assert ds.format == "colmap"
    assert_cameras_match(ds.cameras, gt)
    assert ds.names == ["im0", "im1", "im2", "im3"]
    assert ds.skipped == ["unregistered.png: not registered in 1"]
    assert any("using 1" in n for n in ds.notes)
    np.testing.assert_allclose(ds.points, [[0.1, 0.2, 0.3], [-0.1, 0.0, 0.4]])  # read from text, not computed
    np.testing.assert_array_equal(ds.observations, [[0, 0], [1, 0], [1, 1], [2, 0], [3, 0]])
    # a frame left out (ingest does so for an unreadable image) takes its observations with it
    sub = ds.subset([0, 2, 3])
    assert sub.names == ["im0", "im2", "im3"]
    np.testing.assert_array_equal(sub.observations, [[0, 0], [1, 0], [2, 0]])
    # the model folder itself also loads (images found beside sparse/)
    ds0 = load_posed(tmp_path / "sparse" / "0")
    assert len(ds0) == 2


def test_colmap_distortion(tmp_path):
    c2w = random_c2ws(2)
    gt = Cameras(c2w, 18.0, 18.0, 8.0, 6.0, W, H)
    for i in range(2):
        write_png(tmp_path / "images" / f"{i}.png")
    write_colmap_model(tmp_path / "sparse" / "0", gt, ["0.png", "1.png"])
    # SIMPLE_RADIAL: f cx cy k
    (tmp_path / "sparse" / "0" / "cameras.txt").write_text(f"1 SIMPLE_RADIAL {W} {H} 18.0 8.0 6.0 0.05\n")
    with pytest.raises(PipelineError) as e:
        load_posed(tmp_path)
    assert "SIMPLE_RADIAL" in str(e.value) and "undistort" in str(e.value)
    ds = load_posed(tmp_path, allow_distortion=True)
    assert ds.distortion == {"model": "SIMPLE_RADIAL", "k": 0.05}
    assert_cameras_match(ds.cameras, gt)
    # zero distortion is a pinhole
    (tmp_path / "sparse" / "0" / "cameras.txt").write_text(f"1 SIMPLE_RADIAL {W} {H} 18.0 8.0 6.0 0\n")
    ds = load_posed(tmp_path)
    assert ds.distortion is None
    assert_cameras_match(ds.cameras, gt)


def test_llff_synthetic(tmp_path):
    c2w = random_c2ws(4)
    gt = Cameras(c2w, 17.0, 17.0, W / 2, H / 2, W, H)
    bounds = np.array([[1.0, 7.0], [0.8, 6.5], [1.2, 8.0], [1.1, 7.5]])
    write_llff(tmp_path, gt, bounds)
    (tmp_path / "sparse" / "0").mkdir(parents=True)  # LLFF scenes ship a COLMAP model too: LLFF wins
    write_colmap_model(tmp_path / "sparse" / "0", gt, [f"IMG_{i:04d}.png" for i in range(4)])
    assert detect_format(tmp_path) == "llff"
    ds = load_posed(tmp_path)
    assert ds.format == "llff"
    assert_cameras_match(ds.cameras, gt)
    assert ds.near_far == (0.8, 8.0)
    assert ds.split == [""] * 4


def test_nsvf_synthetic(tmp_path):
    from examples.procedural import write_nsvf  # the writer behind the procedural capture's nsvf layout

    c2w = random_c2ws(5)
    gt = Cameras(c2w, 19.0, 19.5, 7.7, 6.2, W, H)
    stems = ["0_0000", "0_0001", "0_0002", "1_0000", "2_0000"]
    traj = random_c2ws(3)
    images = (rng.integers(0, 255, size=(H, W, 3), dtype=np.uint8) for _ in stems)
    write_nsvf(
        tmp_path, gt, stems, images, aabb=[[-0.5, -0.6, -0.7], [0.5, 0.6, 0.7]], trajectory=traj, voxel_size=0.01
    )
    assert np.loadtxt(tmp_path / "intrinsics.txt").tolist() == [
        [19.0, 0, 7.7, 0],
        [0, 19.5, 6.2, 0],
        [0, 0, 1, 0],
        [0, 0, 0, 1],
    ]
    assert (tmp_path / "bbox.txt").read_text().split() == ["-0.5", "-0.6", "-0.7", "0.5", "0.6", "0.7", "0.01"]
    write_png(tmp_path / "rgb" / "0_0099.png")  # no pose file
    assert detect_format(tmp_path) == "nsvf"
    # savetxt's %.18e keeps float64 exactly: 1e-12 (here and below) leaves only a few eps
    np.testing.assert_allclose(load_posed(tmp_path).trajectory.c2w, traj, atol=1e-12)  # 4 rows of 4 per pose
    np.savetxt(tmp_path / "test_traj.txt", traj.reshape(3, 16))  # NSVF's other form: one row of 16 per pose
    ds = load_posed(tmp_path)
    assert ds.format == "nsvf"
    assert_cameras_match(ds.cameras, gt)
    assert ds.split == ["train", "train", "train", "val", "test"]
    assert ds.names == stems
    assert ds.skipped == ["rgb/0_0099.png: no pose/0_0099.txt"]
    np.testing.assert_allclose(ds.aabb, [[-0.5, -0.6, -0.7], [0.5, 0.6, 0.7]])
    assert ds.background == "white"
    np.testing.assert_allclose(ds.trajectory.c2w, traj, atol=1e-12)
    # NSVF's other intrinsics form: first line "f cx cy 0."
    (tmp_path / "intrinsics.txt").write_text("19.0 7.7 6.2 0.\n0. 0. 0.\n1.\n12 16\n")
    ds = load_posed(tmp_path)
    assert_cameras_match(ds.cameras, Cameras(c2w, 19.0, 19.0, 7.7, 6.2, W, H))


def test_registry_and_unknown_folder(tmp_path):
    assert list(FORMATS) == ["dnerf", "blender", "nerfstudio", "nsvf", "llff", "colmap"]
    for i in range(3):
        write_png(tmp_path / f"photo{i}.png")
    assert detect_format(tmp_path) is None
    assert detect_format(tmp_path / "nope") is None
    with pytest.raises(PipelineError) as e:
        load_posed(tmp_path)
    assert str(tmp_path) in str(e.value)


# -- exports round-trip ------------------------------------------------------------------------


def test_export_nerfstudio_roundtrip(tmp_path):
    gt = blender_gt()
    t = np.linspace(0, 1, len(gt))
    write_blender(tmp_path / "scene", gt, times=t)
    ds = load_posed(tmp_path / "scene")
    out = export_nerfstudio(ds, tmp_path / "ns")
    data = json.loads(out.read_text())
    assert not Path(data["frames"][0]["file_path"]).is_absolute()
    back = load_posed(tmp_path / "ns")
    assert back.format == "nerfstudio"
    assert_cameras_match(back.cameras, ds.cameras)
    assert back.names == ds.names and back.split == ds.split
    assert [f.resolve() for f in back.files] == [f.resolve() for f in ds.files]
    # JSON keeps float64 exactly; 1e-12 for the affine map back
    np.testing.assert_allclose(back.times, ds.times, atol=1e-12)
    assert back.background == "white"  # RGBA images


def test_export_colmap_roundtrip(tmp_path):
    c2w = random_c2ws(5)
    gt = Cameras(c2w, [20.0, 20.0, 21.0, 21.0, 22.0], [20.0, 20.0, 21.5, 21.5, 22.0], 8.0, 6.0, W, H)
    for i in range(5):
        write_png(tmp_path / "data" / "images" / f"{i}.png")
    ds = PosedDataset(
        "nerfstudio",
        [str(i) for i in range(5)],
        [tmp_path / "data" / "images" / f"{i}.png" for i in range(5)],
        gt,
        [""] * 5,
    )
    out = export_colmap(ds, tmp_path / "model")
    assert "PINHOLE" in (out / "cameras.txt").read_text()
    assert len((out / "cameras.txt").read_text().strip().splitlines()) == 3 + 3  # header + 3 distinct cameras
    back = load_posed(out)
    assert back.format == "colmap"
    assert_cameras_match(back.cameras, gt)
    assert back.names == ds.names


# -- bad input -----------------------------------------------------------------------------------


def test_non_rigid_matrix_names_file_and_frame(tmp_path):
    gt = blender_gt()
    write_blender(tmp_path, gt)
    j = tmp_path / "transforms_val.json"
    data = json.loads(j.read_text())
    m = np.array(data["frames"][1]["transform_matrix"])
    m[:3, :3] *= 1.5
    data["frames"][1]["transform_matrix"] = m.tolist()
    j.write_text(json.dumps(data))
    with pytest.raises(PipelineError) as e:
        load_posed(tmp_path)
    msg = str(e.value)
    assert "transforms_val.json" in msg and "frame 1" in msg and "rigid" in msg
    # a reflection (det -1) is refused too
    m = np.array(data["frames"][1]["transform_matrix"]) / 1.5
    m[:3, 0] *= -1
    data["frames"][1]["transform_matrix"] = m.tolist()
    j.write_text(json.dumps(data))
    with pytest.raises(PipelineError, match="det"):
        load_posed(tmp_path)


def test_missing_key_names_the_key(tmp_path):
    gt = blender_gt()
    write_blender(tmp_path / "b", gt)
    j = tmp_path / "b" / "transforms_train.json"
    data = json.loads(j.read_text())
    del data["camera_angle_x"]
    j.write_text(json.dumps(data))
    with pytest.raises(PipelineError) as e:
        load_posed(tmp_path / "b")
    assert "'camera_angle_x'" in str(e.value) and "transforms_train.json" in str(e.value)

    write_png(tmp_path / "n" / "a.png")
    (tmp_path / "n" / "transforms.json").write_text(json.dumps({"fl_x": 10, "frames": [{"file_path": "a.png"}]}))
    with pytest.raises(PipelineError) as e:
        load_posed(tmp_path / "n")
    assert "'transform_matrix'" in str(e.value) and "frame 0" in str(e.value)

    (tmp_path / "n" / "transforms.json").write_text(
        json.dumps({"frames": [{"file_path": "a.png", "transform_matrix": np.eye(4).tolist()}]})
    )
    with pytest.raises(PipelineError, match="'fl_x'"):
        load_posed(tmp_path / "n")


def test_llff_wrong_shape(tmp_path):
    gt = Cameras(random_c2ws(3), 17.0, 17.0, W / 2, H / 2, W, H)
    write_llff(tmp_path, gt, np.ones((3, 2)) * [1, 5])
    np.save(tmp_path / "poses_bounds.npy", np.load(tmp_path / "poses_bounds.npy")[:, :15])
    with pytest.raises(PipelineError) as e:
        load_posed(tmp_path)
    msg = str(e.value)
    assert "poses_bounds.npy" in msg and "(3, 15)" in msg and "(N, 17)" in msg


def test_all_entries_missing(tmp_path):
    frames = [{"file_path": f"images/{i}.jpg", "transform_matrix": np.eye(4).tolist()} for i in range(3)]
    (tmp_path / "transforms.json").write_text(json.dumps({"fl_x": 10.0, "frames": frames}))
    with pytest.raises(PipelineError, match="none of the 3 entries"):
        load_posed(tmp_path)


# -- real datasets ---------------------------------------------------------------------------------


def need(rel: str) -> Path:
    p = DATA / rel
    if not p.exists():
        pytest.skip(f"real dataset {p} absent (shared/data sits beside the checkout only on the project machines)")
    return p


def test_real_lego():
    ds = load_posed(need("nerf_synthetic_lego_400"))
    assert ds.format == "blender"
    assert [ds.split.count(s) for s in ("train", "val", "test")] == [100, 100, 200]
    assert np.all(ds.cameras.width == 400)
    # the dataset's known values to the digits written here (fx = 200 / tan(0.3456) = 555.555..., every
    # camera 4.0311 from the origin): 0.01 is the last digit's size
    np.testing.assert_allclose(ds.cameras.fx, 555.555, atol=0.01)
    r = np.linalg.norm(ds.cameras.centers, axis=1)
    np.testing.assert_allclose(r, 4.031, atol=0.01)
    # every camera looks at the object at the origin: it is in front and near the image centre
    for i in range(0, len(ds), 37):
        u, v, z = project(ds.cameras, i, [0.0, 0.0, 0.0])
        assert z > 0 and abs(u - 200) < 20 and abs(v - 200) < 20  # aimed at the origin: within 5 % of the width
    assert "train/r_26" in ds.names


def test_real_lego_exports_roundtrip(tmp_path):
    ds = load_posed(need("nerf_synthetic_lego_400"))
    back = load_posed(export_nerfstudio(ds, tmp_path / "ns"))
    assert_cameras_match(back.cameras, ds.cameras)
    assert back.names == ds.names and back.split == ds.split and back.background == "white"
    back = load_posed(export_colmap(ds, tmp_path / "colmap"))
    assert_cameras_match(back.cameras, ds.cameras)
    assert back.names == ds.names and [f.resolve() for f in back.files] == [f.resolve() for f in ds.files]


def test_real_fox():
    ds = load_posed(need("instant_ngp_fox/transforms.json"))
    assert ds.format == "nerfstudio"
    assert len(ds) == 50 and len(ds.skipped) == 17
    assert any("17 of 67 entries have no image file" in n for n in ds.notes)
    # the values the file stores (rel 1e-6 / rtol 1e-7 defaults: read, not computed)
    assert ds.distortion["model"] == "OPENCV" and ds.distortion["k1"] == pytest.approx(0.0578421)
    assert np.all(ds.cameras.width == 1080) and np.all(ds.cameras.height == 1920)
    np.testing.assert_allclose(ds.cameras.fx, 1375.52)


def test_real_lund_door():
    root = need("lund_door/colmap_ground_truth")
    with pytest.raises(PipelineError, match="undistort"):
        load_posed(root)  # SIMPLE_RADIAL with k != 0
    ds = load_posed(root, allow_distortion=True)
    assert ds.format == "colmap" and len(ds) == 12
    assert ds.files[0].parent == (DATA / "lund_door" / "images").resolve()
    assert ds.distortion["model"] == "SIMPLE_RADIAL"
    assert ds.points.shape == (11384, 3)
    # every observed point lies in front of the camera that sees it (OpenCV z forward; COLMAP's
    # triangulation keeps no point behind a camera of its track)
    frame, row = ds.observations.T
    assert len(frame) >= 2 * len(ds.points) and set(frame) == set(range(len(ds)))
    w2c = np.linalg.inv(ds.cameras.c2w)[frame]
    z = np.einsum("nj,nj->n", w2c[:, 2, :3], ds.points[row]) + w2c[:, 2, 3]
    assert (z > 0).all()
