"""An untrained FrameCNN of the world model's shape: a general encoder with no knowledge of this world."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

from srpo_lerobot.rewards.srpo.encoders.base import register_encoder
from srpo_lerobot.rewards.srpo.encoders.cnn import FrameCNN, FrameCNNConfig, FrameCNNEncoder


@dataclass
class RandomCNNConfig(FrameCNNConfig):
    pass


@register_encoder("random_cnn", RandomCNNConfig)
class RandomCNNEncoder(FrameCNNEncoder):
    @classmethod
    def build(cls, cfg: RandomCNNConfig, reader=None, seed: int = 0) -> RandomCNNEncoder:
        torch.manual_seed(seed)
        encoder = cls(cfg, FrameCNN(cfg.width, cfg.latent_dim))
        encoder.seed = seed
        return encoder

    def describe(self) -> dict:
        return {**super().describe(), "seed": self.seed, "config": asdict(self.cfg)}
