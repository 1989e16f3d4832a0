"""`srpo_tokens`: images + state + task -> a chunk of discrete action tokens, decoded in parallel.

The chunk's tokens are conditionally independent given the observation, so
log pi(chunk | obs) = sum over steps and dims of log softmax(logits / T)[token]: exact, which is
what the clipped policy-gradient objective of online SRPO needs (`token_log_probs`). Training on
demonstrations is per-token cross-entropy (`forward(batch, reduction="none")` gives one loss per
sample, padded chunk steps masked, so AWR / BC sample weighting applies).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from lerobot.policies import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE
from torch import Tensor, nn

from srpo_lerobot.policies.srpo_tokens.configuration_srpo_tokens import SRPOTokensConfig
from srpo_lerobot.policies.task_words import task_word_ids


def task_bags(tasks: list[str], vocab_size: int) -> tuple[Tensor, Tensor]:
    """Each task's hashed word ids (`task_words`), flat, and the offsets of each task's bag."""
    ids: list[int] = []
    offsets: list[int] = []
    for task in tasks:
        offsets.append(len(ids))
        ids.extend(task_word_ids(task, vocab_size))
    return torch.tensor(ids, dtype=torch.long), torch.tensor(offsets, dtype=torch.long)


def action_to_tokens(action: Tensor, n_bins: int) -> Tensor:
    """Normalised actions in [-1, 1] (clamped) -> bin indices in [0, n_bins)."""
    scaled = (action.clamp(-1.0, 1.0) + 1.0) * (n_bins / 2.0)
    return scaled.long().clamp_(0, n_bins - 1)


def tokens_to_action(tokens: Tensor, n_bins: int) -> Tensor:
    """Bin indices -> the normalised action at each bin's centre."""
    return (tokens.to(torch.float32) + 0.5) * (2.0 / n_bins) - 1.0


class CameraEncoder(nn.Module):
    """Four strided convs and a 4x4 pooled map -> one vector per image (B, 3, H, W) in [0, 1]."""

    def __init__(self, channels: int, out_dim: int):
        super().__init__()
        c = channels
        self.net = nn.Sequential(
            nn.Conv2d(3, c, 5, stride=2, padding=2),
            nn.GELU(),
            nn.Conv2d(c, c, 3, stride=2, padding=1),
            nn.GELU(),
            nn.Conv2d(c, c, 3, stride=2, padding=1),
            nn.GELU(),
            nn.Conv2d(c, c, 3, stride=2, padding=1),
            nn.GELU(),
            nn.AdaptiveAvgPool2d(4),
            nn.Flatten(),
            nn.Linear(c * 16, out_dim),
            nn.GELU(),
        )

    def forward(self, image: Tensor) -> Tensor:
        return self.net(image - 0.5)


