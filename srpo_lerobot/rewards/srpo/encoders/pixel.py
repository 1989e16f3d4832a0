"""The paper's pixel-level baseline: each frame's pixels, L1 to the final frame (no aggregation)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from srpo_lerobot.rewards.srpo.encoders.base import Encoder, EncoderConfig, register_encoder


@dataclass
class PixelEncoderConfig(EncoderConfig):
    pass


@register_encoder("pixel", PixelEncoderConfig)
class PixelEncoder(Encoder):
    default_aggregation = "last"
    metric = "l1"

    def frame_features(self, frames: np.ndarray) -> np.ndarray:
        return (np.asarray(frames, dtype=np.float32) / 255.0).reshape(len(frames), -1)
