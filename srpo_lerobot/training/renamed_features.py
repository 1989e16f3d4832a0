"""`--rename_map` for a fresh policy: train on a dataset whose keys are not LeRobot's
(`state`, `actions`, `image`) without rewriting it.

LeRobot 0.6.1's `--rename_map` renames observations of a *pretrained* policy's inputs only
(TrainPipelineConfig refuses it for a fresh one). Here the dataset is read under its own names
and every item, the feature table and the statistics are presented under the mapped names
(`{"state": "observation.state", "actions": "action"}`), so the policy, its processors and its
delta timestamps see a standard dataset. The files on disk are untouched.
"""

from __future__ import annotations

import copy
from types import SimpleNamespace

import torch
from lerobot.datasets import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.processor.rename_processor import rename_stats

from srpo_lerobot.datasets.frames import use_policy_frames_reader

RESERVED = ("index", "episode_index", "frame_index", "timestamp", "task_index")


def check_rename_map(rename_map: dict[str, str], meta: LeRobotDatasetMetadata) -> None:
    """Every source is a feature, no target already exists or repeats, bookkeeping is kept."""
    unknown = sorted(set(rename_map) - set(meta.features))
    if unknown:
        raise ValueError(
            f"--rename_map renames {unknown}, which the dataset at {meta.root} does not have; "
            f"its features: {sorted(meta.features)}"
        )
    reserved = sorted((set(rename_map) | set(rename_map.values())) & set(RESERVED))
    if reserved:
        raise ValueError(f"--rename_map cannot rename LeRobot's bookkeeping columns {reserved}")
    targets = list(rename_map.values())
    clashes = sorted(
        {t for t in targets if targets.count(t) > 1}
        | (set(targets) & (set(meta.features) - set(rename_map)))
    )
    if clashes:
        raise ValueError(f"--rename_map maps onto {clashes}, which already exist or repeat")


def renamed_metadata(meta: LeRobotDatasetMetadata, rename_map: dict[str, str]):
    """A copy of `meta` whose features and stats carry the mapped names (nothing is written)."""
    renamed = copy.copy(meta)
    renamed.info = copy.copy(meta.info)
    renamed.info.features = {rename_map.get(k, k): v for k, v in meta.info.features.items()}
    renamed.stats = rename_stats(meta.stats, rename_map) if meta.stats is not None else None
    return renamed


class RenamedDataset(torch.utils.data.Dataset):
    """A LeRobotDataset whose items and metadata use the mapped names; the rest is delegated."""

    def __init__(self, dataset: LeRobotDataset, rename_map: dict[str, str]):
        self.dataset = dataset
        self.rename_map = dict(rename_map)
        self.meta = renamed_metadata(dataset.meta, rename_map)
        self.item_names = {
            **rename_map,
            **{f"{k}_is_pad": f"{v}_is_pad" for k, v in rename_map.items()},
        }

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, idx):
        item = self.dataset[idx]
        return {self.item_names.get(k, k): v for k, v in item.items()}

    def __getattr__(self, name: str):
        return getattr(self.__dict__["dataset"], name)


def make_renamed_dataset(cfg, rename_map: dict[str, str]) -> RenamedDataset:
    """LeRobot's `make_dataset`, reading the dataset under its own names and serving the mapped
    ones; delta timestamps are resolved on the mapped names (e.g. the `action` chunk)."""
    meta = LeRobotDatasetMetadata(cfg.dataset.repo_id, root=cfg.dataset.root)
    check_rename_map(rename_map, meta)
    inverse = {v: k for k, v in rename_map.items()}
    deltas = resolve_delta_timestamps(cfg.trainable_config, renamed_metadata(meta, rename_map))
    deltas = {inverse.get(k, k): v for k, v in deltas.items()} if deltas else None
    dataset = LeRobotDataset(
        cfg.dataset.repo_id,
        root=cfg.dataset.root,
        episodes=cfg.dataset.episodes,
        delta_timestamps=deltas,
        revision=cfg.dataset.revision,
        video_backend=cfg.dataset.video_backend,
        return_uint8=True,
        tolerance_s=cfg.tolerance_s,
    )
    return RenamedDataset(dataset, rename_map)


def install_frames_reader(dataset, policy, rename_map: dict[str, str]) -> None:
    """The fast frame reader on the dataset itself (under a rename, on the wrapped one, with the
    policy's cameras under their names on disk)."""
    if not rename_map:
        use_policy_frames_reader(dataset, policy)
        return
    inverse = {v: k for k, v in rename_map.items()}
    cameras = SimpleNamespace(image_features=[inverse.get(k, k) for k in policy.image_features])
    use_policy_frames_reader(dataset.dataset, cameras)
