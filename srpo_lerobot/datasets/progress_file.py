"""The progress file (`srpo_progress.parquet`, written by srpo-score): its schema and the one
reader that checks it describes the dataset it is used with (train, viz, benchmarks, demo)."""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
from lerobot.datasets import LeRobotDatasetMetadata

from srpo_lerobot.datasets.episodes import dataset_fingerprint

PROGRESS_FILENAME = "srpo_progress.parquet"
PROGRESS_COLUMNS = (
    "index",
    "episode_index",
    "frame_index",
    "progress",
    "delta",
    "advantage",
    "progress_sparse",
    "progress_dense",
)
# Columns that must be finite: NaN progress would train silently (awr_trajectory takes the
# last non-NaN value, rabc drops the frames).
FINITE_COLUMNS = ("progress", "delta", "advantage", "progress_sparse", "progress_dense")
# Schema metadata key of the scored dataset's fingerprint (episodes.dataset_fingerprint).
FINGERPRINT_KEY = b"srpo.dataset_fingerprint"

logger = logging.getLogger(__name__)

SCORE_HINT = "run `srpo-score --dataset.root={root}` on this dataset to (re)write it"


class ProgressFileError(ValueError):
    """The progress file is missing or does not describe the dataset being trained on."""


def dataset_frames(meta: LeRobotDatasetMetadata) -> tuple[np.ndarray, np.ndarray]:
    """Global frame `index` and `episode_index` of every frame, from the episode table."""
    starts = np.asarray(meta.episodes["dataset_from_index"], dtype=np.int64)
    ends = np.asarray(meta.episodes["dataset_to_index"], dtype=np.int64)
    episodes = np.asarray(meta.episodes["episode_index"], dtype=np.int64)
    index = np.concatenate([np.arange(s, e) for s, e in zip(starts, ends, strict=True)])
    episode_index = np.repeat(episodes, ends - starts)
    return index, episode_index


def load_progress(path: Path, meta: LeRobotDatasetMetadata) -> pd.DataFrame:
    """Read `srpo_progress.parquet`, sorted by `index`, after checking it matches the dataset.

    A file that scores some whole episodes (`srpo-score --dataset.episodes=[...]`, or labels
    that leave episodes out) is accepted: callers use `scored_episodes` to stay within it.
    """
    hint = SCORE_HINT.format(root=meta.root)
    if not path.is_file():
        raise ProgressFileError(f"No progress file at {path}: {hint}.")
    progress = pd.read_parquet(path)
    missing = [c for c in PROGRESS_COLUMNS if c not in progress.columns]
    if missing:
        raise ProgressFileError(f"{path} lacks columns {missing}: {hint}.")
    progress = progress.sort_values("index", kind="stable").reset_index(drop=True)
    index, episode_index = dataset_frames(meta)
    scored = np.isin(episode_index, progress["episode_index"].unique())
    index, episode_index = index[scored], episode_index[scored]
    if len(progress) != len(index):
        raise ProgressFileError(
            f"{path} has {len(progress)} rows but the dataset at {meta.root} has {len(index)} "
            f"frames in the episodes it scores: it was scored on another dataset; {hint}."
        )
    if not (
        np.array_equal(progress["index"].to_numpy(), index)
        and np.array_equal(progress["episode_index"].to_numpy(), episode_index)
    ):
        raise ProgressFileError(
            f"{path} has frame indices / episode indices that differ from the dataset at "
            f"{meta.root}: it was scored on another dataset; {hint}."
        )
    check_fingerprint(path, meta, hint)
    for column in FINITE_COLUMNS:
        bad = ~np.isfinite(progress[column].to_numpy())
        if bad.any():
            first = int(progress["episode_index"].to_numpy()[bad][0])
            raise ProgressFileError(
                f"{path} has {int(bad.sum())} non-finite {column} values (first in episode "
                f"{first}): {hint}."
            )
    return progress


def recording_fingerprint(meta: LeRobotDatasetMetadata) -> str:
    """`dataset_fingerprint` (info.json and the episode table: the layout) plus the per-episode
    means LeRobot stores (the content): two recordings with the same layout differ here."""
    digest = hashlib.sha256(dataset_fingerprint(meta).encode())
    for path in sorted(Path(meta.root).glob("meta/episodes/*/*.parquet")):  # LeRobot drops stats
        names = pq.read_schema(path).names
        means = [
            "episode_index",
            *sorted(n for n in names if n.startswith("stats/") and n.endswith("/mean")),
        ]
        table = pd.read_parquet(path, columns=means).sort_values("episode_index")
        for name in means:
            digest.update(np.concatenate([_flat(value) for value in table[name]]).tobytes())
    return f"{dataset_fingerprint(meta)}-{digest.hexdigest()[:8]}"


def _flat(value) -> np.ndarray:
    """A stats cell (a number, or nested object arrays as parquet returns image means) as float64."""
    if isinstance(value, np.ndarray) and value.dtype == object:
        return np.concatenate([_flat(v) for v in value]) if len(value) else np.zeros(0)
    return np.asarray(value, dtype=np.float64).ravel()


def check_fingerprint(path: Path, meta: LeRobotDatasetMetadata, hint: str) -> None:
    """The dataset fingerprint srpo-score stored in the file's metadata (absent in files that
    predate it) must be the dataset's: same frame layout is not the same recording."""
    stored = (pq.read_schema(path).metadata or {}).get(FINGERPRINT_KEY)
    if stored is None:
        return
    current = recording_fingerprint(meta)
    if stored.decode() != current:
        raise ProgressFileError(
            f"{path} was scored on another dataset (fingerprint {stored.decode()}) than the one at "
            f"{meta.root} (fingerprint {current}), though their frames line up: {hint}."
        )


def scored_episodes(progress: pd.DataFrame, meta: LeRobotDatasetMetadata) -> list[int] | None:
    """The episodes a progress file scores, or None when it scores them all (said in the log)."""
    scored = sorted(int(e) for e in progress["episode_index"].unique())
    if len(scored) == meta.total_episodes:
        return None
    logger.info(
        "The progress file scores %d of the %d episodes of %s: only those are used.",
        len(scored), meta.total_episodes, meta.root,
    )  # fmt: skip
    return scored
