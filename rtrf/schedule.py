"""Schedules expressed in training progress p in [0, 1], so an iteration count and a time
budget drive the same run: p = step / iters, or p = elapsed / budget (the larger, when both are set)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class EventSchedule:
    """Events at fixed progress points; `due` reports each one once, in order."""

    points: list[float]
    next_index: int = 0

    def due(self, progress: float) -> list[int]:
        fired = []
        while self.next_index < len(self.points) and progress >= self.points[self.next_index]:
            fired.append(self.next_index)
            self.next_index += 1
        return fired


def decayed_lr(base: float, progress: float, since: float, final_factor: float) -> float:
    """Exponential decay to `final_factor` over a whole run, restarted at progress `since`."""
    return base * final_factor ** max(0.0, progress - since)


def faded(start: float, end: float, progress: float) -> float:
    """A weight falling (or rising) geometrically from `start` at progress 0 to `end` at 1, both
    above 0 (`start` itself when the two are equal, 0 included): start * (end / start) ** progress."""
    return start if start == end else decayed_lr(start, min(progress, 1.0), 0.0, end / start)
