"""One GRPO update of the token policy on a round's rollouts: the decisions gathered into a batch,
then clipped-surrogate epochs with a KL penalty to the reference policy."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from sim_xarm7.model import CAMERAS
from srpo_lerobot.rl.online.configuration import OnlineConfig
from srpo_lerobot.rl.online.grpo import (
    categorical_kl,
    clipped_surrogate,
    token_weights,
)
from srpo_lerobot.rl.online.rollouts import (
    OBS_KEYS,
    Rollout,
    observation_batch,
)


@dataclass
class DecisionBatch:
    """Every policy decision of the kept rollouts, flattened, with its rollout's advantage."""

    pixels: dict[str, np.ndarray]
    observations: dict[str, np.ndarray]
    tasks: list[str]
    tokens: torch.Tensor  # (M, chunk, dim)
    old_log_probs: torch.Tensor  # (M, chunk, dim)
    # (M, chunk, dim): weights of the tokens of executed actions (0 for the rest of the chunk)
    mask: torch.Tensor
    advantages: torch.Tensor  # (M, 1, 1)

    def __len__(self) -> int:
        return len(self.tokens)

    @classmethod
    def gather(
        cls, rollouts: list[Rollout], advantages: np.ndarray, loss_mean: str
    ) -> DecisionBatch:
        tokens = torch.from_numpy(np.concatenate([r.tokens for r in rollouts]))
        chunk, action_dim = tokens.shape[1:]
        executed = torch.from_numpy(np.concatenate([r.executed for r in rollouts]))
        step_mask = torch.arange(chunk)[None, :] < executed[:, None]
        weights = token_weights([r.executed.sum() * action_dim for r in rollouts], loss_mean)

        def per_decision(values) -> np.ndarray:
            return np.concatenate(
                [
                    np.full(len(r.tokens), v, dtype=np.float32)
                    for r, v in zip(rollouts, values, strict=True)
                ]
            )

        return cls(
            pixels={c: np.concatenate([r.pixels[c] for r in rollouts]) for c in CAMERAS},
            observations={
                k: np.concatenate([r.observations[k] for r in rollouts]) for k in OBS_KEYS
            },
            tasks=[r.task_description for r in rollouts for _ in range(len(r.tokens))],
            tokens=tokens,
            old_log_probs=torch.from_numpy(np.concatenate([r.log_probs for r in rollouts])),
            mask=(step_mask[..., None] * torch.from_numpy(per_decision(weights))[:, None, None])
            .expand(tokens.shape)
            .contiguous(),
            advantages=torch.from_numpy(per_decision(advantages))[:, None, None],
        )

    def select(self, index: torch.Tensor) -> tuple[dict, dict[str, torch.Tensor]]:
        """Raw observation batch and the training tensors of the decisions `index`."""
        i = index.numpy()
        observation = observation_batch(
            {c: v[i] for c, v in self.pixels.items()},
            {k: v[i] for k, v in self.observations.items()},
            [self.tasks[j] for j in i],
        )
        tensors = {
            "tokens": self.tokens[index],
            "old_log_probs": self.old_log_probs[index],
            "mask": self.mask[index],
            "advantages": self.advantages[index],
        }
        return observation, tensors


def update_policy(
    cfg: OnlineConfig,
    policy,
    reference,
    preprocessor,
    optimizer: torch.optim.Optimizer,
    decisions: DecisionBatch,
    round_index: int,
) -> dict:
    """Clipped surrogate + kl_coef * KL(pi || pi_ref) over the decisions, minibatched."""
    generator = torch.Generator().manual_seed(
        int(np.random.default_rng([cfg.seed, round_index, 1]).integers(2**31))
    )
    stats = {"policy_loss": [], "kl": [], "clip_fraction": []}
    policy.train()
    for _ in range(cfg.epochs):
        order = torch.randperm(len(decisions), generator=generator)
        for start in range(0, len(order), cfg.minibatch_size):
            observation, t = decisions.select(order[start : start + cfg.minibatch_size])
            batch = preprocessor(observation)
            log_probs, log_dist = policy.token_log_probs(batch, t["tokens"], cfg.temperature)
            with torch.no_grad():
                reference_log_dist = reference.log_distribution(batch, cfg.temperature)
            surrogate, clip_fraction = clipped_surrogate(
                log_probs,
                t["old_log_probs"],
                t["advantages"],
                t["mask"],
                cfg.clip_low,
                cfg.clip_high,
            )
            kl = categorical_kl(log_dist, reference_log_dist, t["mask"])
            loss = surrogate + cfg.kl_coef * kl
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.grad_clip_norm)
            optimizer.step()
            stats["policy_loss"].append(surrogate.item())
            stats["kl"].append(kl.item())
            stats["clip_fraction"].append(clip_fraction.item())
    policy.eval()
    return {k: float(np.mean(v)) for k, v in stats.items()}
