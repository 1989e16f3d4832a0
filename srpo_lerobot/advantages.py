"""Progress increments D_t and standardised advantages A_t = (D_t - mu) / sigma (paper eq. 17)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class AdvantageConfig:
    # 0: the paper's one-step increment D_t = R_t - R_{t-1} (D_0 = 0, nothing happened before
    # the first frame). k >= 1: the chunk increment R_{t+k} - R_t (clamped to the episode's last
    # frame, as LeRobot's RA-BC does), to match policies that act in chunks of k actions.
    horizon: int = 0


def progress_delta(progress: np.ndarray, horizon: int = 0) -> np.ndarray:
    """Per-step increment of one episode's progress curve."""
    r = np.asarray(progress, dtype=np.float64)
    if horizon < 0:
        raise ValueError(f"horizon must be >= 0, got {horizon}")
    if horizon == 0:
        return np.diff(r, prepend=r[:1])
    future = np.minimum(np.arange(len(r)) + horizon, len(r) - 1)
    return r[future] - r


@dataclass
class DeltaMoments:
    """Streaming mean and std of increments over all steps of all episodes (Chan's update)."""

    count: int = 0
    mean: float = 0.0
    m2: float = 0.0

    def update(self, values: np.ndarray) -> None:
        values = np.asarray(values, dtype=np.float64)
        n = len(values)
        if n == 0:
            return
        batch_mean = float(values.mean())
        batch_m2 = float(((values - batch_mean) ** 2).sum())
        total = self.count + n
        delta = batch_mean - self.mean
        self.mean += delta * n / total
        self.m2 += batch_m2 + delta**2 * self.count * n / total
        self.count = total

    @property
    def std(self) -> float:
        return float(np.sqrt(self.m2 / self.count)) if self.count else 0.0


def standardise(deltas: np.ndarray, moments: DeltaMoments, eps: float = 1e-8) -> np.ndarray:
    """A_t = (D_t - mu) / sigma with the global statistics; sigma floored at eps."""
    return (np.asarray(deltas, dtype=np.float64) - moments.mean) / max(moments.std, eps)
