"""`srpo_flow` policy: pi0's flow-matching action expert at a size that trains on a laptop CPU.

Prefix (read once per observation): CNN tokens of every camera view, hashed-word task tokens,
a state token (and an environment-state token when that feature is an input), mixed by a small
transformer encoder. Action expert: a transformer decoder over the `chunk_size` noisy actions
(fused with the flow time as in pi0's `embed_suffix`) that cross-attends to the prefix and
predicts the rectified-flow velocity. `forward(batch, reduction="none")` gives one loss per
sample with padded action steps masked, which is what advantage-weighted training needs.
"""

from __future__ import annotations

from collections import deque
from itertools import pairwise

import torch
import torch.nn.functional as F
from lerobot.policies import PreTrainedPolicy
from lerobot.policies.common.flow_matching import euler_integrate, sample_noise, sample_time_beta
from lerobot.policies.common.vla_utils import create_sinusoidal_pos_embedding
from lerobot.utils.constants import (
    ACTION,
    OBS_ENV_STATE,
    OBS_LANGUAGE_ATTENTION_MASK,
    OBS_LANGUAGE_TOKENS,
    OBS_STATE,
)
from torch import Tensor, nn

from srpo_lerobot.training.per_sample_loss import PER_SAMPLE_LOSSES, masked_mean_per_sample

from .configuration_srpo_flow import SRPOFlowConfig


class ViewEncoder(nn.Module):
    """Four stride-2 convs, pooled to a grid x grid map: (B, C, H, W) -> (B, grid^2, dim) tokens,
    each with a learned embedding of its grid cell, so the expert knows where things are."""

    def __init__(self, in_channels: int, width: int, grid: int, dim_model: int):
        super().__init__()
        channels = [in_channels, width, 2 * width, 2 * width, 2 * width]
        layers: list[nn.Module] = []
        for c_in, c_out in pairwise(channels):
            conv = nn.Conv2d(c_in, c_out, 3, stride=2, padding=1)
            layers += [conv, nn.GroupNorm(1, c_out), nn.GELU()]
        self.features = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(grid))
        self.proj = nn.Linear(channels[-1], dim_model)
        self.cell_embedding = nn.Parameter(0.02 * torch.randn(grid * grid, dim_model))

    def forward(self, images: Tensor) -> Tensor:
        cells = self.features(images).flatten(2).transpose(1, 2)  # (B, grid^2, C)
        return self.proj(cells) + self.cell_embedding


def transformer_layer_kwargs(config: SRPOFlowConfig) -> dict:
    """Pre-norm GELU layers, as in pi0's Gemma blocks."""
    return {
        "d_model": config.dim_model,
        "nhead": config.n_heads,
        "dim_feedforward": config.dim_feedforward,
        "dropout": config.dropout,
        "activation": "gelu",
        "batch_first": True,
        "norm_first": True,
    }


