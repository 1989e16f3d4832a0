"""The compact frame CNN shared by the embedded world model and its untrained `random_cnn` twin."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from srpo_lerobot.rewards.srpo.encoders.base import Encoder, EncoderConfig


@dataclass
class FrameCNNConfig(EncoderConfig):
    # Channels of the patchify stem (later layers use 2x).
    width: int = 16
    # Size of the per-frame latent.
    latent_dim: int = 64


class FrameCNN(nn.Module):
    """A 4x4 patchify stem, two stride-2 3x3 convs, a fixed 6x6 map (keeps where things are), a linear latent.

    About 1.4 M multiply-adds per 96x96 frame, so scoring stays in the thousands of frames/s on CPU.
    """

    def __init__(self, width: int = 16, latent_dim: int = 64):
        super().__init__()
        w = width
        self.features = nn.Sequential(
            nn.Conv2d(3, w, 4, stride=4),
            nn.GELU(),
            nn.Conv2d(w, 2 * w, 3, stride=2, padding=1),
            nn.GELU(),
            nn.Conv2d(2 * w, 2 * w, 3, stride=2, padding=1),
            nn.GELU(),
            nn.AdaptiveAvgPool2d((6, 6)),
            nn.Flatten(),
        )
        self.head = nn.Linear(2 * w * 36, latent_dim)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        """uint8 (B, H, W, 3k) for k stacked cameras -> latents (B, k * latent_dim).

        Each camera goes through the same weights; the cameras' latents are concatenated.
        """
        batch, height, width, channels = frames.shape
        x = frames.permute(0, 3, 1, 2).reshape(batch * channels // 3, 3, height, width)
        x = x.float().div_(255.0).sub_(0.5).div_(0.25)
        return self.head(self.features(x)).reshape(batch, -1)


class FrameCNNEncoder(Encoder):
    """Runs a FrameCNN over an episode's frames in batches, without gradients."""

    def __init__(self, cfg: FrameCNNConfig, network: FrameCNN):
        super().__init__(cfg)
        self.network = network.to(cfg.device).eval()

    @torch.inference_mode()
    def frame_features(self, frames: np.ndarray) -> np.ndarray:
        out = []
        for start in range(0, len(frames), self.cfg.batch_size):
            batch = torch.from_numpy(
                np.ascontiguousarray(frames[start : start + self.cfg.batch_size])
            )
            out.append(self.network(batch.to(self.cfg.device)).float().cpu().numpy())
        return np.concatenate(out).astype(np.float32)
