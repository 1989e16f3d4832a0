"""The robot's recorded state per frame (observation.state, and the sim's environment state where
recorded), standardised: the space awr_state's neighbours and the aligned progress's state
features are taken in."""

from __future__ import annotations

import numpy as np
from lerobot.datasets import LeRobotDatasetMetadata

from srpo_lerobot.datasets.episodes import read_frame_columns
from srpo_lerobot.datasets.progress_file import dataset_frames

STATE_FEATURES = ("observation.state", "observation.environment_state")


def state_keys(meta: LeRobotDatasetMetadata) -> list[str]:
    """The STATE_FEATURES the dataset records."""
    return [k for k in STATE_FEATURES if k in meta.features]


def state_row_index(meta: LeRobotDatasetMetadata) -> np.ndarray:
    """The global frame `index` of each row of `state_features(meta)` (sorted): a frame's row
    there is `np.searchsorted(state_row_index(meta), index)`."""
    return np.sort(dataset_frames(meta)[0])


def state_features(meta: LeRobotDatasetMetadata, keys: list[str] | None = None) -> np.ndarray:
    """Every frame's observation.state (+ observation.environment_state), or the given `keys`,
    sorted by `index` and standardised per dimension: the space in which awr_state looks for
    neighbouring states. Rows line up with `dataset_frames(meta)` (checked)."""
    keys = state_keys(meta) if keys is None else keys
    if not keys:
        raise ValueError(f"The dataset at {meta.root} records none of {list(STATE_FEATURES)}")
    table = read_frame_columns(meta.root, keys)
    frames = len(dataset_frames(meta)[0])
    if len(table) != frames:
        raise ValueError(
            f"The data files at {meta.root} hold {len(table)} frames, the episode table "
            f"{frames}; the dataset is inconsistent (re-record it)"
        )
    features = np.concatenate([np.stack(table[k].to_numpy()) for k in keys], axis=1)
    features = features.astype(np.float64)
    bad = ~np.isfinite(features).all(axis=1)
    if bad.any():
        raise ValueError(
            f"{int(bad.sum())} frames of the dataset at {meta.root} have non-finite {keys} "
            f"(first: index {int(table['index'].to_numpy()[bad][0])}); re-record those episodes"
        )
    return (features - features.mean(0)) / np.maximum(features.std(0), 1e-6)
