"""The train stage on `train.nproc` processes (`rtrf-pipeline run --nproc N`, or N ranks of
torchrun): this process is rank 0 (it alone logs, checkpoints and writes the model); ranks 1..N-1
are started here (or are torchrun's), each building the same model and rays and training its slice
of every batch (rtrf.distributed)."""

from __future__ import annotations

from pathlib import Path

import torch

from rtrf.distributed import Launch, Shard, attach, backend_for, send_job, under_torchrun
from rtrf.trainer import RayBank, Trainer

from ..errors import PipelineError
from .train_setup import setup_training


def train_on_ranks(
    trainer: Trainer, frame_entry: Path, views_entry: Path, image_dir: Path, params, log, progress
) -> None:
    """Train `trainer` (rank 0, already resumed where it could be) on params.train.nproc processes,
    or in this process alone when that is 1."""
    nproc = params.train.nproc
    if nproc == 1:
        trainer.train(progress)
        return
    if params.train.batch_rays % nproc:
        raise PipelineError(
            f"train.batch_rays {params.train.batch_rays} does not split evenly over {nproc} processes",
            f"use a multiple of {nproc}",
        )
    if trainer.device.type == "cuda" and nproc > torch.cuda.device_count() and not under_torchrun():
        raise PipelineError(
            f"--nproc {nproc} on CUDA needs {nproc} GPUs, this machine has {torch.cuda.device_count()}",
            "use one process per GPU, or --set train.device=cpu",
        )
    backend = backend_for(trainer.device)
    log(f"training on {nproc} processes ({backend}): {params.train.batch_rays // nproc} rays each per step")
    args = (frame_entry, views_entry, image_dir, params, trainer.checkpoint_path if trainer.step > 0 else None)
    if under_torchrun():  # the other ranks are torchrun's, waiting in rtrf.distributed.serve
        send_job(_rank_job, args)
        attach(trainer, Shard(trainer.device))
        trainer.train(progress)
        return
    with Launch(nproc, backend, _rank_job, args):
        attach(trainer, Shard(trainer.device))
        trainer.train(progress)


def _rank_job(
    rank: int, world: int, frame_entry: Path, views_entry: Path, image_dir: Path, params, checkpoint: Path | None
) -> None:
    """Rank `rank` (>= 1): the same model and rays as rank 0, no log, no checkpoint, no held-out
    subset; resumed from rank 0's checkpoint when rank 0 resumed from it."""
    su = setup_training(frame_entry, views_entry, image_dir, params, rank=rank, with_eval=False)
    trainer = Trainer(
        su.model,
        su.train_cfg,
        RayBank.from_images(su.train_cams, su.images, su.train_times),
        None,
        None,
        None,
        su.device,
        su.depth,
    )
    if checkpoint is not None and not trainer.load_checkpoint(checkpoint):
        raise RuntimeError(f"rank {rank}: cannot read the checkpoint {checkpoint} rank 0 resumed from")
    attach(trainer, Shard(su.device))
    trainer.train()
