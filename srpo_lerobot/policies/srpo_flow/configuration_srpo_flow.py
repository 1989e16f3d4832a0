"""Configuration of `srpo_flow`: a compact pi0-like flow-matching policy that trains on 2 CPU cores.

pi0's recipe (a prefix of image, language and state tokens; an action expert that turns noise into
an action chunk by rectified flow) at a size that needs no pretrained weights and no download: a
small CNN per camera view, a hashed-word task embedding learned from scratch, tiny transformers.
"""

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig, CosineDecayWithWarmupSchedulerConfig


@PreTrainedConfig.register_subclass("srpo_flow")
@dataclass
class SRPOFlowConfig(PreTrainedConfig):
    """Inputs: any `observation.images.*` views, `observation.state`, optionally
    `observation.environment_state`, and the `task` string (tokenised by the preprocessor).
    Output: `action` chunks of `chunk_size` steps, of which `n_action_steps` are executed.
    """

    n_obs_steps: int = 1
    chunk_size: int = 10
    n_action_steps: int = 10

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.MEAN_STD,
            "STATE": NormalizationMode.MEAN_STD,
            "ENV": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MEAN_STD,
        }
    )

    # Image encoder, shared by all views (a learned view embedding tells them apart): four
    # stride-2 convs of `image_encoder_width` channels, pooled to a grid x grid map of tokens.
    image_encoder_width: int = 32
    image_token_grid: int = 4

    # Task string: lower-cased words hashed into `tokenizer_vocab_size` ids (0 is padding),
    # at most `tokenizer_max_length` words; the embedding is learned from scratch.
    tokenizer_vocab_size: int = 1024
    tokenizer_max_length: int = 16

    # Transformers: the prefix encoder reads image, language and state tokens once per
    # observation; the action expert attends to its output at every denoising step.
    dim_model: int = 128
    n_heads: int = 4
    dim_feedforward: int = 256
    n_prefix_layers: int = 2
    n_expert_layers: int = 2
    dropout: float = 0.0

    # Rectified flow as in pi0 / openpi: x_t = t * noise + (1 - t) * actions, the expert predicts
    # the velocity noise - actions; t ~ Beta(alpha, beta) * scale + offset during training, and
    # `num_inference_steps` Euler steps from t = 1 to t = 0 at inference.
    num_inference_steps: int = 10
    time_sampling_beta_alpha: float = 1.5
    time_sampling_beta_beta: float = 1.0
    time_sampling_scale: float = 0.999
    time_sampling_offset: float = 0.001
    min_period: float = 4e-3
    max_period: float = 4.0

    # From scratch and small: 1e-3 memorised an 8-chunk batch ~3x faster than 3e-4 (measured).
    optimizer_lr: float = 1e-3
    optimizer_betas: tuple[float, float] = (0.9, 0.95)
    optimizer_eps: float = 1e-8
    optimizer_weight_decay: float = 1e-4
    optimizer_grad_clip_norm: float = 1.0
    # Cosine decay with linear warm-up; LeRobot shrinks both to fit runs shorter than decay_steps.
    scheduler_warmup_steps: int = 500
    scheduler_decay_steps: int = 30_000
    scheduler_decay_lr: float = 1e-4

    def __post_init__(self):
        super().__post_init__()
        if self.n_action_steps > self.chunk_size:
            raise ValueError(
                f"n_action_steps ({self.n_action_steps}) cannot exceed chunk_size "
                f"({self.chunk_size}): a chunk holds the actions that can be executed"
            )
        if self.tokenizer_vocab_size < 2:
            raise ValueError(
                f"tokenizer_vocab_size must be >= 2 (id 0 is padding), got {self.tokenizer_vocab_size}"
            )
        if self.n_obs_steps != 1:
            raise ValueError(
                f"srpo_flow reads one observation step, got n_obs_steps={self.n_obs_steps}"
            )
        if self.dim_model % self.n_heads != 0:
            raise ValueError(
                f"dim_model ({self.dim_model}) must be divisible by n_heads ({self.n_heads})"
            )
        if self.dim_model % 2 != 0:
            raise ValueError(
                f"dim_model ({self.dim_model}) must be even (sinusoidal time embedding)"
            )

    def validate_features(self) -> None:
        if not self.image_features and self.robot_state_feature is None:
            raise ValueError(
                "srpo_flow needs at least one `observation.images.*` view or `observation.state`"
            )
        if self.action_feature is None:
            raise ValueError("srpo_flow predicts `action`: it must be among the output features")
        channels = {ft.shape[0] for ft in self.image_features.values()}
        if len(channels) > 1:
            raise ValueError(f"All image views share one CNN: channel counts differ {channels}")

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            betas=self.optimizer_betas,
            eps=self.optimizer_eps,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> CosineDecayWithWarmupSchedulerConfig:
        return CosineDecayWithWarmupSchedulerConfig(
            peak_lr=self.optimizer_lr,
            decay_lr=self.scheduler_decay_lr,
            num_warmup_steps=self.scheduler_warmup_steps,
            num_decay_steps=self.scheduler_decay_steps,
        )

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        return None
