"""The embedded world model: a FrameCNN trained self-supervised on the dataset's own frames.

Objective (no success or progress labels): from the latent of frame t, a small predictor
predicts the latent of frame t + k (k in 1..max_offset, given to it) produced by an EMA copy of
the encoder (JEPA/BYOL-style target); VICReg variance and covariance terms on the online
latents guard against collapse. The checkpoint (model.safetensors + config.json) records the
fingerprint of the data it saw; scoring other data warns, a different camera or image size refuses.
"""

from __future__ import annotations

import copy
import hashlib
import json
import logging
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import save_file
from torch import nn
from tqdm import tqdm

from srpo_lerobot.datasets.episodes import EpisodeReader, dataset_fingerprint
from srpo_lerobot.rewards.srpo.encoders.base import register_encoder
from srpo_lerobot.rewards.srpo.encoders.cnn import FrameCNN, FrameCNNConfig, FrameCNNEncoder
from srpo_lerobot.utils.atomic_files import atomic_path, write_json_atomically
from srpo_lerobot.utils.safetensors_files import read_safetensors

logger = logging.getLogger(__name__)

CHECKPOINT_WEIGHTS = "model.safetensors"
CHECKPOINT_CONFIG = "config.json"
PARTIAL_STATE = "training_state.pt"
FRAMES_WORKDIR = ".frames_tmp"  # decoded training frames, removed when the fit ends
FRAMES_FILE = ".frames.npy"  # the fit's decoded (resized) frames, in FRAMES_WORKDIR


@dataclass
class WorldModelConfig(FrameCNNConfig):
    # Where a freshly fitted checkpoint is saved (default: <output_dir>/srpo_world_model).
    save_to: str | None = None
    steps: int = 1500
    batch_pairs: int = 64
    lr: float = 1e-3
    # Predict the latent this many frames ahead at most.
    max_offset: int = 8
    ema: float = 0.99
    var_weight: float = 1.0
    cov_weight: float = 0.04
    # Keep every n-th frame for training (all frames are still scored).
    frame_stride: int = 1
    # Save a resumable training state every this many steps.
    checkpoint_every: int = 250


