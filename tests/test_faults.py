"""Real faults: `rtrf-pipeline run` killed with SIGKILL across its stages and resumed, a real full disk
(a small tmpfs), and an unexpected exception inside a stage turned into a message."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import TINY_SETS, as_sets

from pipeline import cache

ROOT = Path(__file__).resolve().parents[1]

# A tiny posed scene and a tiny training (as test_end_to_end's TINY): every stage runs for real in
# a few seconds each; 40 steps with a checkpoint every 10 leave room to kill training in the middle.
TINY = ["--preset", "fast", "--views", "4"] + as_sets(
    "train.iters=40",
    "train.checkpoint_every=10",
    "train.log_every=5",
    "train.eval_every=20",
    *TINY_SETS,
    "mesh.refine=0",
    "mesh.colors=field",
)
DETERMINISTIC = ["ingest", "frame", "views"]
"""Stages whose outputs are a function of their inputs alone: equal bit for bit after any resume."""


@pytest.fixture(scope="module")
def tiny_capture(tmp_path_factory) -> Path:
    """A 12-view Blender-layout capture at 64x48 (7 train, 2 val, 3 test): posed, no SfM."""
    from examples.procedural import make_capture

    return make_capture(tmp_path_factory.mktemp("tiny") / "capture", n_views=12, width=64, height=48, layout="blender")


def _cli(cap: Path, out: Path) -> list[str]:
    return [sys.executable, "-m", "pipeline.cli", "run", str(cap), "--out", str(out)] + TINY


def _env() -> dict:
    # one torch thread in every process, so the reference and the resumed runs compute alike
    return dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")


def _run_until(argv: list[str], log: Path, event, timeout: float = 120.0) -> bool:
    """Start `argv`; SIGKILL it as soon as `event()` holds (polled every 10 ms). True when killed,
    False when it exited first (its exit status must be 0)."""
    with open(log, "a") as f:
        p = subprocess.Popen(argv, cwd=ROOT, env=_env(), stdout=f, stderr=subprocess.STDOUT)
        t0 = time.monotonic()
        while p.poll() is None:
            if event():
                p.send_signal(signal.SIGKILL)
                p.wait()
                return True
            assert time.monotonic() - t0 < timeout, f"no exit within {timeout} s; log {log}"
            time.sleep(0.01)
    assert p.returncode == 0, log.read_text()[-3000:]
    return False


def _assert_cache_consistent(out: Path) -> None:
    """Every committed entry verifies against its manifest; every stage link and every state.json
    record points to such an entry (an interrupted stage leaves none of its own)."""
    for manifest in (out / "cache").glob("*/*/manifest.json"):
        assert cache.verify(manifest.parent)[0] is not None, manifest.parent
    for link in out.iterdir():
        if link.is_symlink():
            assert cache.verify(link.resolve())[0] is not None, link
    if (out / "state.json").exists():
        for name, record in json.loads((out / "state.json").read_text()).items():
            assert cache.verify(out / record["entry"])[0] is not None, name


def _files(entry: Path) -> dict[str, bytes]:
    """Every file of a stage's entry but its manifest and run times (which record when it ran)."""
    return {rel.as_posix(): (entry / rel).read_bytes() for rel in cache.tree_files(entry) if rel.name != cache.TIMINGS}


def _psnr(out: Path) -> float:
    return json.loads((out / "evaluate" / "metrics.json").read_text())["mean"]["psnr"]


def test_sigkill_at_every_stage_then_resume_matches_an_uninterrupted_run(tiny_capture, tmp_path):
    """SIGKILL after ingest, after views, in the middle of training (once a checkpoint exists),
    after evaluate and after the mesh (while the video renders), each time the same command run
    again: after every kill the cache is consistent, and the final outputs equal an uninterrupted
    run's, bit for bit for the deterministic stages, within 0.1 dB of held-out PSNR for training
    (resuming from a checkpoint restores the model, optimiser and random state, so the gap is what
    float reduction order allows, far below 0.1 dB)."""
    ref, out = tmp_path / "ref", tmp_path / "out"
    # the uninterrupted run alongside the killed ones (one torch thread each: two cores, half the time)
    with open(tmp_path / "ref.log", "w") as ref_log:
        reference = subprocess.Popen(
            _cli(tiny_capture, ref), cwd=ROOT, env=_env(), stdout=ref_log, stderr=subprocess.STDOUT
        )

    events = {
        "after ingest": lambda: (out / "ingest").is_symlink(),
        "after views": lambda: (out / "views").is_symlink(),
        "mid-training": lambda: any((out / "cache" / ".work").glob("train-*/checkpoint.pt")),
        "after evaluate": lambda: (out / "evaluate").is_symlink(),
        "during the video": lambda: (out / "mesh").is_symlink(),
    }
    for what, event in events.items():
        assert _run_until(_cli(tiny_capture, out), tmp_path / "out.log", event), f"finished before the kill {what}"
        _assert_cache_consistent(out)
        assert not (out / "report").exists(), what
    assert not _run_until(_cli(tiny_capture, out), tmp_path / "out.log", lambda: False)
    assert reference.wait(timeout=300) == 0, (tmp_path / "ref.log").read_text()[-3000:]
    _assert_cache_consistent(out)
    assert "resumed from checkpoint" in (tmp_path / "out.log").read_text()
    for stage in DETERMINISTIC:
        assert _files(out / stage) == _files(ref / stage), stage
    assert abs(_psnr(out) - _psnr(ref)) < 0.1
    for stage in ("mesh", "video", "report"):
        assert cache.verify((out / stage).resolve())[0] is not None
    assert set(_files(out / "video")) == set(_files(ref / "video"))


