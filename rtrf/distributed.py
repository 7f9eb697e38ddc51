"""One scene on several processes: data-parallel training (DDP) over the ray batch.

Every rank holds the whole model and draws the same random numbers (one seed, one generator per
rank kept in step); of each step's `batch_rays` rays rank r renders the slice r of `world` equal
slices, through the DistributedDataParallel wrapper, so backward averages the gradients over the
ranks: the mean of equal-sized slice means is the full batch's mean, the step one process takes.
Occupancy updates run on rank 0 and are broadcast; the wrapper is rebuilt with the optimiser after
each grid upsample (new parameter tensors). Backend: gloo on CPU, NCCL on CUDA.

`Shard` is what a `Trainer` calls through its distributed hooks (`Trainer.shard`); `Launch` starts
the other ranks of a run on this machine; under `torchrun` every rank runs the command, rank 0 the
pipeline, and the others `serve` the training jobs rank 0 sends them.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable
from dataclasses import dataclass, replace

import torch
import torch.distributed as dist
from torch import nn

from .rays import Rays
from .render import RenderOutput
from .sampling import Sampler


def backend_for(device: torch.device) -> str:
    return "nccl" if torch.device(device).type == "cuda" else "gloo"


class _Render(nn.Module):
    """The module DDP wraps: its forward is the model's training render, so the gradient hooks DDP
    installs see every parameter the render uses (calling the model directly would skip them)."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, *args, **kwargs) -> RenderOutput:
        """`model.render(*args, **kwargs)`: called through DDP by `Shard.forward`, which types them.

        Every parameter is tied into the colours with weight 0: the colour network runs only on
        samples whose weight passes `render.COLOR_THRESHOLD`, so on a step where no sample of a
        rank's slice does (early, while the field is transparent) it would be missing from that
        rank's graph, and DDP waits for a gradient of every parameter. The tie gives it a zero one.
        (DDP's find_unused_parameters is no way out: the smoothness and depth terms use the
        parameters outside this forward, which it refuses.)"""
        out = self.model.render(*args, **kwargs)
        tie = torch.stack([p.reshape(-1)[0] for p in self.model.parameters()]).sum() * 0.0
        return replace(out, rgb=out.rgb + tie)


@dataclass
class Slice:
    """This rank's part of one step's batch: rays [start, stop) of the batch_rays drawn."""

    start: int
    stop: int


class Shard:
    """One rank's view of a data-parallel training run (the process group must be initialised)."""

    def __init__(self, device: torch.device | str = "cpu") -> None:
        self.rank = dist.get_rank()
        self.world = dist.get_world_size()
        self.device = torch.device(device)
        self.ddp: nn.parallel.DistributedDataParallel | None = None

    def slice(self, batch: int) -> Slice:
        """This rank's rays of a batch of `batch` (it must divide evenly: equal slices average right)."""
        if batch % self.world:
            raise ValueError(f"batch_rays {batch} does not split evenly over {self.world} processes")
        n = batch // self.world
        return Slice(self.rank * n, (self.rank + 1) * n)

    def wrap(self, model: nn.Module) -> None:
        """A new DDP wrapper over `model`'s current parameters (after construction, an upsample, a
        restore or a resume); DDP's construction also broadcasts rank 0's parameters."""
        ids = [self.device.index or 0] if self.device.type == "cuda" else None
        self.ddp = nn.parallel.DistributedDataParallel(_Render(model), device_ids=ids)

    def local(
        self, idx: torch.Tensor, target: torch.Tensor, bg: torch.Tensor | None, sampler: Sampler
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, Sampler]:
        """This rank's slice of a step's ray indices idx (B,), targets (B, 3) and backgrounds (B, 3),
        and a sampler whose jitter is the slice's part of the jitter one process draws for all B
        rays. The shared generator advances by those B draws, so every rank stays in step."""
        s = self.slice(idx.shape[0])
        g = sampler.generator
        mine = torch.Generator().manual_seed(0)
        mine.set_state(g.get_state())
        if s.start:
            torch.rand(s.start, 1, generator=mine)  # the earlier ranks' jitter
        torch.rand(idx.shape[0], 1, generator=g)  # the whole batch's, as one process draws
        return (
            idx[s.start : s.stop],
            target[s.start : s.stop],
            None if bg is None else bg[s.start : s.stop],
            replace(sampler, generator=mine),
        )

    def forward(
        self,
        rays: Rays,
        sampler: Sampler,
        progress: float,
        background_rgb: torch.Tensor | None = None,
        distortion: bool = False,
    ) -> RenderOutput:
        """The training render through the DDP wrapper (its backward averages the gradients)."""
        return self.ddp(rays, sampler, progress, background_rgb=background_rgb, distortion=distortion)

    def occupancy_update(self, occupancy) -> Callable[..., float]:
        """`occupancy.update` (rtrf.occupancy.OccupancyGrid) as rank 0 runs it, its grid and the
        generator's state then broadcast, so every rank holds rank 0's result and random state;
        the function returns the occupied fraction."""

        def update(density_fn, step: float, threshold: float, generator: torch.Generator) -> float:
            if self.rank == 0:
                occupancy.update(density_fn, step, threshold, generator=generator)
            grid = occupancy.occupied.to(self.device, torch.uint8)
            state = generator.get_state().to(self.device)  # on the device: NCCL carries no CPU tensors
            dist.broadcast(grid, 0)
            dist.broadcast(state, 0)
            occupancy.occupied = grid.bool().to(occupancy.occupied.device)
            generator.set_state(state.cpu())
            return float(occupancy.occupied.float().mean())

        return update

    def all_agree(self, ok: bool) -> bool:
        """True only when `ok` on every rank (a step one rank skips, every rank skips)."""
        flag = torch.tensor([1.0 if ok else 0.0], device=self.device)
        dist.all_reduce(flag, op=dist.ReduceOp.MIN)
        return bool(flag.item() > 0)


