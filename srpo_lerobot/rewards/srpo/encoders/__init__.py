"""Encoders registry: importing this package registers every `--encoder.type`."""

from srpo_lerobot.rewards.srpo.encoders import pixel, random_cnn, vjepa2, world_model
from srpo_lerobot.rewards.srpo.encoders.base import (
    ENCODERS,
    Encoder,
    EncoderConfig,
    make_encoder,
    register_encoder,
)

__all__ = [
    "ENCODERS",
    "Encoder",
    "EncoderConfig",
    "make_encoder",
    "pixel",
    "random_cnn",
    "register_encoder",
    "vjepa2",
    "world_model",
]
