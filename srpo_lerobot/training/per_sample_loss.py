"""Per-sample training losses for LeRobot's ACT and Diffusion policies.

Their `forward` returns a batch-mean loss, which cannot carry per-sample weights. These adapters
compute the same objectives per sample (padded actions masked via `action_is_pad`, ACT's KL term
per sample too), so the trainer can form sum(w * l) / sum(w).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F
from lerobot.policies import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_IMAGES
from torch import Tensor, nn

PerSampleLoss = Callable[[PreTrainedPolicy, dict[str, Tensor]], tuple[Tensor, dict[str, float]]]


def masked_mean_per_sample(error: Tensor, action_is_pad: Tensor) -> Tensor:
    """Mean of `error` (B, T, D) over the non-padded steps of each sample -> (B,)."""
    valid = (~action_is_pad).unsqueeze(-1).to(error.dtype)
    num_valid = valid.sum(dim=(1, 2)) * error.shape[-1]
    return (error * valid).sum(dim=(1, 2)) / num_valid.clamp_min(1)


def act_per_sample_loss(policy: PreTrainedPolicy, batch: dict[str, Tensor]):
    """ACT's L1 action loss plus kl_weight * KL(q(z|a,s) || N(0, I)), per sample."""
    config = policy.config
    if config.image_features:
        batch = dict(batch)
        batch[OBS_IMAGES] = [batch[key] for key in config.image_features]
    actions_hat, (mu, log_sigma_x2) = policy.model(batch)
    l1 = masked_mean_per_sample(
        F.l1_loss(batch[ACTION], actions_hat, reduction="none"), batch["action_is_pad"]
    )
    metrics = {"l1_loss": l1.mean().item()}
    if config.use_vae and log_sigma_x2 is not None:
        kld = (-0.5 * (1 + log_sigma_x2 - mu.pow(2) - log_sigma_x2.exp())).sum(-1)
        metrics["kld_loss"] = kld.mean().item()
        return l1 + config.kl_weight * kld, metrics
    return l1, metrics


def diffusion_per_sample_loss(policy: PreTrainedPolicy, batch: dict[str, Tensor]):
    """Diffusion's denoising MSE per sample (same noise draws as `DiffusionModel.compute_loss`)."""
    config = policy.config
    diffusion = policy.diffusion
    if config.image_features:
        batch = dict(batch)
        for key in config.image_features:
            if config.n_obs_steps == 1 and batch[key].ndim == 4:
                batch[key] = batch[key].unsqueeze(1)
        batch[OBS_IMAGES] = torch.stack([batch[key] for key in config.image_features], dim=-4)
    global_cond = diffusion._prepare_global_conditioning(batch)
    trajectory = batch[ACTION]
    eps = torch.randn(trajectory.shape, device=trajectory.device)
    timesteps = torch.randint(
        low=0,
        high=diffusion.noise_scheduler.config.num_train_timesteps,
        size=(trajectory.shape[0],),
        device=trajectory.device,
    ).long()
    noisy_trajectory = diffusion.noise_scheduler.add_noise(trajectory, eps, timesteps)
    pred = diffusion.unet(noisy_trajectory, timesteps, global_cond=global_cond)
    targets = {"epsilon": eps, "sample": trajectory}
    if config.prediction_type not in targets:
        raise ValueError(f"Unsupported prediction type {config.prediction_type}")
    error = F.mse_loss(pred, targets[config.prediction_type], reduction="none")
    is_pad = batch["action_is_pad"]
    if not config.do_mask_loss_for_padding:
        is_pad = torch.zeros_like(is_pad)
    loss = masked_mean_per_sample(error, is_pad)
    return loss, {"mse_loss": loss.mean().item()}


PER_SAMPLE_LOSSES: dict[str, PerSampleLoss] = {
    "act": act_per_sample_loss,
    "diffusion": diffusion_per_sample_loss,
}


def get_per_sample_loss(policy_type: str) -> PerSampleLoss:
    """The per-sample loss registered for `policy_type`, or an error listing the known policies."""
    if policy_type not in PER_SAMPLE_LOSSES:
        raise ValueError(
            f"Unknown --policy.type={policy_type!r} for weighted training; known policies: "
            f"{', '.join(PER_SAMPLE_LOSSES)}"
        )
    return PER_SAMPLE_LOSSES[policy_type]


class PerSampleLossModel(nn.Module):
    """A policy whose forward returns per-sample losses, so DDP wraps the call that trains it."""

    def __init__(self, policy: PreTrainedPolicy):
        super().__init__()
        self.policy = policy
        self.policy_type = policy.config.type

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        return get_per_sample_loss(self.policy_type)(self.policy, batch)