class SRPOFlowModel(nn.Module):
    """Prefix encoder + flow-matching action expert (pi0's `PI0Pytorch`, small and from scratch)."""

    def __init__(self, config: SRPOFlowConfig):
        super().__init__()
        self.config = config
        d = config.dim_model
        self.image_keys = list(config.image_features)
        if self.image_keys:
            in_channels = config.image_features[self.image_keys[0]].shape[0]
            self.view_encoder = ViewEncoder(
                in_channels, config.image_encoder_width, config.image_token_grid, d
            )
            self.view_embedding = nn.Parameter(0.02 * torch.randn(len(self.image_keys), 1, d))
        self.language_embedding = nn.Embedding(config.tokenizer_vocab_size, d, padding_idx=0)
        self.language_position = nn.Parameter(0.02 * torch.randn(config.tokenizer_max_length, d))
        state = config.robot_state_feature
        self.state_proj = nn.Linear(state.shape[0], d) if state is not None else None
        env_state = config.env_state_feature
        self.env_state_proj = nn.Linear(env_state.shape[0], d) if env_state is not None else None
        self.prefix_encoder = nn.TransformerEncoder(
            nn.TransformerEncoderLayer(**transformer_layer_kwargs(config)),
            config.n_prefix_layers,
            norm=nn.LayerNorm(d),
            enable_nested_tensor=False,
        )

        action_dim = config.action_feature.shape[0]
        self.action_in_proj = nn.Linear(action_dim, d)
        self.action_time_mlp_in = nn.Linear(2 * d, d)
        self.action_time_mlp_out = nn.Linear(d, d)
        self.action_position = nn.Parameter(0.02 * torch.randn(config.chunk_size, d))
        self.action_expert = nn.TransformerDecoder(
            nn.TransformerDecoderLayer(**transformer_layer_kwargs(config)),
            config.n_expert_layers,
            norm=nn.LayerNorm(d),
        )
        self.action_out_proj = nn.Linear(d, action_dim)

    def embed_prefix(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """Encoded prefix tokens (B, N, d) and their padding mask (B, N), True = padding."""
        if OBS_LANGUAGE_TOKENS not in batch:
            raise KeyError(
                f"{OBS_LANGUAGE_TOKENS} missing: run the batch through the srpo_flow preprocessor "
                "(make_pre_post_processors), which tokenises the `task` string"
            )
        tokens = batch[OBS_LANGUAGE_TOKENS]
        embeddings = [self.language_embedding(tokens) + self.language_position[: tokens.shape[1]]]
        for i, key in enumerate(self.image_keys):
            embeddings.append(self.view_encoder(batch[key]) + self.view_embedding[i])
        for proj, key in ((self.state_proj, OBS_STATE), (self.env_state_proj, OBS_ENV_STATE)):
            if proj is not None:
                embeddings.append(proj(batch[key])[:, None])
        prefix = torch.cat(embeddings, dim=1)
        # Only language tokens pad; image and state tokens are always there.
        prefix_padding = torch.zeros(prefix.shape[:2], dtype=torch.bool, device=prefix.device)
        prefix_padding[:, : tokens.shape[1]] = ~batch[OBS_LANGUAGE_ATTENTION_MASK].bool()
        prefix = self.prefix_encoder(prefix, src_key_padding_mask=prefix_padding)
        return prefix, prefix_padding

    def velocity(
        self,
        prefix: Tensor,
        prefix_padding: Tensor,
        x_t: Tensor,
        time: Tensor,
        action_padding: Tensor | None = None,
    ) -> Tensor:
        """The expert's velocity for noisy chunks x_t (B, T, A) at flow times `time` (B,).
        Padded action steps are hidden from the others, so their values cannot leak in."""
        action_emb = self.action_in_proj(x_t)
        time_emb = create_sinusoidal_pos_embedding(
            time,
            self.config.dim_model,
            min_period=self.config.min_period,
            max_period=self.config.max_period,
            device=time.device,
        ).to(action_emb.dtype)
        action_time = torch.cat([action_emb, time_emb[:, None].expand_as(action_emb)], dim=2)
        suffix = self.action_time_mlp_out(F.silu(self.action_time_mlp_in(action_time)))
        out = self.action_expert(
            suffix + self.action_position,
            prefix,
            tgt_key_padding_mask=action_padding,
            memory_key_padding_mask=prefix_padding,
        )
        return self.action_out_proj(out)

    def flow_matching_error(self, batch: dict[str, Tensor], noise: Tensor, time: Tensor) -> Tensor:
        """Squared velocity error (B, T, A) of the chunk `batch[ACTION]` at `noise`, `time`."""
        actions = batch[ACTION]
        t = time[:, None, None]
        x_t = t * noise + (1 - t) * actions
        prefix, prefix_padding = self.embed_prefix(batch)
        v_t = self.velocity(prefix, prefix_padding, x_t, time, batch.get("action_is_pad"))
        return F.mse_loss(v_t, noise - actions, reduction="none")

    @torch.no_grad()
    def sample_actions(self, batch: dict[str, Tensor], noise: Tensor) -> Tensor:
        """Euler-integrate the velocity from noise (t = 1) to actions (t = 0), prefix read once."""
        prefix, prefix_padding = self.embed_prefix(batch)
        return euler_integrate(
            lambda x_t, time: self.velocity(prefix, prefix_padding, x_t, time),
            noise,
            self.config.num_inference_steps,
        )


class SRPOFlowPolicy(PreTrainedPolicy):
    """A compact pi0-like flow-matching policy (see the module docstring)."""

    config_class = SRPOFlowConfig
    name = "srpo_flow"

    def __init__(self, config: SRPOFlowConfig, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.model = SRPOFlowModel(config)
        self.reset()

    def get_optim_params(self) -> dict:
        return self.parameters()

    def reset(self) -> None:
        """Forget queued actions; call whenever the environment is reset."""
        self._action_queue: deque[Tensor] = deque(maxlen=self.config.n_action_steps)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        """A (B, chunk_size, action_dim) chunk in normalised units; `noise` fixes the sample."""
        self.eval()
        if noise is None:
            tokens = batch[OBS_LANGUAGE_TOKENS]
            shape = (tokens.shape[0], self.config.chunk_size, self.config.action_feature.shape[0])
            noise = sample_noise(shape, tokens.device)
        return self.model.sample_actions(batch, noise)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor]) -> Tensor:
        """The next action (B, action_dim); a new chunk is sampled every `n_action_steps` calls."""
        self.eval()
        if not self._action_queue:
            actions = self.predict_action_chunk(batch)[:, : self.config.n_action_steps]
            self._action_queue.extend(actions.transpose(0, 1))
        return self._action_queue.popleft()

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """Flow-matching loss: the batch mean, or per sample (B,) with `reduction="none"`; each
        sample's loss is its mean squared velocity error over its non-padded action steps."""
        if reduction not in ("mean", "none"):
            raise ValueError(f"reduction must be 'mean' or 'none', got {reduction!r}")
        actions = batch[ACTION]
        noise = sample_noise(actions.shape, actions.device)
        time = sample_time_beta(
            actions.shape[0],
            actions.device,
            alpha=self.config.time_sampling_beta_alpha,
            beta=self.config.time_sampling_beta_beta,
            scale=self.config.time_sampling_scale,
            offset=self.config.time_sampling_offset,
        )
        error = self.model.flow_matching_error(batch, noise, time)
        is_pad = batch.get("action_is_pad")
        if is_pad is None:
            is_pad = torch.zeros(error.shape[:2], dtype=torch.bool, device=error.device)
        per_sample = masked_mean_per_sample(error, is_pad)
        loss = per_sample if reduction == "none" else per_sample.mean()
        return loss, {"flow_matching_loss": per_sample.mean().item()}


def srpo_flow_per_sample_loss(
    policy: SRPOFlowPolicy, batch: dict[str, Tensor]
) -> tuple[Tensor, dict[str, float]]:
    """srpo-train's per-sample loss: the policy's own `forward(reduction="none")`, no adapter."""
    return policy.forward(batch, reduction="none")


PER_SAMPLE_LOSSES[SRPOFlowPolicy.name] = srpo_flow_per_sample_loss
