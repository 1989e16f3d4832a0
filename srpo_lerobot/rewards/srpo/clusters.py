"""Success strategies: DBSCAN clusters of a task's successful video embeddings, with eps from data.

The reference code's fixed eps=0.5 never clusters real latents (distinct points sit far apart in
high dimensions), leaving one centre in effect. Here eps is the `eps_quantile` quantile of each
success's distance to its (min_samples - 1)-th nearest other success (the k-distance rule of the
DBSCAN paper): with the default 0.9, nine successes in ten are core points, and strategies
separated by gaps wider than the typical neighbour spacing become separate clusters.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from sklearn.cluster import DBSCAN
from sklearn.metrics import pairwise_distances

from srpo_lerobot.rewards.srpo.progress import METRICS

METHODS = ("dbscan", "nearest_success", "mean")


@dataclass
class ClusterConfig:
    # dbscan: cluster centres (SRPO); nearest_success: every success is its own centre (paper's
    # "w/o cluster" ablation); mean: one centre, the mean of the task's successes.
    method: str = "dbscan"
    # DBSCAN's min_samples (--clusters.min_samples): successes a core point needs within eps,
    # itself included; it also sets the neighbour eps is read from. 2 splits one strategy into
    # small clusters more readily than 3 or more.
    min_samples: int = 2
    eps_quantile: float = 0.9


@dataclass
class SuccessClusters:
    """Centres (K, D) for one task plus what the clustering found."""

    centres: np.ndarray
    labels: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    eps: float | None = None
    n_clusters: int = 1
    n_noise: int = 0
    note: str = ""

    def summary(self) -> dict:
        return {
            "n_successes": len(self.labels),
            "n_clusters": self.n_clusters,
            "n_noise": self.n_noise,
            "eps": self.eps,
            "cluster_sizes": [int((self.labels == k).sum()) for k in range(self.n_clusters)]
            if self.n_clusters and len(self.labels)
            else [],
            "note": self.note,
        }


def pairwise(embeddings: np.ndarray, metric: str) -> np.ndarray:
    """Pairwise distances in the progress metric (l1 = mean absolute difference per dimension)."""
    if metric == "l1":
        return pairwise_distances(embeddings, metric="manhattan") / embeddings.shape[1]
    return pairwise_distances(embeddings, metric="euclidean")


def choose_eps(distance_matrix: np.ndarray, min_samples: int, quantile: float) -> float:
    """k-distance rule: `quantile` of the distance from each point to its (min_samples-1)-th neighbour."""
    if not 0 < quantile <= 1:
        raise ValueError(f"eps_quantile must be in (0, 1], got {quantile}")
    k = max(min_samples - 1, 1)
    d = distance_matrix.copy()
    np.fill_diagonal(d, np.inf)
    kth = np.sort(d, axis=1)[:, min(k, len(d) - 1) - 1]
    return float(np.quantile(kth, quantile))


def fit_success_clusters(
    embeddings: np.ndarray, metric: str = "l2", cfg: ClusterConfig | None = None
) -> SuccessClusters:
    """Centres of a task's success strategies from its successes' video embeddings (n, D)."""
    cfg = cfg or ClusterConfig()
    if metric not in METRICS:
        raise ValueError(f"Unknown metric {metric!r}; choose one of {METRICS}.")
    if cfg.method not in METHODS:
        raise ValueError(f"Unknown cluster method {cfg.method!r}; choose one of {METHODS}.")
    if cfg.min_samples < 1:
        raise ValueError(f"--clusters.min_samples={cfg.min_samples} must be >= 1 (DBSCAN's rule)")
    x = np.asarray(embeddings, dtype=np.float64)
    n = len(x)
    if n == 0:
        raise ValueError("fit_success_clusters needs at least one success embedding")
    if cfg.method == "nearest_success":
        return SuccessClusters(x.copy(), np.arange(n), None, n, 0, "every success is a centre")
    if n == 1 or cfg.method == "mean":
        note = "single success: one centre" if n == 1 else "mean of successes"
        return SuccessClusters(
            x.mean(axis=0, keepdims=True), np.zeros(n, dtype=int), None, 1, 0, note
        )
    matrix = pairwise(x, metric)
    eps = choose_eps(matrix, cfg.min_samples, cfg.eps_quantile)
    if eps <= 0:  # duplicates: everything within zero distance is one strategy
        eps = np.finfo(np.float64).tiny
    labels = DBSCAN(eps=eps, min_samples=cfg.min_samples, metric="precomputed").fit_predict(matrix)
    n_clusters = int(labels.max()) + 1
    n_noise = int((labels < 0).sum())
    if n_clusters == 0:
        return SuccessClusters(
            x.mean(axis=0, keepdims=True),
            labels,
            eps,
            1,
            n_noise,
            "no cluster formed: one centre, the mean",
        )
    centres = np.stack([x[labels == k].mean(axis=0) for k in range(n_clusters)])
    return SuccessClusters(centres, labels, eps, n_clusters, n_noise)
