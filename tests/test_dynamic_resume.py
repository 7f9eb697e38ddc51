"""A dynamic run killed with SIGKILL in the middle of training and run again resumes from its
checkpoint and ends within 0.1 dB of an uninterrupted run (test_faults' machinery, the time axis
included: the checkpoint must carry the space-time planes and the time-cell schedule)."""

from __future__ import annotations

import subprocess
import sys

import pytest
from test_faults import ROOT, _assert_cache_consistent, _env, _psnr, _run_until

from examples.dynamic import make_dynamic_capture

TINY = [
    "train.iters=40",
    "train.time_budget_s=0",
    "train.checkpoint_every=10",
    "train.batch_rays=256",
    "train.max_side=16",
    "train.occupancy_resolution=16",
    "train.log_every=5",
    "train.eval_every=40",
    "evaluate.every=1",
]


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """6 training frames and 2 test frames of the animated scene at 16x16 (D-NeRF layout, times)."""
    return make_dynamic_capture(
        tmp_path_factory.mktemp("dynresume") / "cap", n_train=6, n_test=2, n_val=0, width=16, height=16
    )


def _cli(cap, out) -> list[str]:
    argv = [sys.executable, "-m", "pipeline.cli", "run", str(cap), "--out", str(out), "--views", "6"]
    argv += ["--outputs", "evaluate"]
    for s in TINY:
        argv += ["--set", s]
    return argv


def test_dynamic_run_killed_mid_training_resumes_within_a_tenth_of_a_db(capture, tmp_path):
    """Resuming restores the model (time planes included), the optimiser and the random state, so
    the resumed run differs from the uninterrupted one only by float reduction order, far below the
    0.1 dB the issue allows."""
    ref, out = tmp_path / "ref", tmp_path / "out"
    with open(tmp_path / "ref.log", "w") as ref_log:
        reference = subprocess.Popen(_cli(capture, ref), cwd=ROOT, env=_env(), stdout=ref_log, stderr=subprocess.STDOUT)
    mid_training = lambda: any((out / "cache" / ".work").glob("train-*/checkpoint.pt"))
    assert _run_until(_cli(capture, out), tmp_path / "out.log", mid_training), "finished before the kill"
    _assert_cache_consistent(out)
    assert not _run_until(_cli(capture, out), tmp_path / "out.log", lambda: False)
    assert reference.wait(timeout=300) == 0, (tmp_path / "ref.log").read_text()[-3000:]
    log = (tmp_path / "out.log").read_text()
    assert "resumed from checkpoint" in log and "rtrf-dynamic" in log
    _assert_cache_consistent(out)
    assert abs(_psnr(out) - _psnr(ref)) < 0.1
