"""Group-relative policy optimisation math for online SRPO (and plain GRPO), as pure functions.

A group is the G rollouts from one initial state. Advantages are rewards standardised within
their group; groups whose success rate lies outside a band carry (almost) no signal and are
skipped. The policy loss is PPO's clipped surrogate per action token with an asymmetric clip
range (DAPO's "clip-higher": 0.2 below, 0.28 above) plus beta * KL(pi || pi_ref) computed exactly
from the token distributions. Token masks may carry weights (`token_weights`): every executed token
alike (DAPO's token mean) or every rollout alike (GRPO's per-sequence mean).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor


def group_advantages(rewards: np.ndarray, group_ids: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """(r - mean_g) / (std_g + eps) within each group (unbiased std, as GRPO); singletons -> 0."""
    rewards = np.asarray(rewards, dtype=np.float64)
    group_ids = np.asarray(group_ids)
    out = np.zeros_like(rewards)
    for group in np.unique(group_ids):
        members = group_ids == group
        if members.sum() < 2:
            continue
        r = rewards[members]
        out[members] = (r - r.mean()) / (r.std(ddof=1) + eps)
    return out


def groups_in_success_band(
    success: np.ndarray, group_ids: np.ndarray, low: float = 0.1, high: float = 0.9
) -> np.ndarray:
    """Mask (N,) of rollouts whose group's success rate is within [low, high]."""
    if not 0 <= low <= high <= 1:
        raise ValueError(f"need 0 <= low <= high <= 1 for the success band, got [{low}, {high}]")
    success = np.asarray(success, dtype=np.float64)
    group_ids = np.asarray(group_ids)
    keep = np.zeros(len(success), dtype=bool)
    for group in np.unique(group_ids):
        members = group_ids == group
        rate = success[members].mean()
        keep[members] = low <= rate <= high
    return keep


LOSS_MEANS = ("token", "rollout")


def check_loss_mean_flag(loss_mean: str) -> None:
    """Refuse a --loss_mean that is not one of LOSS_MEANS (srpo-online and srpo-bench online)."""
    if loss_mean not in LOSS_MEANS:
        raise ValueError(f"--loss_mean={loss_mean!r} is not one of {LOSS_MEANS}")


def token_weights(executed_tokens: np.ndarray, loss_mean: str) -> np.ndarray:
    """Weight (N,) of each token of each of N rollouts, from their executed token counts (N,).

    `token`: 1 for every token, so a 200-step failure weighs 5x a 40-step success; `rollout`:
    1 / (the rollout's tokens), so each rollout's tokens sum to 1 whatever its length.
    """
    if loss_mean not in LOSS_MEANS:
        raise ValueError(f"Unknown loss mean {loss_mean!r}; choose one of {LOSS_MEANS}")
    executed_tokens = np.asarray(executed_tokens, dtype=np.float64)
    if np.any(executed_tokens < 1):
        raise ValueError("every rollout needs at least one executed token")
    if loss_mean == "token":
        return np.ones_like(executed_tokens)
    return 1.0 / executed_tokens


def masked_mean(values: Tensor, mask: Tensor) -> Tensor:
    """Mean of `values` over the entries where `mask` is true (or weighted by a float mask)."""
    mask = mask.to(values.dtype)
    return (values * mask).sum() / mask.sum().clamp_min(torch.finfo(values.dtype).tiny)


def clipped_surrogate(
    log_probs: Tensor,
    old_log_probs: Tensor,
    advantages: Tensor,
    mask: Tensor,
    clip_low: float = 0.2,
    clip_high: float = 0.28,
) -> tuple[Tensor, Tensor]:
    """PPO's clipped policy loss per token, averaged over `mask`; and the fraction clipped.

    `advantages` broadcast against the token log-probs (one advantage per rollout).
    """
    ratio = torch.exp(log_probs - old_log_probs)
    unclipped = ratio * advantages
    clipped = ratio.clamp(1.0 - clip_low, 1.0 + clip_high) * advantages
    loss = masked_mean(-torch.minimum(unclipped, clipped), mask)
    clip_fraction = masked_mean((clipped < unclipped).to(log_probs.dtype), mask)
    return loss, clip_fraction.detach()


def categorical_kl(log_p: Tensor, log_q: Tensor, mask: Tensor) -> Tensor:
    """Exact KL(p || q) per token from log-distributions (..., n_bins), averaged over `mask`."""
    kl = (log_p.exp() * (log_p - log_q)).sum(dim=-1)
    return masked_mean(kl, mask)
