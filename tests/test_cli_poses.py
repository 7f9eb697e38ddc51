"""`eval-poses` and `export-poses`: a run's cameras written out and read back, and compared."""

import json

import numpy as np
import pytest

from pipeline.cli import main
from pipeline.pose_eval import load_reference
from rtrf.cameras import load_cameras_json


def _orbit_run(root, n_views: int, width: int, height: int, outputs: str):
    """A procedural orbit of n_views photos run up to `outputs`: (capture folder, output folder)."""
    from examples.procedural import make_capture

    cap = make_capture(root / "capture", n_views=n_views, width=width, height=height)
    out = root / "out"
    assert main(["run", str(cap / "images"), "--out", str(out), "--outputs", outputs]) == 0
    return cap, out


@pytest.fixture(scope="module")
def photos_run(tmp_path_factory):
    """Structure from motion on a 20-photo procedural orbit (320x240), with its ground truth."""
    return _orbit_run(tmp_path_factory.mktemp("poses"), 20, 320, 240, "poses")


def test_eval_poses_against_ground_truth(photos_run, tmp_path):
    """The recovered poses of the orbit agree with the true cameras after similarity alignment:
    every image shared, median rotation error below 0.5 degrees, position error below 1 %."""
    cap, out = photos_run
    report = tmp_path / "err.json"
    assert main(["eval-poses", str(out), str(cap / "ground_truth" / "cameras.json"), "--json", str(report)]) == 0
    err = json.loads(report.read_text())
    assert err["n_shared"] == err["n_reference"] == 20
    assert err["rotation_median_deg"] < 0.5 and err["position_median_frac"] < 0.01  # requirements (the docstring's)


@pytest.mark.parametrize("fmt", ["nerfstudio", "colmap"])
def test_export_then_read_back_gives_the_same_cameras(photos_run, tmp_path, fmt):
    """Exported cameras read back equal the run's capture-frame cameras to 1e-6 (matched by image
    stem), and eval-poses of the run against its own export reports zero error."""
    _, out = photos_run
    dest = tmp_path / fmt
    assert main(["export-poses", str(out), "--format", fmt, "--dest", str(dest)]) == 0
    names, cams, _ = load_cameras_json(out / "poses" / "cameras.json")
    ref = dest if fmt == "colmap" else dest / "transforms.json"
    names_b, cams_b = load_reference(ref)
    index = {n: i for i, n in enumerate(names_b)}
    assert sorted(index) == sorted(names)
    for i, name in enumerate(names):
        j = index[name]
        # both layouts keep float64 exactly (JSON; COLMAP's binary doubles): a quaternion round trip
        # and a c2w inversion, ~1e-13, so 1e-6 is loose and far below a wrong convention (order 1)
        assert np.allclose(cams.c2w[i], cams_b.c2w[j], atol=1e-6)
        assert np.allclose([cams.fx[i], cams.cx[i], cams.cy[i]], [cams_b.fx[j], cams_b.cx[j], cams_b.cy[j]], atol=1e-6)
    report = tmp_path / "err.json"
    assert main(["eval-poses", str(out), str(ref), "--json", str(report)]) == 0
    err = json.loads(report.read_text())
    # zero in exact arithmetic; compare_poses' atan2 angle of float64 rotations ~1e-12 degrees (even an
    # arccos would give 1.2e-6 degrees): 1e-4 and 1e-6 hold on any machine
    assert err["rotation_max_deg"] < 1e-4 and err["position_median_frac"] < 1e-6


def test_eval_poses_bad_input_names_the_path(tmp_path, capsys):
    """A missing model path exits 2 with a message naming it."""
    code = main(["eval-poses", str(tmp_path / "missing"), str(tmp_path)])
    assert code == 2 and str(tmp_path / "missing") in capsys.readouterr().err


@pytest.fixture(scope="module")
def sparse_orbit(tmp_path_factory):
    """The sparse-set case: 10 photos 36 degrees apart (400x300), run through the frame stage."""
    return _orbit_run(tmp_path_factory.mktemp("orbit10"), 10, 400, 300, "frame")


def test_sparse_orbit_registers_every_photo_accurately(sparse_orbit):
    """COLMAP's defaults fail on 36-degree steps; the ladder still registers 10/10 with a median
    rotation error of at most 0.5 degrees and no camera misplaced (the sparse preset alone once put
    one camera 123 degrees off here, which the cross-check between attempts rejects)."""
    from pipeline.pose_eval import compare_poses

    cap, out = sparse_orbit
    names, cams, _ = load_cameras_json(out / "poses" / "cameras.json")
    true_names, true_cams, _ = load_cameras_json(cap / "ground_truth" / "cameras.json")
    err = compare_poses(names, cams, true_names, true_cams)
    # issue 20's acceptance: every kept camera within 2 degrees of the truth (a requirement)
    assert err.n_shared == 10 and err.rotation_median_deg <= 0.5 and err.rotation_max_deg < 2.0, err
    report = json.loads((out / "poses" / "poses.json").read_text())
    attempts = {a["name"]: a for a in report["attempts"]}
    assert not attempts["incremental"]["passed"]
    assert report["rung"] != "incremental" and "unconfirmed" in attempts[report["rung"]]