class SRPOTokensPolicy(PreTrainedPolicy):
    config_class = SRPOTokensConfig
    name = "srpo_tokens"

    def __init__(self, config: SRPOTokensConfig, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.cameras = nn.ModuleDict(
            {
                key.replace(".", "_"): CameraEncoder(
                    config.image_channels, config.image_embedding_dim
                )
                for key in config.image_features
            }
        )
        width = config.image_embedding_dim * len(config.image_features)
        if config.robot_state_feature is not None:
            self.state_mlp = nn.Sequential(
                nn.Linear(config.robot_state_feature.shape[0], config.state_embedding_dim),
                nn.GELU(),
            )
            width += config.state_embedding_dim
        if config.use_env_state:
            if config.env_state_feature is None:
                raise ValueError(
                    "use_env_state=True but observation.environment_state is not an input"
                )
            self.env_state_mlp = nn.Sequential(
                nn.Linear(config.env_state_feature.shape[0], config.state_embedding_dim), nn.GELU()
            )
            width += config.state_embedding_dim
        self.task_embedding = nn.EmbeddingBag(
            config.task_vocab_size, config.task_embedding_dim, mode="mean"
        )
        width += config.task_embedding_dim
        self.trunk = nn.Sequential(
            nn.Linear(width, config.hidden_dim),
            nn.GELU(),
            nn.Linear(config.hidden_dim, config.hidden_dim),
            nn.GELU(),
        )
        self.n_tokens = config.chunk_size * config.action_dim
        self.head = nn.Linear(config.hidden_dim, self.n_tokens * config.n_bins)
        nn.init.normal_(self.head.weight, std=0.01)
        nn.init.zeros_(self.head.bias)
        self.reset()

    def get_optim_params(self) -> dict:
        return self.parameters()

    def reset(self) -> None:
        self._action_queue: deque[Tensor] = deque(maxlen=self.config.n_action_steps)

    def logits(self, batch: dict[str, Tensor]) -> Tensor:
        """Token logits (B, chunk_size, action_dim, n_bins) for a preprocessed batch."""
        parts = [
            self.cameras[key.replace(".", "_")](batch[key]) for key in self.config.image_features
        ]
        if self.config.robot_state_feature is not None:
            parts.append(self.state_mlp(batch[OBS_STATE]))
        if self.config.use_env_state:
            parts.append(self.env_state_mlp(batch[OBS_ENV_STATE]))
        size = len(parts[0])
        tasks = batch.get("task", [""] * size)
        if isinstance(tasks, str):
            tasks = [tasks] * size
        ids, offsets = task_bags(list(tasks), self.config.task_vocab_size)
        device = parts[0].device
        parts.append(self.task_embedding(ids.to(device), offsets.to(device)))
        hidden = self.trunk(torch.cat(parts, dim=-1))
        return self.head(hidden).view(
            size, self.config.chunk_size, self.config.action_dim, self.config.n_bins
        )

    def log_distribution(self, batch: dict[str, Tensor], temperature: float = 1.0) -> Tensor:
        """log softmax(logits / temperature) over bins, (B, chunk_size, action_dim, n_bins)."""
        if temperature <= 0:
            raise ValueError(f"temperature must be > 0 for a distribution, got {temperature}")
        return F.log_softmax(self.logits(batch) / temperature, dim=-1)

    def token_log_probs(
        self, batch: dict[str, Tensor], tokens: Tensor, temperature: float = 1.0
    ) -> tuple[Tensor, Tensor]:
        """Exact log pi(token) for every token (B, chunk, dim), and the full log-distribution."""
        log_dist = self.log_distribution(batch, temperature)
        return log_dist.gather(-1, tokens.unsqueeze(-1)).squeeze(-1), log_dist

    @torch.no_grad()
    def sample_tokens(
        self,
        batch: dict[str, Tensor],
        temperature: float,
        generator: torch.Generator | Sequence[torch.Generator] | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Tokens (B, chunk, dim) drawn at `temperature` (0 = argmax) and their log-probs.

        `generator` may be one generator per sample, so each sample's draws depend on its own
        seed only. The log-probs are under the distribution sampled from (T = 1 when greedy).
        """
        if temperature <= 0:
            tokens, log_probs, _ = self.greedy_decode(batch)
            return tokens, log_probs
        log_dist = self.log_distribution(batch, temperature)
        if generator is None or isinstance(generator, torch.Generator):
            flat = log_dist.exp().reshape(-1, self.config.n_bins)
            tokens = torch.multinomial(flat, 1, generator=generator).view(log_dist.shape[:-1])
        else:
            if len(generator) != len(log_dist):
                raise ValueError(f"{len(generator)} generators for a batch of {len(log_dist)}")
            tokens = torch.stack(
                [
                    torch.multinomial(
                        row.exp().reshape(-1, self.config.n_bins), 1, generator=g
                    ).view(row.shape[:-1])
                    for row, g in zip(log_dist, generator, strict=True)
                ]
            )
        return tokens, log_dist.gather(-1, tokens.unsqueeze(-1)).squeeze(-1)

    def forward(
        self, batch: dict[str, Tensor], reduction: str = "mean"
    ) -> tuple[Tensor, dict[str, float]]:
        """Token cross-entropy; `reduction="none"` gives one loss per sample (B,).

        Each sample's loss is the mean over the tokens of its non-padded chunk steps.
        """
        if reduction not in ("mean", "none"):
            raise ValueError(f"reduction must be 'mean' or 'none', got {reduction!r}")
        logits = self.logits(batch)
        targets = action_to_tokens(batch[ACTION], self.config.n_bins)
        ce = F.cross_entropy(logits.flatten(0, 2), targets.flatten(), reduction="none").view(
            targets.shape
        )
        pad = batch.get("action_is_pad")
        valid = (
            torch.ones(targets.shape[:2], dtype=ce.dtype, device=ce.device)
            if pad is None
            else (~pad).to(ce.dtype)
        )
        per_step = ce.mean(dim=-1)
        per_sample = (per_step * valid).sum(dim=1) / valid.sum(dim=1).clamp_min(1.0)
        accuracy = (
            (logits.argmax(-1) == targets).to(ce.dtype).mean(-1) * valid
        ).sum() / valid.sum().clamp_min(1.0)
        metrics = {"ce_loss": per_sample.mean().item(), "token_accuracy": accuracy.item()}
        if reduction == "none":
            return per_sample, metrics
        return per_sample.mean(), metrics

    @torch.no_grad()
    def greedy_decode(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
        """Greedy decoding from one forward pass: the argmax tokens (B, chunk, dim), their
        log-probs (T = 1) and the normalised actions to execute: the tokens' bin centres
        ("argmax") or each dimension's expected value over the bin centres ("mean"), as
        config.greedy_decoding says."""
        log_dist = self.log_distribution(batch, 1.0)
        tokens = log_dist.argmax(dim=-1)
        log_probs = log_dist.gather(-1, tokens.unsqueeze(-1)).squeeze(-1)
        if self.config.greedy_decoding == "argmax":
            return tokens, log_probs, tokens_to_action(tokens, self.config.n_bins)
        centres = tokens_to_action(torch.arange(self.config.n_bins), self.config.n_bins)
        return tokens, log_probs, (log_dist.exp() * centres.to(log_dist)).sum(-1)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """Normalised actions (B, chunk_size, action_dim) at the config's temperature (at 0,
        greedy_decode's)."""
        self.eval()
        if self.config.temperature <= 0:
            return self.greedy_decode(batch)[2]
        tokens, _ = self.sample_tokens(batch, self.config.temperature)
        return tokens_to_action(tokens, self.config.n_bins)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """One action per call, from a queue refilled with a new chunk every n_action_steps."""
        if not self._action_queue:
            chunk = self.predict_action_chunk(batch)[:, : self.config.n_action_steps]
            self._action_queue.extend(chunk.transpose(0, 1))
        return self._action_queue.popleft()
