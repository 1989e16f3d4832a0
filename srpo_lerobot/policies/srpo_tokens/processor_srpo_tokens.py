"""Pre/post processors of `srpo_tokens`: LeRobot's default pipeline (rename, batch, device,
normalise; unnormalise, to CPU). Actions are MIN_MAX-normalised to [-1, 1], the range the
token bins cover; the task string passes through untouched and is hashed inside the model."""

from typing import Any

import torch
from lerobot.processor import (
    PolicyAction,
    PolicyProcessorPipeline,
    make_default_pre_post_processors,
)

from srpo_lerobot.policies.srpo_tokens.configuration_srpo_tokens import SRPOTokensConfig


def make_srpo_tokens_pre_post_processors(
    config: SRPOTokensConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    return make_default_pre_post_processors(config, dataset_stats)