@pytest.fixture
def small_disk(tmp_path):
    """A 2 MiB tmpfs mounted at tmp_path/disk (unmounted after the test); skips where mounting is
    not permitted (not root, or no mount namespace rights)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root (the full-disk test runs in CI as root)")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(disk)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)


def test_real_full_disk_fails_with_the_message_and_leaves_the_cache_valid(tiny_capture, small_disk, helpers):
    """A run up to training on a 2 MiB filesystem filled up to 400 KB of free space (its entries
    need about 550 KB: ingest, frame and views about 180 KB, training about 370 KB: its checkpoints
    and model) stops with the full-disk message, exit 2; no partial entry is left (every entry and
    record verifies, no temporary folder); after space is freed the same command succeeds, reusing
    what finished. (torch's own file writer reported a full disk as a RuntimeError; rtrf writes
    torch files from memory, so the OSError is seen.)"""
    out = small_disk / "out"
    filler = small_disk / "filler"
    free = os.statvfs(small_disk).f_bavail * os.statvfs(small_disk).f_frsize
    filler.write_bytes(b"\0" * (free - 400_000))
    argv = ["run", str(tiny_capture), "--out", str(out), "--outputs", "train"] + TINY
    res = helpers.run_main(argv)
    assert res.code == 2, res.err[-3000:]
    assert "the disk is full" in res.err and "free space" in res.err and "Traceback" not in res.err
    _assert_cache_consistent(out)
    assert not any((out / "cache" / ".tmp").iterdir()) if (out / "cache" / ".tmp").exists() else True
    finished = set(json.loads((out / "state.json").read_text())) if (out / "state.json").exists() else set()
    filler.unlink()
    res = helpers.run_main(argv)
    assert res.code == 0, res.err[-3000:]
    actions = helpers.stage_actions(res.out)
    assert all(actions[s][0] == "reused" for s in finished) and actions["train"][0] == "ran", actions
    _assert_cache_consistent(out)
    assert (out / "train" / "model.pt").is_file()


def test_unexpected_exception_in_a_stage_is_a_message_with_the_traceback_in_the_log(
    tiny_capture, tmp_path, monkeypatch, helpers
):
    """A ZeroDivisionError raised inside the frame stage: exit 1, a message naming the stage, where
    it was raised, the stage's input entry and settings, the log file and a fix, and no traceback;
    OUT/log.txt holds the traceback; with --debug it is printed too."""
    import pipeline.stages as stages_mod

    real_build = stages_mod.build_stages

    def failing_build(plan):
        built = real_build(plan)
        for s in built:
            if s.name == "frame":
                s.run = lambda ctx: 1 / 0
        return built

    monkeypatch.setattr(stages_mod, "build_stages", failing_build)
    out = tmp_path / "out"
    argv = ["run", str(tiny_capture), "--out", str(out), "--outputs", "frame"] + TINY
    res = helpers.run_main(argv)
    assert res.code == 1
    assert "stage frame failed: unexpected ZeroDivisionError" in res.err
    assert "raised at tests/test_faults.py" in res.err
    assert f"stage input: ingest {out / 'cache' / 'ingest'}" in res.err and "frame.* keys" in res.err
    assert f"written to {out / 'log.txt'}" in res.err and "--debug" in res.err and "fix:" in res.err
    assert "Traceback" not in res.err
    log = (out / "log.txt").read_text()
    assert "Traceback" in log and "ZeroDivisionError" in log and "run " + str(tiny_capture) in log
    res = helpers.run_main(["--debug"] + argv)
    assert res.code == 1 and "Traceback" in res.err and "stage frame failed" in res.err
    res = helpers.run_main(argv + ["--debug"])  # also after the verb
    assert res.code == 1 and "Traceback" in res.err
