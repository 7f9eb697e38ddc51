"""One scene on several processes (rtrf.distributed): gradients averaged through the DDP wrapper,
and a 2-process gloo run of the train stage that ends where the 1-process run does."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import fast_run_argv
from test_trainer import BOX, _cameras, _gradient_images

from rtrf.distributed import Launch, Shard, attach
from rtrf.fields import FieldConfig
from rtrf.model import SceneModel
from rtrf.sampling import Sampler
from rtrf.trainer import RayBank, TrainConfig, Trainer

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _trainer(density_shift: float = FieldConfig.density_shift) -> Trainer:
    torch.manual_seed(0)
    model = SceneModel(
        FieldConfig(channels=4, mlp_width=16, color_width=16, curriculum_start=1.0, density_shift=density_shift),
        BOX,
        [8, 8, 8],
        "learned",
        [8, 8, 8],
        max_samples=16,
    )
    cfg = TrainConfig(iters=10, batch_rays=64, upsample_at=[], occupancy_at=[], seed=3)
    return Trainer(model, cfg, RayBank.from_images(_cameras(), _gradient_images()))


def _grads(trainer: Trainer) -> torch.Tensor:
    return torch.cat(
        [p.grad.flatten() if p.grad is not None else torch.zeros(p.numel()) for p in trainer.model.parameters()]
    )


def _grad_job(rank: int, world: int, folder: Path, bypass: bool) -> None:
    """One step's gradients of rank `rank` into folder/grad_RANK.pt: the render through the DDP
    wrapper, or (bypass) the model called directly as nerfstudio #1847 does."""
    trainer = _trainer()
    shard = Shard()
    attach(trainer, shard)
    if bypass:
        shard.forward = trainer.model.render
    loss, _, _ = trainer._loss(0.5)
    loss.backward()
    torch.save(_grads(trainer), folder / f"grad_{rank}.pt")


def _two_rank_grads(tmp_path: Path, bypass: bool) -> tuple[torch.Tensor, torch.Tensor]:
    with Launch(2, "gloo", _grad_job, (tmp_path, bypass)):
        _grad_job(0, 2, tmp_path, bypass)
    return torch.load(tmp_path / "grad_0.pt"), torch.load(tmp_path / "grad_1.pt")


def test_gradients_are_averaged_over_the_ranks_only_through_the_wrapper(tmp_path):
    """Through the wrapper both ranks hold the same gradient, the full batch's one (rank r renders
    rays r*32..r*32+31 of the same 64 the single process draws, with the same jitter); with the
    wrapper bypassed each rank keeps its own half-batch gradient, and this test's check fails."""
    single = _trainer()
    loss, _, _ = single._loss(0.5)
    loss.backward()
    full = _grads(single)
    (tmp_path / "ddp").mkdir()
    g0, g1 = _two_rank_grads(tmp_path / "ddp", False)
    # float32: the two means of 32 rays averaged vs one mean of 64 differ by rounding, ~1e-7 relative
    # per addition over a few hundred samples: 1e-5 of the largest gradient is ample and far below
    # the half-batch differences (of the order of the gradient itself)
    atol = 1e-5 * float(full.abs().max())
    assert torch.allclose(g0, g1, atol=atol, rtol=0)
    assert torch.allclose(g0, full, atol=atol, rtol=0)
    (tmp_path / "bypass").mkdir()
    b0, b1 = _two_rank_grads(tmp_path / "bypass", True)
    assert not torch.allclose(b0, b1, atol=atol, rtol=0), "bypassed wrapper: the ranks' gradients should differ"
    assert torch.allclose((b0 + b1) / 2, full, atol=atol, rtol=0)  # the halves are the right halves


def test_shard_slices_and_jitter_match_one_process():
    """The slices tile the batch, their jitter is the single process's jitter for those rays, and
    the shared generator ends where the single process's does."""
    one = torch.Generator().manual_seed(5)
    whole = torch.rand(8, 1, generator=one)
    shard = Shard.__new__(Shard)  # rank and world without a process group
    parts, idx = [], []
    for rank in range(2):
        shard.rank, shard.world = rank, 2
        g = torch.Generator().manual_seed(5)
        i, _, _, sampler = shard.local(torch.arange(8), torch.zeros(8, 3), None, Sampler(0.1, 4, None, generator=g))
        parts.append(torch.rand(4, 1, generator=sampler.generator))
        idx.append(i)
        assert torch.equal(g.get_state(), one.get_state())
    assert torch.equal(torch.cat(parts), whole)
    assert torch.equal(torch.cat(idx), torch.arange(8))


