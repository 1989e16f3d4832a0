"""Configuration of `srpo_tokens`: a discrete-action-token policy with exact log-probabilities.

Each action dimension of each step in the chunk is one token over `n_bins` uniform bins of the
MIN_MAX-normalised action range [-1, 1]; all tokens of a chunk are decoded in parallel from one
observation embedding (images + state + task), so log p(chunk) is an exact sum of categorical
log-probabilities, as the SRPO paper chose for its policy gradient.
"""

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig

# greedy_decoding values: the most likely bin, or the expected value over the bins
GREEDY_DECODINGS = ("argmax", "mean")


@PreTrainedConfig.register_subclass("srpo_tokens")
@dataclass
class SRPOTokensConfig(PreTrainedConfig):
    n_obs_steps: int = 1
    # Actions predicted per observation (tokens per chunk = chunk_size * action dim).
    chunk_size: int = 8
    # Actions of a chunk executed before the policy is queried again.
    n_action_steps: int = 8
    # Bins per action dimension over the normalised range [-1, 1].
    n_bins: int = 256

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MEAN_STD,
            "ENV": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MIN_MAX,
        }
    )

    # Architecture: one small CNN per camera, an MLP on the state, a hashed bag-of-words task
    # embedding, a shared trunk and one linear head that emits every token's logits at once.
    image_channels: int = 32
    image_embedding_dim: int = 128
    state_embedding_dim: int = 64
    # Task words are hashed into this many embedding rows (no tokenizer download).
    task_vocab_size: int = 1024
    task_embedding_dim: int = 64
    hidden_dim: int = 256
    # Read observation.environment_state (TCP position + task keypoints relative to the TCP, what
    # a perception stack reports); off by default: images + joint state only.
    use_env_state: bool = False

    # select_action: 0 = greedy decoding; > 0 = sample at this temperature.
    temperature: float = 0.0
    # Greedy decoding (temperature 0, and srpo-online's held-out rollouts): "argmax" executes
    # each dimension's most likely bin; "mean" its expected value over the bins' distribution,
    # which varies smoothly with the state where the argmax jumps between bins learnt from other
    # layouts. Sampling (temperature > 0) draws tokens either way.
    greedy_decoding: str = "argmax"

    optimizer_lr: float = 3e-4
    optimizer_weight_decay: float = 1e-4
    optimizer_grad_clip_norm: float = 1.0

    def __post_init__(self):
        super().__post_init__()
        if self.n_action_steps > self.chunk_size:
            raise ValueError(
                f"n_action_steps ({self.n_action_steps}) must be <= chunk_size ({self.chunk_size})"
            )
        if self.n_obs_steps != 1:
            raise ValueError(
                f"srpo_tokens reads one observation step, got n_obs_steps={self.n_obs_steps}"
            )
        if self.task_vocab_size < 2:
            raise ValueError(
                f"task_vocab_size must be >= 2 (id 0 is padding), got {self.task_vocab_size}"
            )
        if self.n_bins < 2:
            raise ValueError(f"n_bins must be >= 2, got {self.n_bins}")
        if self.greedy_decoding not in GREEDY_DECODINGS:
            raise ValueError(
                f"greedy_decoding must be one of {GREEDY_DECODINGS}, got {self.greedy_decoding!r}"
            )
        if self.temperature < 0:
            raise ValueError(f"temperature must be >= 0 (0 = greedy), got {self.temperature}")

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        if not self.image_features and self.robot_state_feature is None:
            raise ValueError(
                "srpo_tokens needs at least one camera (observation.images.*) or observation.state "
                "among its input features."
            )
        if self.action_feature is None:
            raise ValueError("srpo_tokens needs an `action` output feature.")

    @property
    def action_dim(self) -> int:
        return self.action_feature.shape[0]

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> list:
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        return None
