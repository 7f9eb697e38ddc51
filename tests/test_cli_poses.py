"""`eval-poses` and `export-poses`: a run's cameras written out and read back, and compared."""
import json

import numpy as np
import pytest

from pipeline.cli import main
from pipeline.pose_eval import load_reference
from rtrf.cameras import load_cameras_json


@pytest.fixture(scope="module")
def photos_run(tmp_path_factory):
    """Structure from motion on a 20-photo procedural orbit (320x240), with its ground truth."""
    from examples.procedural import make_capture

    root = tmp_path_factory.mktemp("poses")
    cap = make_capture(root / "capture", n_views=20, width=320, height=240)
    out = root / "out"
    assert main(["run", str(cap / "images"), "--out", str(out), "--outputs", "poses"]) == 0
    return cap, out


def test_eval_poses_against_ground_truth(photos_run, tmp_path):
    """The recovered poses of the orbit agree with the true cameras after similarity alignment:
    every image shared, median rotation error below 0.5 degrees, position error below 1 %."""
    cap, out = photos_run
    report = tmp_path / "err.json"
    assert main(["eval-poses", str(out), str(cap / "ground_truth" / "cameras.json"), "--json", str(report)]) == 0
    err = json.loads(report.read_text())
    assert err["n_shared"] == err["n_reference"] == 20
    assert err["rotation_median_deg"] < 0.5 and err["position_median_frac"] < 0.01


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
        assert np.allclose(cams.c2w[i], cams_b.c2w[j], atol=1e-6)
        assert np.allclose([cams.fx[i], cams.cx[i], cams.cy[i]], [cams_b.fx[j], cams_b.cx[j], cams_b.cy[j]], atol=1e-6)
    report = tmp_path / "err.json"
    assert main(["eval-poses", str(out), str(ref), "--json", str(report)]) == 0
    err = json.loads(report.read_text())
    assert err["rotation_max_deg"] < 1e-4 and err["position_median_frac"] < 1e-6


def test_eval_poses_bad_input_names_the_path(tmp_path, capsys):
    """A missing model path exits 2 with a message naming it."""
    code = main(["eval-poses", str(tmp_path / "missing"), str(tmp_path)])
    assert code == 2 and str(tmp_path / "missing") in capsys.readouterr().err
