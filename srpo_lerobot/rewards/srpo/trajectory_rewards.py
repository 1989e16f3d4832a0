"""Trajectory-level rewards for online SRPO: one embedding per rollout, one reward per rollout.

Successes score 1.0. Failures score alpha * sigmoid(z), z = (mu_f - d) / sigma_f, from the
distance d of their video embedding to the nearest success-cluster centre of the same batch
(mu_f, sigma_f over those failures). The clustering, distances and the alpha * sigmoid(z) map are
the progress model's own (`clusters`, `progress`), so online and offline SRPO score alike.
`binary` is plain GRPO's 0/1 reward. `sim_progress` is an ablation with privileged information:
the same map with the sim's ground truth (the most stage progress a failure reached) in place of
the latent distance, i.e. SRPO with a perfect ranking of failures, an upper bound for encoders.

`failure_scale` picks sigma: `failures` (the paper) always spreads a batch's failures over the
sigmoid, even when they all fail the same way and their differences are encoder noise; `batch`
takes the std of every rollout's distance (successes included), so failures are spread only as
far as they differ on the scale of the success-failure gap.

`references` (the paper's Fig. 9 ablation) replaces the batch's successes as what the clusters
are fitted on: fixed external successes (e.g. recorded demonstrations) embedded with the same
encoder, so failures are graded even in a batch with no success.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from srpo_lerobot.rewards.srpo.clusters import ClusterConfig, fit_success_clusters
from srpo_lerobot.rewards.srpo.progress import FailureScale, distances, failure_progress

# Rewards computed from video embeddings (trajectory_rewards), and every --reward of srpo-online.
EMBEDDING_REWARDS = ("srpo", "binary")
REWARDS = (*EMBEDDING_REWARDS, "sim_progress")
FAILURE_SCALES = ("failures", "batch")
NO_SUCCESS_NOTE = "no success in the batch: rewards stay binary"


@dataclass
class TrajectoryRewards:
    """Rewards (N,) for one task's rollouts and what the clustering found."""

    rewards: np.ndarray
    n_clusters: int
    # Why the rewards are binary although SRPO was asked for (e.g. no success to refer to).
    note: str = ""
    cluster_summary: dict | None = None
    # Whether the failures got graded rewards (not 0/1): what --keep_failed_groups=auto reads.
    graded: bool = False


def trajectory_rewards(
    embeddings: np.ndarray,
    success: np.ndarray,
    reward: str = "srpo",
    alpha: float = 0.8,
    metric: str = "l2",
    clusters: ClusterConfig | None = None,
    failure_scale: str = "failures",
    references: np.ndarray | None = None,
) -> TrajectoryRewards:
    """Rewards of one task's rollouts from their video embeddings (N, D) and success flags (N,).

    The success clusters come from the batch's successes, or from `references` (R, D) when
    given. With no success to refer to the rewards stay binary (noted).
    """
    if reward not in EMBEDDING_REWARDS:
        raise ValueError(f"Unknown reward {reward!r}; choose one of {EMBEDDING_REWARDS}.")
    check_failure_scale(failure_scale)
    success = np.asarray(success, dtype=bool)
    embeddings = np.asarray(embeddings, dtype=np.float64)
    if embeddings.ndim != 2 or len(embeddings) != len(success):
        raise ValueError(
            f"need one embedding per rollout: embeddings {embeddings.shape}, {len(success)} flags"
        )
    if reward == "binary":
        return TrajectoryRewards(success.astype(np.float64), n_clusters=0)
    if references is not None:
        references = np.asarray(references, dtype=np.float64)
        if (
            references.ndim != 2
            or references.shape[1] != embeddings.shape[1]
            or not len(references)
        ):
            raise ValueError(
                f"need one or more reference embeddings of the rollouts' size: references "
                f"{references.shape}, embeddings {embeddings.shape}"
            )
    elif not success.any():
        return TrajectoryRewards(success.astype(np.float64), 0, note=NO_SUCCESS_NOTE)
    found = fit_success_clusters(
        embeddings[success] if references is None else references, metric, clusters
    )
    to_success = distances(embeddings, found.centres, metric)
    rewards = graded_rewards(to_success, success, alpha, failure_scale)
    return TrajectoryRewards(
        rewards, found.n_clusters, cluster_summary=found.summary(), graded=not success.all()
    )


def sim_progress_rewards(
    max_progress: np.ndarray,
    success: np.ndarray,
    alpha: float = 0.8,
    failure_scale: str = "failures",
) -> TrajectoryRewards:
    """Rewards from the sim's most reached stage progress (N,): SRPO's map, a perfect ranking.

    Failures score alpha * sigmoid(z) with z standardising their progress as SRPO standardises
    distances (same sigma rule), so only the ranking differs from `srpo`; a batch with no success
    stays binary, as SRPO's does.
    """
    check_failure_scale(failure_scale)
    success = np.asarray(success, dtype=bool)
    progress = np.asarray(max_progress, dtype=np.float64)
    if progress.shape != success.shape:
        raise ValueError(f"need one progress per rollout: {progress.shape} vs {success.shape}")
    if not success.any():
        return TrajectoryRewards(success.astype(np.float64), 0, note=NO_SUCCESS_NOTE)
    # -progress is a distance: the less progress, the farther from success
    rewards = graded_rewards(-progress, success, alpha, failure_scale)
    return TrajectoryRewards(rewards, 0, graded=not success.all())


def graded_rewards(
    to_success: np.ndarray, success: np.ndarray, alpha: float, failure_scale: str
) -> np.ndarray:
    """Successes 1.0, failures alpha * sigmoid(z) of their distance to success (N,), z's sigma
    over the failures or, with failure_scale `batch`, over every rollout."""
    rewards = success.astype(np.float64)
    if success.all():
        return rewards
    spread = to_success if failure_scale == "batch" else None
    scale = FailureScale.fit(to_success[~success], spread)
    rewards[~success] = failure_progress(to_success[~success], scale, alpha)
    return rewards


def check_failure_scale(failure_scale: str) -> None:
    """Refuse a failure scale not in FAILURE_SCALES (here and in srpo-online's --failure_scale)."""
    if failure_scale not in FAILURE_SCALES:
        raise ValueError(
            f"Unknown failure_scale {failure_scale!r} (--failure_scale); choose one of"
            f" {FAILURE_SCALES}."
        )
