"""Per-step self-referential progress R_t from prefix embeddings (SRPO paper, appendix B).

Successes are measured against their own full-video embedding (min-max: farthest prefix -> 0,
the whole video -> 1). Failures are measured against the nearest success-cluster centre. Two
failure normalisations (`FAILURE_REWARDS`):
- `sigmoid` (the training reward): standardised against the task's failures,
  R_t = alpha * sigmoid((mu_f - d_t) / sigma_f), mu_f, sigma_f the mean and std of the failures'
  full-video distances, so a failure's final value equals the trajectory-level SRPO reward.
- `episode_max` (the paper's benchmark protocol, appendix B): R_t = 1 - d_t / max_t d_t, the
  farthest prefix -> 0 and zero distance -> 1, per episode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FAILURE_REWARDS = ("sigmoid", "episode_max")
METRICS = ("l2", "l1")


def running_mean(features: np.ndarray) -> np.ndarray:
    """The mean-pooled video embedding of every prefix."""
    return np.cumsum(features, axis=0) / np.arange(1, len(features) + 1)[:, None]


def running_extremes(features: np.ndarray) -> np.ndarray:
    """Running per-dimension maximum and minimum side by side: each approaches its full-video value
    monotonically, so a success's distance to its own video never increases (it stays level only
    while no dimension reaches a new extreme, e.g. in a pause)."""
    return np.concatenate(
        [np.maximum.accumulate(features, axis=0), np.minimum.accumulate(features, axis=0)], axis=1
    )


def running_mean_extremes(features: np.ndarray) -> np.ndarray:
    """Mean and extremes side by side (mean + max pooling): the extremes' distance never grows, and
    the mean still moves where the extremes are level."""
    return np.concatenate([running_mean(features), running_extremes(features)], axis=1)


# How per-step features (T, D) become prefix embeddings; `last` keeps the current frame only (the
# paper's pixel baseline).
AGGREGATIONS = {
    "mean": running_mean,
    "extremes": running_extremes,
    "mean_extremes": running_mean_extremes,
    "last": lambda features: features,
}


def causal_prefix_embeddings(features: np.ndarray, aggregation: str = "mean") -> np.ndarray:
    """Embedding of the context [0..t] for every t from per-step features, in O(T)."""
    features = np.asarray(features, dtype=np.float64)
    if features.ndim != 2 or len(features) == 0:
        raise ValueError(f"features must be a non-empty (T, D) array, got shape {features.shape}")
    if aggregation not in AGGREGATIONS:
        raise ValueError(
            f"Unknown aggregation {aggregation!r}; choose one of {list(AGGREGATIONS)}."
        )
    return AGGREGATIONS[aggregation](features)


def distances(embeddings: np.ndarray, references: np.ndarray, metric: str = "l2") -> np.ndarray:
    """Distance of each row of `embeddings` (T, D) to its nearest row of `references` (K, D).

    `l1` is the mean absolute difference per dimension (the pixel baseline's L1 per pixel).
    """
    return nearest_reference(embeddings, references, metric)[0]


def nearest_reference(
    embeddings: np.ndarray, references: np.ndarray, metric: str = "l2"
) -> tuple[np.ndarray, np.ndarray]:
    """(distance, index) of each row's nearest reference: which success cluster a step is near."""
    embeddings = np.atleast_2d(np.asarray(embeddings, dtype=np.float64))
    references = np.atleast_2d(np.asarray(references, dtype=np.float64))
    if embeddings.shape[1] != references.shape[1]:
        raise ValueError(
            f"embedding width {embeddings.shape[1]} != reference width {references.shape[1]}"
        )
    out = np.empty((len(embeddings), len(references)))
    for k, ref in enumerate(references):
        diff = embeddings - ref
        if metric == "l2":
            out[:, k] = np.sqrt(np.einsum("td,td->t", diff, diff))
        elif metric == "l1":
            out[:, k] = np.abs(diff).mean(axis=1)
        else:
            raise ValueError(f"Unknown metric {metric!r}; choose one of {METRICS}.")
    return out.min(axis=1), out.argmin(axis=1)


def success_progress(distance_to_own_video: np.ndarray) -> np.ndarray:
    """Min-max normalised closeness to the episode's own full video: farthest -> 0, closest -> 1."""
    d = np.asarray(distance_to_own_video, dtype=np.float64)
    span = d.max() - d.min()
    if span <= 0:
        return np.ones_like(d)
    return (d.max() - d) / span


@dataclass(frozen=True)
class FailureScale:
    """Standardisation of distances to success for one task, fitted on its failures' videos."""

    mean: float
    std: float
    count: int

    @classmethod
    def fit(
        cls, final_distances: np.ndarray, spread_distances: np.ndarray | None = None
    ) -> FailureScale:
        """Mean and std of the failures' full-video distances.

        `spread_distances` (e.g. every rollout's, successes included) replaces the failures' own
        std when given, so alike failures are not stretched over the whole sigmoid. With fewer
        than two distances (or identical ones) the std is undefined; the mean itself is used as
        the scale, so z = 1 - d / mean (zero distance -> z = 1).
        """
        d = np.asarray(final_distances, dtype=np.float64)
        if len(d) == 0:
            raise ValueError("FailureScale.fit needs at least one failure distance")
        spread = d if spread_distances is None else np.asarray(spread_distances, np.float64)
        mean = float(d.mean())
        std = float(spread.std()) if len(spread) > 1 else 0.0
        if std <= 1e-12 * max(abs(mean), 1.0):
            std = max(abs(mean), 1e-12)
        return cls(mean=mean, std=std, count=len(d))


def failure_progress(
    distance_to_success: np.ndarray, scale: FailureScale, alpha: float = 0.8
) -> np.ndarray:
    """alpha * sigmoid(z) with z = (mu_f - d) / sigma_f: closer than the typical failure -> z > 0."""
    z = (scale.mean - np.asarray(distance_to_success, dtype=np.float64)) / scale.std
    return alpha / (1.0 + np.exp(-np.clip(z, -500, 500)))


def failure_progress_episode_max(distance_to_success: np.ndarray) -> np.ndarray:
    """Appendix-B normalisation: 1 - d / max(d) within the episode (farthest -> 0, zero distance -> 1)."""
    d = np.asarray(distance_to_success, dtype=np.float64)
    top = d.max()
    return np.ones_like(d) if top <= 0 else 1.0 - d / top
