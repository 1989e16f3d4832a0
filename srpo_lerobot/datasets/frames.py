"""The training frame reader: LeRobot's own, decoding only the cameras a policy reads and serving
numeric rows and action chunks from memory (most of a state-only step was spent in `datasets`)."""

from __future__ import annotations

import datasets
import numpy as np
import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.datasets import (
    LeRobotDataset,
)
from lerobot.datasets.dataset_reader import DatasetReader


def _holds_numbers_only(feature) -> bool:
    """Whether a `datasets` feature is a number or a (nested) list of numbers."""
    if isinstance(feature, datasets.Value):
        return feature.dtype not in ("string", "large_string")
    inner = getattr(feature, "feature", None)
    return inner is not None and _holds_numbers_only(inner)


def _as_row_tensors(key: str, values: np.ndarray) -> torch.Tensor:
    """A numeric column as the dtype LeRobot's per-row `torch.tensor(x)` gives (floats -> float32)."""
    for kind, dtype in (
        (np.bool_, torch.bool),
        (np.integer, torch.int64),
        (np.floating, torch.float32),
    ):
        if np.issubdtype(values.dtype, kind):
            return torch.from_numpy(values).to(dtype)
    raise TypeError(f"column {key} holds {values.dtype}, not numbers")


class FramesInMemory:
    """Stand-in for a reader's `hf_dataset` that serves single rows from columns held in memory.

    Stock LeRobot reads every row and chunk through `datasets` (a deep copy of the features per
    read): over three quarters of a state-only ACT step. Without images the columns are a few MB
    for tens of thousands of frames; anything else goes to the real dataset.
    """

    def __init__(self, hf_dataset):
        self.hf_dataset = hf_dataset
        table = hf_dataset.with_format("numpy")[:]
        self.columns = {key: _as_row_tensors(key, values) for key, values in table.items()}

    def __getitem__(self, key):
        if isinstance(key, int | np.integer):
            return {name: column[key] for name, column in self.columns.items()}
        return self.hf_dataset[key]

    def __len__(self) -> int:
        return len(self.hf_dataset)

    def __getattr__(self, name: str):
        if name == "hf_dataset":  # not set yet, e.g. while unpickling in a DataLoader worker
            raise AttributeError(name)
        return getattr(self.hf_dataset, name)


class PolicyFramesReader(DatasetReader):
    """LeRobot's frame reader, decoding only the videos the policy reads (none if state only),
    with rows and action chunks served from memory when the data files hold numbers only."""

    def __init__(self, video_keys: set[str], **reader_args):
        super().__init__(**reader_args)
        self.video_keys = video_keys

    def load_and_activate(self) -> None:
        super().load_and_activate()
        if not all(map(_holds_numbers_only, self.hf_dataset.features.values())):
            return  # images or strings in the data files: rows stay on disk
        self.hf_dataset = FramesInMemory(self.hf_dataset)
        episodes = self._meta.episodes
        self.episode_bounds = dict(
            zip(
                episodes["episode_index"],
                zip(episodes["dataset_from_index"], episodes["dataset_to_index"], strict=True),
                strict=True,
            )
        )

    def _get_query_indices(self, abs_idx: int, ep_idx: int):
        if not isinstance(self.hf_dataset, FramesInMemory):
            return super()._get_query_indices(abs_idx, ep_idx)
        start, end = self.episode_bounds[ep_idx]
        query_indices, padding = {}, {}
        for key, deltas in self.delta_indices.items():
            wanted = abs_idx + np.asarray(deltas)
            query_indices[key] = np.clip(wanted, start, end - 1).tolist()
            padding[f"{key}_is_pad"] = torch.from_numpy((wanted < start) | (wanted >= end))
        return query_indices, padding

    def _query_videos(self, query_timestamps: dict[str, list[float]], ep_idx: int) -> dict:
        return super()._query_videos(query_timestamps, ep_idx) if query_timestamps else {}

    def _query_hf_dataset(self, query_indices: dict[str, list[int]]) -> dict:
        if not isinstance(self.hf_dataset, FramesInMemory):
            return super()._query_hf_dataset(query_indices)
        result = {}
        for key, q_idx in query_indices.items():
            if key in self._meta.video_keys:
                continue
            rows = (
                q_idx
                if self._absolute_to_relative_idx is None
                else [self._absolute_to_relative_idx[idx] for idx in q_idx]
            )
            result[key] = self.hf_dataset.columns[key][rows]
        return result

    def _get_query_timestamps(self, current_ts, query_indices=None):
        timestamps = super()._get_query_timestamps(current_ts, query_indices)
        return {key: ts for key, ts in timestamps.items() if key in self.video_keys}


def use_policy_frames_reader(dataset: LeRobotDataset, policy: PreTrainedConfig) -> None:
    """Install `PolicyFramesReader`: skip cameras the policy ignores, chunks from memory."""
    video_keys = set(dataset.meta.video_keys)
    if dataset.image_transforms is None:  # image transforms expect every camera
        video_keys &= set(policy.image_features)
    dataset.reader = PolicyFramesReader(
        video_keys,
        meta=dataset.meta,
        root=dataset.root,
        episodes=dataset.episodes,
        tolerance_s=dataset.tolerance_s,
        video_backend=dataset._video_backend,
        delta_timestamps=dataset.delta_timestamps,
        image_transforms=dataset.image_transforms,
        return_uint8=dataset._return_uint8,
        depth_output_unit=dataset._depth_output_unit,
    )
    dataset.reader.load_and_activate()
