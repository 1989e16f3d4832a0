"""Fixed external success references for srpo-online (--reference_root, the paper's Fig. 9):
a recorded LeRobotDataset's successful episodes of each task, embedded once with the reward's
encoder, in place of the round's own successes.

A recorded episode's video holds the observation before each action (its last frame is the one
before the final step); a rollout's video also has the frame after the last step. The encoder
sees a recording's compressed frames against the rollouts' raw renders: part of what the
ablation measures.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from srpo_lerobot.datasets.episodes import DatasetConfig, DatasetError, EpisodeReader

TASK_NAME_COLUMN = "task_name"


def reference_embeddings(
    root: Path, tasks: tuple[str, ...], encoder, camera: str, image_size: int
) -> dict[str, np.ndarray]:
    """Per task, the embeddings (R, D) of the dataset's successful episodes of that task."""
    reader = EpisodeReader(DatasetConfig(root=Path(root), camera=camera))
    if TASK_NAME_COLUMN not in reader.meta.episodes.column_names:
        raise DatasetError(
            f"--reference_root={root} has no per-episode {TASK_NAME_COLUMN!r} (meta/episodes); "
            "record the references with srpo-record"
        )
    height, width, _ = reader.frame_shape
    if (height, width) != (image_size, image_size):
        raise DatasetError(
            f"--reference_root={root} has {height}x{width} {camera} frames, the rollouts "
            f"{image_size}x{image_size}; record the references with --image_size={image_size}"
        )
    names = [str(n) for n in reader.meta.episodes[TASK_NAME_COLUMN]]
    by_task: dict[str, list[np.ndarray]] = {task: [] for task in tasks}
    for ep_idx in reader.indices:
        if names[ep_idx] not in by_task:
            continue
        episode = reader.read(ep_idx)
        if episode.success:
            by_task[names[ep_idx]].append(encoder.clip_embedding(episode.frames))
    missing = [task for task, found in by_task.items() if not found]
    if missing:
        raise DatasetError(
            f"--reference_root={root} has no successful episode of {missing}; record successes "
            "of every --task there (srpo-record --task=... --mix='{\"clean\": 1.0}')"
        )
    return {task: np.stack(found) for task, found in by_task.items()}
