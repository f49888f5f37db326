"""The speed of a point from its timed positions (the operator view's hand and end-effector speeds)."""

from __future__ import annotations

import collections

import numpy as np


class SpeedMeter:
    """Speed of a point, m/s: the secant ``|p(t) − p(t₀)| / (t − t₀)`` from the newest sample
    back to the newest one at least ``window_s`` older (or the oldest, at the start), which
    averages out the per-sample noise of an estimate."""

    def __init__(self, window_s: float) -> None:
        self.window_s = window_s
        self.samples: collections.deque[tuple[float, np.ndarray]] = collections.deque()

    def update(self, t_s: float, position_m) -> float | None:
        """Add a sample; the speed, or None until two samples span some time."""
        if self.samples and t_s <= self.samples[-1][0]:
            self.samples.clear()  # time went back: a restarted sender
        self.samples.append((t_s, np.asarray(position_m, dtype=float)))
        while len(self.samples) > 2 and t_s - self.samples[1][0] >= self.window_s:
            self.samples.popleft()
        t0, p0 = self.samples[0]
        if t_s <= t0:
            return None
        return float(np.linalg.norm(self.samples[-1][1] - p0) / (t_s - t0))

    def reset(self) -> None:
        self.samples.clear()