def attach(trainer, shard: Shard) -> None:
    """Make `trainer` (an rtrf.trainer.Trainer, built and resumed) train as `shard`'s rank: its
    distributed hooks go through `shard`, its model through a new DDP wrapper (a collective: every
    rank attaches at the same point). The optimiser and its state are kept."""
    trainer.shard = shard
    shard.wrap(trainer.model)


# -- starting the ranks ------------------------------------------------------------------------------
def under_torchrun() -> bool:
    """True in a process `torchrun` started with more than one rank (WORLD_SIZE, RANK set)."""
    return int(os.environ.get("WORLD_SIZE", "1")) > 1 and "RANK" in os.environ


def torchrun_backend() -> str:
    """The group's backend under torchrun: gloo for CPU tensors (and the job messages), NCCL for
    CUDA ones where CUDA is present."""
    return "cpu:gloo,cuda:nccl" if torch.cuda.is_available() else "gloo"


def _join_torchrun() -> None:
    if not dist.is_initialized():
        dist.init_process_group(torchrun_backend())  # env:// from torchrun's MASTER_ADDR, RANK, ...


def send_job(job: Callable, args: tuple) -> None:
    """Rank 0 under torchrun: have every other rank (waiting in `serve`) run `job(rank, world, *args)`."""
    _join_torchrun()
    dist.broadcast_object_list([(job, args)], 0)


def serve() -> int:
    """Ranks 1.. under torchrun: run the jobs rank 0 sends (`send_job`) until it lets them go
    (`release`); returns the exit status, 0."""
    _join_torchrun()
    while True:
        msg = [None]
        dist.broadcast_object_list(msg, 0)
        if msg[0] is None:
            break
        job, args = msg[0]
        job(dist.get_rank(), dist.get_world_size(), *args)
    dist.destroy_process_group()
    return 0


def release() -> None:
    """Rank 0 under torchrun, at the end of its run: let the ranks in `serve` exit."""
    if under_torchrun() and dist.is_initialized():
        dist.broadcast_object_list([None], 0)
        dist.destroy_process_group()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rank_main(rank: int, world: int, port: int, backend: str, job: Callable, args: tuple) -> None:
    dist.init_process_group(backend, init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world)
    try:
        job(rank, world, *args)
    finally:
        dist.destroy_process_group()


class Launch:
    """Ranks 1..nproc-1 of a run, started on this machine with `job(rank, world, *args)` each;
    this process joins as rank 0. Use as a context manager around rank 0's training: on exit
    it waits for the other ranks and leaves the group. Under torchrun the group is torchrun's and
    `job` is not started (its other ranks run `rtrf-pipeline` themselves)."""

    def __init__(self, nproc: int, backend: str, job: Callable, args: tuple) -> None:
        if nproc < 2:
            raise ValueError("a distributed run needs at least 2 processes")
        self.nproc, self.backend, self.job, self.args = nproc, backend, job, args
        self.procs: list = []

    def __enter__(self) -> Launch:
        import torch.multiprocessing as mp

        port = _free_port()
        ctx = mp.get_context("spawn")
        for rank in range(1, self.nproc):
            p = ctx.Process(
                target=_rank_main, args=(rank, self.nproc, port, self.backend, self.job, self.args), daemon=True
            )
            p.start()
            self.procs.append(p)
        dist.init_process_group(self.backend, init_method=f"tcp://127.0.0.1:{port}", rank=0, world_size=self.nproc)
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        dist.destroy_process_group()
        for p in self.procs:
            p.join(timeout=None if exc_type is None else 30)
            if p.is_alive():
                p.terminate()
        failed = [p.exitcode for p in self.procs if p.exitcode]
        if failed and exc_type is None:
            raise RuntimeError(
                f"{len(failed)} of the other {self.nproc - 1} training processes failed (exit codes {failed})"
            )
