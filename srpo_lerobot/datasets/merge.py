"""Merging LeRobotDatasets into a new one (LeRobot's aggregation, written atomically): the inputs
are never modified."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pandas as pd
from lerobot.datasets import LeRobotDatasetMetadata
from lerobot.datasets.aggregate import aggregate_datasets

from srpo_lerobot.utils.atomic_files import atomic_path


def dataset_summary(root: Path) -> dict[str, Any]:
    meta = LeRobotDatasetMetadata(f"local/{root.name}", root=root)
    episodes = meta.episodes
    successes = sum(episodes["success"]) if "success" in episodes.column_names else None
    return {
        "root": str(root),
        "episodes": meta.total_episodes,
        "frames": meta.total_frames,
        "successes": successes,
    }


def merge(sources: list[Path], destination: Path) -> None:
    """LeRobot's dataset aggregation into a temp folder, renamed into place when complete."""
    try:
        with atomic_path(destination, suffix="") as tmp:
            aggregate_datasets(
                repo_ids=[f"local/{s.name}" for s in sources],
                aggr_repo_id=f"local/{destination.parent.name}",
                roots=sources,
                aggr_root=tmp,
            )
            restamp_episode_files(tmp)
    except ValueError as error:
        raise ValueError(
            f"cannot merge {[str(s) for s in sources]}: {error}. New episodes must be recorded "
            "with the training set's features, image size, fps and robot type."
        ) from error


EPISODES_FILE = re.compile(r"chunk-(\d+)/file-(\d+)\.parquet$")


def restamp_episode_files(root: Path) -> None:
    """Point each row of meta/episodes at the file that holds it. LeRobot 0.6.1's aggregation
    appends every source's episode rows to one file but keeps their source file numbers, so a
    merged set whose sources had several episode files could not be merged again (its reader
    opens files that do not exist: the second srpo-retrain round failed so; the case of
    huggingface/lerobot#2861, still open for the episode files in the installed 0.6.1)."""
    for path in sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
        chunk, file = map(int, EPISODES_FILE.search(path.as_posix()).groups())
        table = pd.read_parquet(path)
        if (table["meta/episodes/chunk_index"] == chunk).all() and (
            table["meta/episodes/file_index"] == file
        ).all():
            continue
        table["meta/episodes/chunk_index"] = chunk
        table["meta/episodes/file_index"] = file
        table.to_parquet(path, index=False)
