"""The encoder interface and registry: `--encoder.type=NAME` picks a config subclass and its encoder.

An encoder turns an episode's frames into per-step features, each frame (or clip) encoded once;
`progress.causal_prefix_embeddings` aggregates them into prefix embeddings in O(T). For the
paper's exact prefix re-encoding, `clip_embedding` encodes one whole clip.
"""

from __future__ import annotations

import abc
import hashlib
import json
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, ClassVar

import draccus
import numpy as np

from srpo_lerobot.rewards.srpo.progress import causal_prefix_embeddings

if TYPE_CHECKING:
    from srpo_lerobot.datasets.episodes import EpisodeReader


@dataclass
class EncoderConfig(draccus.ChoiceRegistry, abc.ABC):
    # Checkpoint or model folder (world_model: a fitted checkpoint; vjepa2: a local model dir or hub id).
    path: str | None = None
    # Frames (or clips) per forward pass.
    batch_size: int = 256
    # torch device ("cpu", "cuda").
    device: str = "cpu"
    # How per-step features become prefix embeddings (progress.AGGREGATIONS: mean, extremes,
    # mean_extremes, last); None: the encoder's own (mean; pixel: last).
    aggregation: str | None = None
    # Frames larger than this are resized to image_size x image_size while decoded, before
    # fitting and scoring (a real camera's 480x640 costs 30x the compute for little gain);
    # smaller frames are kept as they are; 0 = native size.
    image_size: int = 96

    @property
    def type(self) -> str:
        return self.get_choice_name(self.__class__)

    @classmethod
    def default_choice_name(cls) -> str:
        """Flags such as `--encoder.path=...` without `--encoder.type` mean the embedded default
        (draccus otherwise refuses them with "Expected a dict with a 'type' key")."""
        return "world_model"


class Encoder(abc.ABC):
    """Maps uint8 frames (T, H, W, 3) to per-step features (T, D)."""

    # How per-step features become the embedding of the context [0..t], unless the config says.
    default_aggregation: ClassVar[str] = "mean"
    # Distance between embeddings ("l2" or "l1").
    metric: ClassVar[str] = "l2"

    def __init__(self, cfg: EncoderConfig):
        self.cfg = cfg

    @property
    def aggregation(self) -> str:
        return self.cfg.aggregation or self.default_aggregation

    @classmethod
    def build(
        cls, cfg: EncoderConfig, reader: EpisodeReader | None = None, seed: int = 0
    ) -> Encoder:
        """Construct from config; override to fit on or check against the dataset."""
        return cls(cfg)

    @abc.abstractmethod
    def frame_features(self, frames: np.ndarray) -> np.ndarray:
        """Per-step features (T, D), float32."""

    def clip_embedding(self, frames: np.ndarray) -> np.ndarray:
        """Embedding (D,) of one clip, encoded from scratch (used by the prefix re-encoding mode)."""
        return causal_prefix_embeddings(self.frame_features(frames), self.aggregation)[-1]

    def describe(self) -> dict:
        """What identifies this encoder in outputs and cache keys."""
        return {
            "type": self.cfg.type,
            "config": asdict(self.cfg),
            "aggregation": self.aggregation,
            "metric": self.metric,
        }

    def fingerprint(self) -> str:
        return hashlib.sha256(
            json.dumps(self.describe(), sort_keys=True, default=str).encode()
        ).hexdigest()[:16]


ENCODERS: dict[str, type[Encoder]] = {}


def register_encoder(name: str, config_cls: type[EncoderConfig]):
    """Register `config_cls` under `--encoder.type=name` and the decorated encoder as its builder."""
    EncoderConfig.register_subclass(name)(config_cls)

    def wrap(encoder_cls: type[Encoder]) -> type[Encoder]:
        ENCODERS[name] = encoder_cls
        return encoder_cls

    return wrap


def make_encoder(cfg: EncoderConfig, reader: EpisodeReader | None = None, seed: int = 0) -> Encoder:
    """Build the encoder for `cfg`; encoders that learn from data (world_model) may read `reader`."""
    if cfg.type not in ENCODERS:
        raise ValueError(f"Unknown encoder type {cfg.type!r}; registered: {sorted(ENCODERS)}")
    return ENCODERS[cfg.type].build(cfg, reader=reader, seed=seed)
