"""Merging LeRobotDatasets into a new one (LeRobot's aggregation, written atomically): the inputs
are never modified."""

from __future__ import annotations

from pathlib import Path
from typing import Any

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
    except ValueError as error:
        raise ValueError(
            f"cannot merge {[str(s) for s in sources]}: {error}. New episodes must be recorded "
            "with the training set's features, image size, fps and robot type."
        ) from error
