"""RECAP-style advantage conditioning (pi*0.6), `--weighting=recap`: instead of weighting the
loss, every frame is imitated and the policy is told which actions were good.

Each training frame carries a binary indicator, +1 ("this action is good": its state-relative
SRPO advantage is above a quantile of the dataset's) or -1, replaced by 0 ("unknown") for a share
of the frames, as pi*0.6 / rewACT drop the advantage input. The indicator is one more dimension
of the policy's state input (observation.environment_state, else observation.state), appended
after normalisation by a processor step saved with the checkpoint, so LeRobot's ACT, Diffusion
and the project's policies take it unchanged. At inference the same step sets it to +1 ("good"),
with srpo-eval and lerobot-eval alike (the step is loaded from the checkpoint by its class path).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lerobot.configs.types import PipelineFeatureType, PolicyFeature
from lerobot.processor import ObservationProcessorStep

from srpo_lerobot.datasets.progress_file import load_progress

# The batch key srpo-train fills with each frame's indicator before the preprocessor runs.
INDICATOR_KEY = "observation.srpo_advantage_indicator"
CONDITIONED_FEATURES = ("observation.environment_state", "observation.state")


@dataclass
class RECAPConfig:
    """Which frames count as good, and how often the indicator is hidden during training."""

    # Frames whose state-relative advantage is above this quantile are "good": 0.3 marks the top
    # 70 percent good, rewACT's choice (pi*0.6 sets a per-task threshold the same way).
    quantile: float = 0.3
    # Share of training frames whose indicator is dropped to 0 ("unknown"), so the policy also
    # learns the unconditioned behaviour (pi*0.6 / rewACT use advantage dropout likewise).
    dropout: float = 0.3

    def __post_init__(self) -> None:
        if not 0.0 < self.quantile < 1.0:
            raise ValueError(f"--recap.quantile must be in (0, 1), got {self.quantile}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"--recap.dropout must be in [0, 1), got {self.dropout}")


def conditioned_feature(features: dict) -> str:
    """The state feature the indicator is appended to: the environment state when there is one."""
    for key in CONDITIONED_FEATURES:
        if key in features:
            return key
    raise ValueError(
        f"--weighting=recap appends its indicator to one of {list(CONDITIONED_FEATURES)}; the "
        f"policy reads none of them (its inputs: {sorted(features)}). Add one with "
        "--input_features, or use --weighting=awr_state."
    )


def with_indicator_dimension(features: dict[str, PolicyFeature], target: str, base_dim: int):
    """The policy's input features with `target` one dimension wider than in the dataset."""
    return {
        **features,
        target: replace(features[target], shape=(base_dim + 1, *features[target].shape[1:])),
    }


@dataclass
class AdvantageIndicatorStep(ObservationProcessorStep):
    """Appends the advantage indicator to `target` (after normalisation): the batch's own values in
    training, `inference_value` (+1, "good") when the batch has none, as in deployment."""

    target: str = "observation.environment_state"
    inference_value: float = 1.0

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        base = observation[self.target]
        given = observation.pop(INDICATOR_KEY, None)
        shape = (*base.shape[:-1], 1)
        if given is None:
            indicator = torch.full(
                shape, self.inference_value, dtype=base.dtype, device=base.device
            )
        else:  # one value per sample, broadcast over any observation time steps
            indicator = given.to(base).reshape(base.shape[0], *[1] * (base.dim() - 1))
            indicator = indicator.expand(shape)
        observation[self.target] = torch.cat([base, indicator], dim=-1)
        return observation

    def get_config(self) -> dict[str, Any]:
        return {"target": self.target, "inference_value": self.inference_value}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        observation = features.get(PipelineFeatureType.OBSERVATION, {})
        if self.target in observation:
            wider = with_indicator_dimension(
                observation, self.target, observation[self.target].shape[0]
            )
            features = {**features, PipelineFeatureType.OBSERVATION: wider}
        return features


def indicator_target(pretrained: Path) -> str | None:
    """The state feature a checkpoint's saved preprocessor appends the indicator to (None: the
    policy is not advantage-conditioned): the env provides that feature one dimension narrower."""
    config = Path(pretrained) / "policy_preprocessor.json"
    if not config.is_file():
        return None
    step_class = f"{AdvantageIndicatorStep.__module__}.{AdvantageIndicatorStep.__name__}"
    for step in json.loads(config.read_text()).get("steps", []):
        if step.get("class") == step_class:
            return step.get("config", {}).get("target", AdvantageIndicatorStep.target)
    return None


class AdvantageIndicator:
    """Each frame's indicator (+1 good, -1 not), looked up by global `index`, with dropout drawn
    from (seed, step) so a resumed run draws what an uninterrupted one would."""

    def __init__(self, index: np.ndarray, good: np.ndarray, threshold: float, cfg: RECAPConfig,
                 seed: int):  # fmt: skip
        table = torch.zeros(int(index.max()) + 1)
        table[torch.as_tensor(index)] = torch.as_tensor(np.where(good, 1.0, -1.0)).float()
        self.table, self.cfg, self.seed = table, cfg, seed
        self.good_share = float(np.mean(good))
        self.threshold = float(threshold)

    def batch_values(self, index: torch.Tensor, step: int) -> torch.Tensor:
        values = self.table[index.to(torch.long).cpu()]
        generator = torch.Generator().manual_seed(self.seed * 1_000_003 + step)
        dropped = torch.rand(len(values), generator=generator) < self.cfg.dropout
        return torch.where(dropped, torch.zeros_like(values), values)

    def get_stats(self) -> dict:
        return {"good_share": self.good_share, "threshold": self.threshold,
                "dropout": self.cfg.dropout}  # fmt: skip


def make_indicator(ctx, cfg: RECAPConfig, seed: int) -> AdvantageIndicator:
    """Good = the frame's awr_state ratio exp(A / beta) / Z(s) above the `quantile` of all frames:
    its SRPO advantage against what neighbouring episodes do in the same state."""
    from srpo_lerobot.training.weighting import state_relative_ratio

    progress = load_progress(ctx.progress_path, ctx.meta)
    ratio = state_relative_ratio(progress, ctx.awr, ctx.meta)
    threshold = float(np.quantile(ratio, cfg.quantile))
    return AdvantageIndicator(progress["index"].to_numpy(), ratio > threshold, threshold, cfg, seed)