def test_sparse_orbit_up_vector_within_two_degrees(sparse_orbit):
    """The frame's up axis, mapped into the true frame by the camera-centre similarity, is within
    2 degrees of the true up (+z)."""
    from pipeline.pose_eval import umeyama

    cap, out = sparse_orbit
    names, cams, _ = load_cameras_json(out / "poses" / "cameras.json")
    true_names, true_cams, _ = load_cameras_json(cap / "ground_truth" / "cameras.json")
    scene = json.loads((out / "frame" / "scene.json").read_text())
    t = np.array(scene["normalized_from_capture"])
    up = t[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    _, rot, _ = umeyama(cams.centers, true_cams.centers[[true_names.index(n) for n in names]])
    up_true = rot @ up / np.linalg.norm(up)
    # a requirement; arccos's 1e-6 degrees are nothing here
    assert np.degrees(np.arccos(np.clip(up_true[2], -1, 1))) < 2.0


def test_eval_poses_reads_a_renamed_cameras_file_and_refuses_other_json(photos_run, tmp_path, capsys):
    """The project's camera file is recognised by its content, not its name; a JSON that is neither a
    camera file nor a transforms.json exits 2 with a message naming it (no traceback)."""
    import shutil

    cap, out = photos_run
    renamed = tmp_path / "truth.json"
    shutil.copyfile(cap / "ground_truth" / "cameras.json", renamed)
    assert main(["eval-poses", str(out), str(renamed)]) == 0
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"frames": [{"name": "view_000"}]}))
    capsys.readouterr()
    assert main(["eval-poses", str(out), str(other)]) == 2
    err = capsys.readouterr().err
    assert str(other) in err and "file_path" in err and "Traceback" not in err


def test_poses_stage_writes_a_colmap_binary_model_pycolmap_reads(photos_run):
    """poses/sparse/0 is a COLMAP binary model of the undistorted images: pycolmap reads it back with
    the same registered images as cameras.json (file names under images/), the same poses and
    intrinsics, and the same number of sparse points as points.npy. Both files hold the same float64
    numbers, so the only error is the c2w inversion: ~1e-12 on unit-scale poses, bound 1e-9."""
    import pycolmap

    from pipeline.pose_eval import cameras_from_reconstruction

    _, out = photos_run
    model = out / "poses" / "sparse" / "0"
    assert {"cameras.bin", "images.bin", "points3D.bin"} <= {p.name for p in model.iterdir()}
    rec = pycolmap.Reconstruction(str(model))
    _, cams, data = load_cameras_json(out / "poses" / "cameras.json")
    image_names = [f["file"].split("/", 1)[1] for f in data["frames"]]
    assert sorted(rec.image(i).name for i in rec.reg_image_ids()) == sorted(image_names)
    assert all((out / "poses" / "images" / n).is_file() for n in image_names)
    _, read = cameras_from_reconstruction(rec, image_names)
    assert np.abs(read.c2w - cams.c2w).max() < 1e-9
    assert np.allclose(read.fx, cams.fx) and np.allclose(read.cx, cams.cx)  # the same doubles: defaults
    assert (read.width == cams.width).all() and (read.height == cams.height).all()
    assert rec.num_points3D() == len(np.load(out / "poses" / "points.npy"))


def test_the_poses_stage_model_as_input_gives_the_photos_run_its_box_and_depth_rays(photos_run, tmp_path):
    """poses/ of a photos run, read back as a COLMAP input: the ingest stage passes its sparse points
    and their observations on (the same count as the poses stage's), so the frame stage bounds the
    scene from the same points as the photos run did. The box's corners are percentiles of the same
    points under the same similarity, computed from the cameras in another order: equal to ~1e-12 of
    the box, bound 1e-9."""
    cap, out = photos_run
    assert main(["run", str(cap / "images"), "--out", str(out), "--outputs", "frame"]) == 0  # poses reused
    again = tmp_path / "again"
    assert main(["run", str(out / "poses"), "--out", str(again), "--outputs", "frame"]) == 0
    ingest = next((again / "cache" / "ingest").iterdir())
    assert len(np.load(ingest / "observations.npy")) == len(np.load(out / "poses" / "observations.npy"))
    box = np.array(json.loads((again / "frame" / "scene.json").read_text())["aabb"])
    want = np.array(json.loads((out / "frame" / "scene.json").read_text())["aabb"])
    assert np.abs(box - want).max() < 1e-9 * np.abs(want).max()
