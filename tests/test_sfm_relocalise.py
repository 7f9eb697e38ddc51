"""pipeline.sfm.relocalise on a synthetic reconstruction: a doubted camera is re-localised against
the confirmed cameras' points (whether the attempt had placed it wrongly or rightly), and one whose
matches fit no pose is left out with the reason."""

from __future__ import annotations

import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap")

from examples.procedural import orbit_cameras  # noqa: E402
from pipeline.pose_eval import rotation_angle_deg  # noqa: E402
from pipeline.sfm.relocalise import MIN_INLIER_RATIO, leave_one_out, relocalise  # noqa: E402

N_VIEWS, N_POINTS, W, H = 8, 400, 320, 240
NOISE_PX = 0.3
HALF_SIZE, DISTANCE = 0.6, 4.0
# A pose fitted to N points with pixel noise sigma at focal length f turns by about
# sigma / f / sqrt(N) radians, times distance / (std of the points' depth) for the rotation that a
# shift of the camera can mimic: 0.3 / 384 / 20 * 4 / (0.6 / sqrt(3)) rad = 0.026 deg. Ten times
# that is far from chance and still 60 times below the misplaced camera's 15 deg.
TOLERANCE_DEG = 10 * float(np.degrees(NOISE_PX / 384 / np.sqrt(N_POINTS) * DISTANCE / (HALF_SIZE / np.sqrt(3))))
DOUBTED = 3


def _rigid(c2w: np.ndarray):
    w2c = np.linalg.inv(c2w)
    return pycolmap.Rigid3d(pycolmap.Rotation3d(w2c[:3, :3]), w2c[:3, 3])


