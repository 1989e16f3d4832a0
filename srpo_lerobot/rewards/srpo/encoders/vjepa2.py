"""V-JEPA 2 (the paper's world model) through `transformers`, with the paper's preprocessing.

Clip embedding: `frames_per_clip` frames sampled uniformly over the clip (repeated when it is
shorter), short side resized to crop * 438 / 384 and centre-cropped to the model's crop size,
ImageNet mean/std, mean over all output tokens, fp16 autocast on GPU. The O(T) causal mode
encodes consecutive `chunk_frames`-frame chunks once each (so a step sees at most
chunk_frames - 1 frames ahead) and running-means the chunk embeddings.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from srpo_lerobot.rewards.srpo.encoders.base import Encoder, EncoderConfig, register_encoder

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
RESIZE_RATIO = 438 / 384  # the reference code's short-side resize for a 384 crop


@dataclass
class VJEPA2Config(EncoderConfig):
    path: str | None = "facebook/vjepa2-vitg-fpc64-384"
    frames_per_clip: int = 64
    # Chunk length of the O(T) causal mode.
    chunk_frames: int = 16
    batch_size: int = 4
    # fp16 autocast (GPU only; CPU runs in fp32).
    fp16: bool = True
    # Native frames: the paper's own resize and crop (preprocess) apply.
    image_size: int = 0


@register_encoder("vjepa2", VJEPA2Config)
class VJEPA2Encoder(Encoder):
    def __init__(self, cfg: VJEPA2Config, model):
        super().__init__(cfg)
        self.model = model.to(cfg.device).eval()
        self.crop = int(model.config.crop_size)
        self.tubelet = int(model.config.tubelet_size)
        self.mean = torch.tensor(IMAGENET_MEAN, device=cfg.device).view(1, 3, 1, 1)
        self.std = torch.tensor(IMAGENET_STD, device=cfg.device).view(1, 3, 1, 1)

    @classmethod
    def build(cls, cfg: VJEPA2Config, reader=None, seed: int = 0) -> VJEPA2Encoder:
        from transformers import VJEPA2Model

        if cfg.path is None:
            raise ValueError(
                "vjepa2 needs --encoder.path=LOCAL_DIR_OR_HUB_ID (weights are not downloaded offline)."
            )
        try:
            model = VJEPA2Model.from_pretrained(cfg.path)
        except OSError as err:
            raise FileNotFoundError(
                f"Cannot load V-JEPA 2 from {cfg.path!r}: {err}. With HF_HUB_OFFLINE=1 pass a local folder "
                "holding config.json + model.safetensors (e.g. a snapshot of facebook/vjepa2-vitg-fpc64-384)."
            ) from err
        return cls(cfg, model)

    def preprocess(self, frames: np.ndarray) -> torch.Tensor:
        """uint8 (T, H, W, 3) -> normalised float (T, 3, crop, crop)."""
        if frames.shape[-1] != 3:
            raise ValueError("vjepa2 encodes one camera; pass a single --dataset.camera=...")
        x = (
            torch.from_numpy(np.ascontiguousarray(frames))
            .to(self.cfg.device)
            .permute(0, 3, 1, 2)
            .float()
            / 255.0
        )
        h, w = x.shape[-2:]
        short = round(self.crop * RESIZE_RATIO)
        size = (short, round(w * short / h)) if h <= w else (round(h * short / w), short)
        x = F.interpolate(x, size=size, mode="bilinear", antialias=True, align_corners=False)
        top, left = (x.shape[-2] - self.crop) // 2, (x.shape[-1] - self.crop) // 2
        x = x[..., top : top + self.crop, left : left + self.crop]
        return (x - self.mean) / self.std

    @torch.inference_mode()
    def _embed_clips(self, clips: list[np.ndarray]) -> np.ndarray:
        """Mean-pooled token embeddings (N, D) of equally long clips, `batch_size` per forward."""
        out = []
        use_fp16 = self.cfg.fp16 and self.cfg.device.startswith("cuda")
        for start in range(0, len(clips), self.cfg.batch_size):
            batch = torch.stack(
                [self.preprocess(c) for c in clips[start : start + self.cfg.batch_size]]
            )
            with torch.autocast("cuda", dtype=torch.float16, enabled=use_fp16):
                tokens = self.model(
                    pixel_values_videos=batch, skip_predictor=True
                ).last_hidden_state
            out.append(tokens.float().mean(dim=1).cpu().numpy())
        return np.concatenate(out)

    def _sample(self, frames: np.ndarray, count: int) -> np.ndarray:
        return frames[np.linspace(0, len(frames) - 1, count).round().astype(int)]

    def clip_embedding(self, frames: np.ndarray) -> np.ndarray:
        return self._embed_clips([self._sample(frames, self.cfg.frames_per_clip)])[0]

    def frame_features(self, frames: np.ndarray) -> np.ndarray:
        size = self.cfg.chunk_frames + (self.cfg.chunk_frames % self.tubelet)
        bounds = [*range(0, len(frames), self.cfg.chunk_frames), len(frames)]
        # every chunk resampled to the same length (short last chunk: frames repeated) so chunks batch
        clips = [self._sample(frames[a:b], size) for a, b in itertools.pairwise(bounds)]
        chunk_embeddings = self._embed_clips(clips)
        repeats = np.diff(bounds)
        return np.repeat(chunk_embeddings, repeats, axis=0).astype(np.float32)
