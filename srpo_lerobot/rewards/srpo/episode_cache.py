"""srpo-score's pass 1: every episode encoded once into a per-episode cache (prefix embeddings,
per-frame features, a success's own-video progress), so an interrupted run resumes and pass 2
reads one episode at a time (memory flat)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
from tqdm import tqdm

from srpo_lerobot.datasets.episodes import (
    DatasetError,
    Episode,
    EpisodeReader,
    dataset_fingerprint,
    unscorable_episodes_error,
)
from srpo_lerobot.rewards.srpo.encoders import Encoder
from srpo_lerobot.rewards.srpo.progress import (
    causal_prefix_embeddings,
    distances,
    success_progress,
)
from srpo_lerobot.rewards.srpo.progress_methods import (
    ProgressConfig,
)
from srpo_lerobot.utils.atomic_files import atomic_path

# Failures' prefix embeddings wider than this are recomputed in pass 2 rather than cached
# (the pixel baseline's 27k-wide frames would need GBs of disk).
MAX_CACHED_WIDTH = 4096


# Version of the per-episode cache's contents (part of its key).
CACHE_FORMAT = "2"


def prefix_embeddings(
    encoder: Encoder, frames: np.ndarray, cfg: ProgressConfig, steps: np.ndarray | None = None
) -> np.ndarray:
    """Embedding of the context [0..t] for every step t (causal: from `steps`, the per-frame
    features, when given)."""
    if cfg.mode == "causal":
        steps = encoder.frame_features(frames) if steps is None else steps
        return causal_prefix_embeddings(steps, encoder.aggregation)
    first = min(cfg.min_context, len(frames))
    return np.stack(
        [encoder.clip_embedding(frames[: max(t + 1, first)]) for t in range(len(frames))]
    ).astype(np.float64)


def _problem(episode: Episode, embeddings: np.ndarray | None) -> str | None:
    if episode.length == 0 or episode.frames is None or len(episode.frames) == 0:
        return "empty episode"
    if len(episode.frames) != episode.length:
        return f"{len(episode.frames)} decoded frames for {episode.length} rows"
    if embeddings is not None and not np.isfinite(embeddings).all():
        return "non-finite embedding (NaN/inf frames or encoder output)"
    return None


def _atomic_npz(path: Path, **arrays) -> None:
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez(tmp, **arrays)


def _encode_pass(
    reader: EpisodeReader,
    encoder: Encoder,
    cfg: ProgressConfig,
    cache: Path,
    successes_only: bool = False,
) -> list[dict]:
    """Pass 1: encode each episode once; returns per-episode records. An episode that cannot be
    scored (undecodable video, NaN) is reported with all the others, then the run refuses."""
    cache.mkdir(parents=True, exist_ok=True)
    records, problems = [], []
    indices = reader.indices
    if successes_only:
        labels = [reader.read(i, decode=False) for i in indices]
        indices = [e.episode_index for e in labels if e.success]
    for ep_idx in tqdm(indices, desc=f"encoding ({encoder.cfg.type})", unit="ep"):
        path = cache / f"ep_{ep_idx:06d}.npz"
        if path.is_file():
            with np.load(path, allow_pickle=False) as saved:
                record = {k: saved[k] for k in saved.files}
        else:
            try:
                episode = reader.read(ep_idx)
            except DatasetError as error:  # e.g. a truncated video
                problems.append((ep_idx, str(error)))
                continue
            problem = _problem(episode, None)
            # causal mode: the per-frame features, encoded once (prefix embeddings aggregate them)
            causal = not problem and cfg.mode == "causal"
            steps = encoder.frame_features(episode.frames) if causal else None
            embeddings = None if problem else prefix_embeddings(encoder, episode.frames, cfg, steps)
            problem = problem or _problem(episode, embeddings)
            if problem:
                problems.append((ep_idx, problem))
                continue
            record = {
                "episode_index": np.int64(ep_idx),
                "task": np.str_(episode.task),
                "success": np.bool_(episode.success),
                "index": episode.index,
                "frame_index": episode.frame_index,
                "video": embeddings[-1],
            }
            if episode.success:
                record["progress"] = success_progress(
                    distances(embeddings, embeddings[-1:], encoder.metric)
                )
            if embeddings.shape[1] <= MAX_CACHED_WIDTH:
                record["prefix"] = embeddings.astype(np.float32)
            if steps is not None and steps.shape[1] <= MAX_CACHED_WIDTH:
                record["steps"] = np.asarray(steps, dtype=np.float32)
            _atomic_npz(path, **record)
        # prefix embeddings and step features stay on disk until pass 2: one episode's at a time
        record = {
            k: (v.item() if v.ndim == 0 else v)
            for k, v in record.items()
            if k not in ("prefix", "steps")
        }
        record["cache_path"] = path
        records.append(record)
    if problems:
        raise unscorable_episodes_error(reader.root, reader.meta.repo_id, problems)
    return records


def _cache_key(reader: EpisodeReader, encoder: Encoder, cfg: ProgressConfig) -> str:
    parts = [
        dataset_fingerprint(reader.meta),
        encoder.fingerprint(),
        reader.cfg.camera,
        cfg.mode,
        str(cfg.min_context),
        CACHE_FORMAT,
    ]
    return hashlib.sha256("|".join(parts).encode()).hexdigest()[:16]