class LatentPredictor(nn.Module):
    """Predicts the latent k frames ahead from the current latent and k / max_offset."""

    def __init__(self, latent_dim: int, hidden: int = 256):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(latent_dim + 1, hidden), nn.GELU(), nn.Linear(hidden, latent_dim)
        )

    def forward(self, z: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
        return z + self.net(torch.cat([z, offset[:, None]], dim=1))


def vicreg_terms(z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Variance hinge (std of each latent dim >= 1) and mean squared off-diagonal covariance."""
    z = z - z.mean(dim=0)
    std = torch.sqrt(z.var(dim=0) + 1e-4)
    variance = torch.relu(1.0 - std).mean()
    cov = (z.T @ z) / (len(z) - 1)
    off_diagonal = cov - torch.diag(torch.diag(cov))
    return variance, off_diagonal.pow(2).sum() / z.shape[1]


def collect_frames(
    reader: EpisodeReader, stride: int, workdir: Path
) -> tuple[np.memmap, np.ndarray]:
    """Decode every episode once into an on-disk uint8 array of the reader's (resized) frames;
    returns it and episode start offsets. Its size is what the fit holds on disk at most."""
    lengths = {
        int(i): int(n)
        for i, n in zip(
            reader.meta.episodes["episode_index"], reader.meta.episodes["length"], strict=True
        )
    }
    indices = reader.indices
    kept = [len(range(0, lengths[i], stride)) for i in indices]
    shape = (sum(kept), *reader.frame_shape)
    logger.info(
        "world model: %d frames of %s -> %s (%.1f MB, removed after the fit)",
        shape[0], shape[1:], workdir / FRAMES_FILE, np.prod(shape) / 1e6,
    )  # fmt: skip
    frames = np.lib.format.open_memmap(
        workdir / FRAMES_FILE, mode="w+", dtype=np.uint8, shape=shape
    )
    starts = np.concatenate([[0], np.cumsum(kept)]).astype(np.int64)
    for n, ep_idx in enumerate(tqdm(indices, desc="world model: decoding episodes", unit="ep")):
        episode = reader.read(ep_idx)
        chunk = episode.frames[::stride]
        if len(chunk) != kept[n]:
            raise ValueError(
                f"Episode {ep_idx}: {len(episode.frames)} decoded frames, metadata says {lengths[ep_idx]}."
            )
        frames[starts[n] : starts[n + 1]] = chunk
    frames.flush()
    return frames, starts


def fit_world_model(
    cfg: WorldModelConfig, reader: EpisodeReader, save_to: Path, seed: int = 0
) -> Path:
    """Fit the world model on `reader`'s episodes and save a checkpoint folder at `save_to`.

    A checkpoint already there with the same recipe (data, camera, training settings, seed) is
    reused as is; an interrupted fit with the same recipe resumes from its training state.
    """
    save_to = Path(save_to)
    save_to.mkdir(parents=True, exist_ok=True)
    fingerprint = dataset_fingerprint(reader.meta)
    recipe = training_recipe(cfg, reader, seed)
    existing = save_to / CHECKPOINT_CONFIG
    if existing.is_file() and (save_to / CHECKPOINT_WEIGHTS).is_file():
        if json.loads(existing.read_text()).get("recipe") == recipe:
            logger.info(
                "Reusing the world model in %s (same data, camera, settings and seed)", save_to
            )
            return save_to
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    encoder = FrameCNN(cfg.width, cfg.latent_dim).to(cfg.device)
    cameras = reader.frame_shape[2] // 3
    predictor = LatentPredictor(cfg.latent_dim * cameras).to(cfg.device)
    target = copy.deepcopy(encoder).requires_grad_(False)
    optimiser = torch.optim.AdamW(
        [*encoder.parameters(), *predictor.parameters()], lr=cfg.lr, weight_decay=1e-4
    )
    start_step, losses = 0, []
    partial = save_to / PARTIAL_STATE
    if partial.is_file():
        state = torch.load(partial, weights_only=False)
        if state.get("recipe") == recipe:
            encoder.load_state_dict(state["encoder"])
            predictor.load_state_dict(state["predictor"])
            target.load_state_dict(state["target"])
            optimiser.load_state_dict(state["optimiser"])
            rng.bit_generator.state = state["rng"]
            torch.set_rng_state(state["torch_rng"])
            start_step, losses = state["step"], state["losses"]
            logger.info("Resuming world-model fit at step %d", start_step)
    began = time.perf_counter()
    # The decoded frames (GBs for a large dataset) live in the checkpoint's own folder, not the
    # system temp: a fit killed with -9 leaves them where the next fit (or resume) removes them.
    workdir = save_to / FRAMES_WORKDIR
    if workdir.exists():
        logger.info("Removing %s left by an interrupted fit", workdir)
        shutil.rmtree(workdir)
    workdir.mkdir()
    try:
        frames, starts = collect_frames(reader, cfg.frame_stride, workdir)
        frames_bytes = (workdir / FRAMES_FILE).stat().st_size
        lengths = np.diff(starts)
        weights = lengths / lengths.sum()
        bar = tqdm(
            range(start_step, cfg.steps),
            desc="world model: fitting",
            unit="step",
            initial=start_step,
            total=cfg.steps,
        )
        for step in bar:
            episode = rng.choice(len(lengths), size=cfg.batch_pairs, p=weights)
            t = (rng.random(cfg.batch_pairs) * lengths[episode]).astype(np.int64)
            offset = rng.integers(1, cfg.max_offset + 1, size=cfg.batch_pairs)
            ahead = np.minimum(t + offset, lengths[episode] - 1)
            now = torch.from_numpy(frames[starts[episode] + t]).to(cfg.device)
            later = torch.from_numpy(frames[starts[episode] + ahead]).to(cfg.device)
            k = torch.from_numpy(((ahead - t) / cfg.max_offset).astype(np.float32)).to(cfg.device)
            z = encoder(now)
            with torch.no_grad():
                z_target = target(later)
            prediction = nn.functional.mse_loss(predictor(z, k), z_target)
            variance, covariance = vicreg_terms(z)
            loss = prediction + cfg.var_weight * variance + cfg.cov_weight * covariance
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            with torch.no_grad():
                for p_target, p_online in zip(
                    target.parameters(), encoder.parameters(), strict=True
                ):
                    p_target.lerp_(p_online, 1.0 - cfg.ema)
            losses.append([prediction.item(), variance.item(), covariance.item()])
            if step % 50 == 0:
                bar.set_postfix(pred=f"{prediction.item():.4f}", var=f"{variance.item():.3f}")
            if (step + 1) % cfg.checkpoint_every == 0 and step + 1 < cfg.steps:
                state = {
                    "recipe": recipe,
                    "step": step + 1,
                    "losses": losses,
                    "encoder": encoder.state_dict(),
                    "predictor": predictor.state_dict(),
                    "target": target.state_dict(),
                    "optimiser": optimiser.state_dict(),
                    "rng": rng.bit_generator.state,
                    "torch_rng": torch.get_rng_state(),
                }
                with atomic_path(partial) as tmp:
                    torch.save(state, tmp)
        del frames
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    record = {
        "type": "world_model",
        "recipe": recipe,
        "config": asdict(cfg),
        "seed": seed,
        "dataset_fingerprint": fingerprint,
        "dataset_root": str(reader.root),
        "camera": reader.cfg.camera,
        "image_shape": list(reader.frame_shape),
        "episodes": len(reader.indices),
        "fit_seconds": time.perf_counter() - began,
        "frames_file_bytes": int(frames_bytes),
        "final_losses": {
            "prediction": losses[-1][0],
            "variance": losses[-1][1],
            "covariance": losses[-1][2],
        },
    }
    _atomic_save(save_to, encoder, record)
    partial.unlink(missing_ok=True)
    return save_to


def training_recipe(cfg: WorldModelConfig, reader: EpisodeReader, seed: int) -> dict:
    """What determines the fitted weights (not where they are saved or how they are run)."""
    settings = {
        k: v
        for k, v in asdict(cfg).items()
        if k not in ("path", "save_to", "batch_size", "device", "aggregation")
    }
    return {
        "settings": settings,
        "seed": seed,
        "dataset_fingerprint": dataset_fingerprint(reader.meta),
        "camera": reader.cfg.camera,
    }


def _atomic_save(folder: Path, encoder: FrameCNN, record: dict) -> None:
    """Weights first, then the config that marks the checkpoint complete."""
    with atomic_path(folder / CHECKPOINT_WEIGHTS) as tmp:
        save_file({k: v.detach().cpu().contiguous() for k, v in encoder.state_dict().items()}, tmp)
    write_json_atomically(folder / CHECKPOINT_CONFIG, record)


@register_encoder("world_model", WorldModelConfig)
class WorldModelEncoder(FrameCNNEncoder):
    @classmethod
    def build(
        cls, cfg: WorldModelConfig, reader: EpisodeReader | None = None, seed: int = 0
    ) -> WorldModelEncoder:
        if cfg.path is None:
            if reader is None:
                raise ValueError(
                    "world_model needs --encoder.path=CHECKPOINT or a dataset to fit on."
                )
            save_to = Path(cfg.save_to) if cfg.save_to else Path(reader.root) / "srpo_world_model"
            logger.info(
                "No --encoder.path given: fitting the world model on %s -> %s", reader.root, save_to
            )
            cfg = copy.copy(cfg)
            cfg.path = str(fit_world_model(cfg, reader, save_to, seed=seed))
        return cls.load(cfg, reader)

    @classmethod
    def load(cls, cfg: WorldModelConfig, reader: EpisodeReader | None = None) -> WorldModelEncoder:
        folder = Path(cfg.path)
        if (
            not (folder / CHECKPOINT_WEIGHTS).is_file()
            or not (folder / CHECKPOINT_CONFIG).is_file()
        ):
            raise FileNotFoundError(
                f"{folder} is not a world-model checkpoint (needs {CHECKPOINT_WEIGHTS} and {CHECKPOINT_CONFIG}); "
                "fit one with `python -m srpo_lerobot.scripts.fit_encoder --dataset.root=DIR` or omit --encoder.path."
            )
        record = json.loads((folder / CHECKPOINT_CONFIG).read_text())
        saved = record["config"]
        network = FrameCNN(saved["width"], saved["latent_dim"])
        weights = read_safetensors(
            folder / CHECKPOINT_WEIGHTS,
            f"delete {folder} and score again without --encoder.path (the world model is refitted), "
            "or refit it with `python -m srpo_lerobot.scripts.fit_encoder --dataset.root=DIR`",
        )
        network.load_state_dict(weights)
        cfg = copy.copy(cfg)
        cfg.width, cfg.latent_dim = saved["width"], saved["latent_dim"]
        encoder = cls(cfg, network)
        encoder.record = record
        encoder.weights_sha256 = hashlib.sha256(
            (folder / CHECKPOINT_WEIGHTS).read_bytes()
        ).hexdigest()[:16]
        if reader is not None:
            shape = list(reader.frame_shape)
            if shape != record["image_shape"]:
                raise ValueError(
                    f"World model {folder} was fitted on {record['camera']} frames of shape {record['image_shape']}, "
                    f"but {reader.cfg.camera} in {reader.root} has shape {shape}; fit a world model on this data."
                )
            current = dataset_fingerprint(reader.meta)
            if current != record["dataset_fingerprint"]:
                logger.warning(
                    "World model %s was fitted on other data (fingerprint %s, %s); scoring %s (fingerprint %s).",
                    folder,
                    record["dataset_fingerprint"],
                    record["dataset_root"],
                    reader.root,
                    current,
                )
        return encoder

    def describe(self) -> dict:
        return {
            **super().describe(),
            "checkpoint": self.cfg.path,
            "weights_sha256": self.weights_sha256,
            "fitted_on": self.record["dataset_fingerprint"],
            "fit_seconds": self.record["fit_seconds"],
            "frames_file_bytes": self.record.get("frames_file_bytes"),
        }
