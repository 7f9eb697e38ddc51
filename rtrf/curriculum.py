"""The channel-wise curriculum of RTRF ("Eq. 3" as the reference implements it)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class ChannelCurriculum:
    """Fades the C channels of each plane component in over training progress.

    start, end: training progress (0..1) at which the first channel starts and the last finishes.
    channels: C per component; components: how many (the weights repeat per component).
    """

    start: float
    end: float
    channels: int
    components: int = 3

    def is_identity(self, progress: float | None) -> bool:
        return progress is None or self.start == self.end or progress < 0 or progress >= 1

    def weights(self, progress: float | None) -> torch.Tensor | None:
        """(components * C,) float32 weights at `progress`, or None where the curriculum is the identity.

        alpha = (p - start) / (end - start) * C;  w_k = (1 - cos(pi * clamp(alpha - k, 0, 1))) / 2.
        """
        if self.is_identity(progress):
            return None
        alpha = (progress - self.start) / (self.end - self.start) * self.channels
        k = torch.arange(self.channels, dtype=torch.float64)
        w = (1 - torch.cos(math.pi * (alpha - k).clamp(0, 1))) / 2
        return w.repeat(self.components).float()

    def active_channels(self, progress: float | None) -> int:
        """How many channels per component have a non-zero weight (all when identity)."""
        w = self.weights(progress)
        if w is None:
            return self.channels
        return int((w[: self.channels] > 0).sum())
