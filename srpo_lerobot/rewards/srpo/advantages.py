"""Progress increments D_t and standardised advantages A_t = (D_t - mu) / sigma (paper eq. 17),
optionally with mu and sigma taken per bin of the episode's time fraction."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class AdvantageConfig:
    # 0: the paper's one-step increment D_t = R_t - R_{t-1} (D_0 = 0, nothing happened before
    # the first frame). k >= 1: the chunk increment R_{t+k} - R_t (clamped to the episode's last
    # frame, as LeRobot's RA-BC does), to match policies that act in chunks of k actions.
    horizon: int = 0
    # 1: one mean and std over all steps of all episodes (the paper). n > 1: a mean and std per
    # equal bin of the episode's time fraction t / (T - 1), a baseline for where in the task a
    # step is: progress in latent space rises fastest in the approach for every episode, which
    # otherwise draws AWR's weight to the approach and away from the grasp.
    time_bins: int = 1

    def __post_init__(self) -> None:
        if self.time_bins < 1:
            raise ValueError(f"--advantage.time_bins must be >= 1, got {self.time_bins}")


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


def time_bins(length: int, bins: int) -> np.ndarray:
    """Each step's bin of its episode's time fraction t / (T - 1), `bins` equal bins on [0, 1]."""
    fraction = np.arange(length) / max(length - 1, 1)
    return np.minimum((fraction * bins).astype(np.int64), bins - 1)


@dataclass
class BinnedDeltaMoments:
    """DeltaMoments per time-fraction bin (one bin: the global statistics of eq. 17)."""

    bins: int = 1

    def __post_init__(self) -> None:
        self.moments = [DeltaMoments() for _ in range(self.bins)]

    def update(self, deltas: np.ndarray) -> None:
        """Add one episode's increments."""
        deltas = np.asarray(deltas, dtype=np.float64)
        which = time_bins(len(deltas), self.bins)
        for b, moments in enumerate(self.moments):
            moments.update(deltas[which == b])

    def standardise(self, deltas: np.ndarray) -> np.ndarray:
        """One episode's advantages, each step against its own bin's mean and std."""
        deltas = np.asarray(deltas, dtype=np.float64)
        which = time_bins(len(deltas), self.bins)
        out = np.empty_like(deltas)
        for b, moments in enumerate(self.moments):
            out[which == b] = standardise(deltas[which == b], moments)
        return out

    def summary(self) -> dict[str, list[float]]:
        return {
            "delta_mean": [m.mean for m in self.moments],
            "delta_std": [m.std for m in self.moments],
        }