def _train_job(rank: int, world: int, folder: Path, resume: bool) -> None:
    """20 steps on `world` ranks, checkpoints from rank 0 (every 10 steps: the one at step 10 is
    the last); `resume`: start from that checkpoint, as the train stage's ranks do. Rank 0 writes
    the final parameters to folder/final_{resume}.pt."""
    trainer = _trainer()
    trainer.cfg.iters, trainer.cfg.checkpoint_every = 20, 10
    trainer.checkpoint_path = folder / "ckpt.pt" if rank == 0 and not resume else None
    if resume:
        assert trainer.load_checkpoint(folder / "ckpt.pt") and trainer.step == 10
    attach(trainer, Shard())
    trainer.train()
    if rank == 0:
        torch.save(torch.cat([p.detach().flatten() for p in trainer.model.parameters()]), folder / f"final_{resume}.pt")


def _transparent_job(rank: int, world: int, folder: Path) -> None:
    """3 steps on `world` ranks of a field so transparent (density shift -60: sigma ~ e^-60) that
    no sample's weight passes the colour threshold, so the colour network is in no rank's graph."""
    trainer = _trainer(density_shift=-60.0)
    trainer.cfg.iters = 3
    attach(trainer, Shard())
    trainer.train()
    if rank == 0:
        (folder / "steps").write_text(str(trainer.step))


def test_a_step_that_leaves_the_colour_network_unused_trains_on_two_ranks(tmp_path):
    """While the field is transparent the colour network runs on no sample (render.COLOR_THRESHOLD):
    the wrapper must take such steps (the demo capture's first steps on --nproc 2 failed with DDP's
    'Expected to have finished reduction in the prior iteration')."""
    with Launch(2, "gloo", _transparent_job, (tmp_path,)):
        _transparent_job(0, 2, tmp_path)
    assert (tmp_path / "steps").read_text() == "3"


def test_two_rank_resume_ends_where_the_uninterrupted_run_does(tmp_path):
    """A 2-rank run resumed at step 10 from rank 0's checkpoint (model, optimiser, schedule and the
    shared generator's state) takes the uninterrupted run's steps 11..20: the same parameters (the
    gradient averages are the same sums in the same order, so to float rounding only)."""
    for resume in (False, True):
        with Launch(2, "gloo", _train_job, (tmp_path, resume)):
            _train_job(0, 2, tmp_path, resume)
    a, b = torch.load(tmp_path / "final_False.pt"), torch.load(tmp_path / "final_True.pt")
    # the same sums in the same order: equal but for float32 rounding of the restored state (a few ulp,
    # ~1e-7 of the largest parameter) carried through 10 Adam steps: 1e-6 of the largest parameter
    assert torch.allclose(a, b, atol=1e-6 * float(a.abs().max()), rtol=0)


@pytest.mark.slow
def test_two_gloo_processes_end_within_a_tenth_of_a_db_of_one(tmp_path):
    """The train stage on 1 and on 2 processes, same seed, same 256 rays per step, an occupancy
    update and a grid upsample on the way: the held-out PSNRs agree within 0.1 dB (the two runs take
    the same steps up to float rounding of the gradient average)."""
    from examples.procedural import make_capture
    from pipeline.cli import main

    cap = make_capture(tmp_path / "cap", n_views=10, width=64, height=48, layout="blender")
    sets = (
        "train.iters=40",
        "train.batch_rays=256",
        "train.max_samples=24",
        "train.upsample_at=[0.5]",
        "train.occupancy_at=[0.4]",
        "train.voxels_init=4096",
        "train.voxels_final=13824",
        "train.max_side=48",
        "train.eval_views=2",
        "train.checkpoint_every=25",
    )
    psnr = {}
    for n in (1, 2):
        out = tmp_path / f"out{n}"
        assert main(fast_run_argv(cap, out, "train", *sets) + ["--nproc", str(n)]) == 0
        summary = json.loads((out / "train" / "train.json").read_text())
        assert summary["steps"] == 40
        psnr[n] = summary["final_heldout_psnr"]
    # a requirement (issue 21's "within 0.1 dB"): the runs differ only by rounding of the gradient
    # average, which 40 steps of a tiny model do not grow to a visible difference
    assert np.isfinite(psnr[1]) and abs(psnr[1] - psnr[2]) < 0.1, psnr