def _turned(c2w: np.ndarray, deg: float) -> np.ndarray:
    """c2w turned by `deg` about the world z axis through the origin (a camera placed wrongly)."""
    a = np.radians(deg)
    r = np.eye(4)
    r[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return r @ c2w


def _scene(tmp_path, attempt_pose_error_deg: float, scramble_doubted: bool, isolate_doubted: bool = False):
    """(reconstruction, database path, true c2w (N_VIEWS, 4, 4)): every image sees every point
    (keypoint k of each image is point k, with pixel noise), every pair is verified with the
    matches k <-> k; image DOUBTED is placed `attempt_pose_error_deg` off in the model and, with
    `scramble_doubted`, its keypoints are random (its matches then fit no pose); with
    `isolate_doubted` the database holds no verified pair of image DOUBTED (nothing to test it by)."""
    rng = np.random.default_rng(0)
    cams = orbit_cameras(N_VIEWS, W, H)
    target = cams.c2w[0, :3, 3] + cams.c2w[0, :3, 2] * DISTANCE  # the look-at point
    xyz = target + rng.uniform(-HALF_SIZE, HALF_SIZE, (N_POINTS, 3))
    f = float(cams.fx[0])
    assert f == 384 and np.allclose(np.linalg.norm(cams.c2w[:, :3, 3] - target, axis=1), DISTANCE)
    camera = pycolmap.Camera.create_from_model_id(1, pycolmap.CameraModelId.PINHOLE, f, W, H)  # centred
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(camera)
    keypoints = []
    for i in range(N_VIEWS):
        w2c = np.linalg.inv(cams.c2w[i])
        p = xyz @ w2c[:3, :3].T + w2c[:3, 3]
        kp = p[:, :2] / p[:, 2:] * f + [W / 2, H / 2] + rng.normal(0, NOISE_PX, (N_POINTS, 2))
        assert (p[:, 2] > 0).all() and (kp > 0).all() and (kp < [W, H]).all()
        if scramble_doubted and i == DOUBTED:
            kp = rng.uniform([0, 0], [W, H], (N_POINTS, 2))
        keypoints.append(kp)
        image = pycolmap.Image(name=f"view_{i:03d}.jpg", keypoints=kp, camera_id=1, image_id=i + 1)
        pose = _turned(cams.c2w[i], attempt_pose_error_deg) if i == DOUBTED else cams.c2w[i]
        rec.add_image_with_trivial_frame(image, _rigid(pose))
    for k in range(N_POINTS):
        rec.add_point3D(xyz[k], pycolmap.Track([pycolmap.TrackElement(i + 1, k) for i in range(N_VIEWS)]))
    tmp_path.mkdir(parents=True, exist_ok=True)
    db_path = tmp_path / "sparse.db"  # the sparse feature set's database, as `ladder._Run` names it
    db = pycolmap.Database.open(str(db_path))
    matches = np.stack([np.arange(N_POINTS)] * 2, axis=1).astype(np.uint32)
    for a in range(N_VIEWS):
        for b in range(a + 1, N_VIEWS):
            if isolate_doubted and DOUBTED in (a, b):
                continue
            db.write_two_view_geometry(
                a + 1,
                b + 1,
                pycolmap.TwoViewGeometry(
                    config=pycolmap.TwoViewGeometryConfiguration.CALIBRATED, inlier_matches=matches
                ),
            )
    db.close()
    return rec, db_path, cams.c2w


def _error_deg(rec, image_id: int, c2w: np.ndarray) -> float:
    return float(rotation_angle_deg(rec.image(image_id).cam_from_world().rotation.matrix(), np.linalg.inv(c2w)[:3, :3]))


@pytest.mark.parametrize("attempt_pose_error_deg", [15.0, 0.0])
def test_a_doubted_camera_is_relocalised_onto_the_confirmed_points(tmp_path, attempt_pose_error_deg):
    """Placed 15 deg off by the attempt, the camera comes back within TOLERANCE_DEG of the truth;
    placed rightly (a camera that is disputed only because the other attempts erred), it stays."""
    rec, db_path, c2w = _scene(tmp_path, attempt_pose_error_deg, scramble_doubted=False)
    # the model as built: a float64 quaternion round trip and an atan2 angle, ~1e-13 degrees; 1e-6 is loose
    assert _error_deg(rec, DOUBTED + 1, c2w[DOUBTED]) == pytest.approx(attempt_pose_error_deg, abs=1e-6)
    done = relocalise(pycolmap, rec, db_path, [f"view_{DOUBTED:03d}.jpg"], 2.0, seed=0)
    assert list(done.kept) == [f"view_{DOUBTED:03d}.jpg"] and done.left_out == {}
    assert rec.num_reg_images() == N_VIEWS
    assert _error_deg(rec, DOUBTED + 1, c2w[DOUBTED]) < TOLERANCE_DEG
    for i in range(N_VIEWS):  # the confirmed cameras are held where the attempt placed them
        assert _error_deg(rec, i + 1, c2w[i]) < 1e-6 or i == DOUBTED  # held constant: as built (above)
    assert rec.image(DOUBTED + 1).num_points3D > MIN_INLIER_RATIO * N_POINTS


def test_a_doubted_camera_whose_matches_fit_no_pose_is_left_out(tmp_path):
    rec, db_path, _ = _scene(tmp_path, 15.0, scramble_doubted=True)
    done = relocalise(pycolmap, rec, db_path, [f"view_{DOUBTED:03d}.jpg"], 2.0, seed=0)
    assert done.kept == {} and list(done.left_out) == [f"view_{DOUBTED:03d}.jpg"]
    assert "fit one pose" in done.left_out[f"view_{DOUBTED:03d}.jpg"]
    assert rec.num_reg_images() == N_VIEWS - 1
    assert DOUBTED + 1 not in set(rec.reg_image_ids())


def _run_holding(rec, db_path, needed: int, lines: list[str]):
    """A `ladder._Run` whose ladder kept attempt "sparse" with the model `rec` (from `db_path`)."""
    from pipeline.sfm.ladder import _Run
    from pipeline.sfm.options import PosesConfig

    run = object.__new__(_Run)
    run.pycolmap, run.work_dir, run.options, run.log, run.labels, run.seed = (
        pycolmap,
        db_path.parent,
        PosesConfig(matcher="exhaustive"),
        lines.append,
        {},
        0,
    )
    run.names = [rec.image(i).name for i in sorted(rec.reg_image_ids())]
    run.order = {n: k for k, n in enumerate(run.names)}
    run.needed, run.timings, run.warnings = needed, {}, []
    run.models, run.attempts = {"sparse": rec}, [{"name": "sparse", "unconfirmed": [f"view_{DOUBTED:03d}"]}]
    return run


def test_the_ladder_names_a_camera_it_leaves_out_and_fails_when_too_few_remain(tmp_path):
    """`_Run.relocalise_doubted`, which `cross_check` calls for the kept attempt's unconfirmed
    cameras: a camera that cannot be re-localised is named in the log and the warnings and
    recorded in the attempt; when that leaves fewer than needed, structure from motion fails."""
    from pipeline.errors import PipelineError

    rec, db_path, _ = _scene(tmp_path, 15.0, scramble_doubted=True)
    lines: list[str] = []
    run = _run_holding(rec, db_path, N_VIEWS - 1, lines)
    run.relocalise_doubted("sparse", [f"view_{DOUBTED:03d}"])
    name = f"view_{DOUBTED:03d}.jpg"
    assert any(w.startswith(f"{name} left out of training") for w in run.warnings)
    assert any(name in line and "left out" in line for line in lines)
    assert list(run.attempts[0]["left_out"]) == [name] and run.attempts[0]["registered_after_relocalisation"] == 7

    rec, db_path, _ = _scene(tmp_path / "again", 15.0, scramble_doubted=True)
    with pytest.raises(PipelineError, match=f"{name}: .*leaving 7 of 8 photos"):
        _run_holding(rec, db_path, N_VIEWS, []).relocalise_doubted("sparse", [f"view_{DOUBTED:03d}"])


@pytest.mark.parametrize(
    "error_deg, scramble, isolate, agrees, untested",
    [
        (0.0, False, False, True, False),
        (15.0, False, False, False, False),
        (15.0, True, False, False, True),
        (15.0, False, True, False, True),
    ],
)
def test_leave_one_out_checks_a_camera_where_it_was_placed(tmp_path, error_deg, scramble, isolate, agrees, untested):
    """Placed rightly it agrees; placed 15 deg off it is refuted (its matches support another
    pose); with matches that fit no pose, or no verified pair, it is untested. The model is left
    as it was."""
    rec, db_path, _ = _scene(tmp_path, error_deg, scramble_doubted=scramble, isolate_doubted=isolate)
    name = f"view_{DOUBTED:03d}.jpg"
    verdict = leave_one_out(pycolmap, rec, db_path, [name], seed=0)[name]
    assert (verdict.agrees, verdict.untested) == (agrees, untested), verdict.why
    assert rec.num_reg_images() == N_VIEWS


def test_the_ladder_checks_in_place_when_most_cameras_are_unconfirmed(tmp_path):
    """Five of eight cameras unconfirmed (too few confirmed to re-localise against): each is checked
    where it was placed; the one placed 15 deg off is left out and named, the others stay; with all
    eight needed, structure from motion fails naming it."""
    from pipeline.errors import PipelineError

    stems = [f"view_{i:03d}" for i in range(DOUBTED, DOUBTED + 5)]
    rec, db_path, _ = _scene(tmp_path, 15.0, scramble_doubted=False)
    lines: list[str] = []
    run = _run_holding(rec, db_path, N_VIEWS - 1, lines)
    run.relocalise_doubted("sparse", stems)
    name = f"view_{DOUBTED:03d}.jpg"
    assert list(run.attempts[0]["left_out"]) == [name] and rec.num_reg_images() == N_VIEWS - 1
    assert sorted(run.attempts[0]["checked_in_place"]) == [f"{s}.jpg" for s in stems[1:]]
    assert any(w.startswith(f"{name} left out of training") for w in run.warnings)

    rec, db_path, _ = _scene(tmp_path / "again", 15.0, scramble_doubted=False)
    with pytest.raises(PipelineError, match=f"{name}: .*leaving 7 of 8 photos"):
        _run_holding(rec, db_path, N_VIEWS, []).relocalise_doubted("sparse", stems)
