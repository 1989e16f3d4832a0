"""`--policy.type=srpo_tokens`: importing this package registers the config with LeRobot and the
policy's per-sample loss with srpo-train (`--policy.discover_packages_path=srpo_lerobot.policies.srpo_tokens`)."""

from srpo_lerobot.policies.srpo_tokens.configuration_srpo_tokens import SRPOTokensConfig
from srpo_lerobot.training.per_sample_loss import PER_SAMPLE_LOSSES


def tokens_per_sample_loss(policy, batch):
    """Per-sample token cross-entropy, for srpo-train's weighted losses."""
    return policy.forward(batch, reduction="none")


PER_SAMPLE_LOSSES.setdefault("srpo_tokens", tokens_per_sample_loss)

__all__ = ["SRPOTokensConfig", "tokens_per_sample_loss"]
