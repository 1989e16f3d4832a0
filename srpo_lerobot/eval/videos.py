"""Rollout videos, named as lerobot-eval names them: videos/<task>_<task id>/eval_episode_<n>.mp4
(one task, id 0; n is the episode index, since srpo-eval films episodes 0 .. num_videos - 1)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from lerobot.utils.io_utils import write_video

from srpo_lerobot.utils.atomic_files import atomic_path

VIDEOS_DIR = "videos"


def video_path(task: str, episode_index: int) -> Path:
    """The video's path relative to the output folder."""
    return Path(VIDEOS_DIR) / f"{task}_0" / f"eval_episode_{episode_index}.mp4"


def write_video_atomically(path: Path, frames: list[np.ndarray], fps: int) -> None:
    with atomic_path(path) as tmp:  # PyAV picks the format by the temp name's suffix
        write_video(tmp, frames, fps)
