"""Merging datasets (srpo-retrain's buffer): a merged set can itself be merged again, round after
round, even when its sources were written in several commits (several meta/episodes files)."""

from pathlib import Path

import pandas as pd
from lerobot.datasets import LeRobotDataset

from srpo_lerobot.datasets.merge import dataset_summary, merge
from srpo_lerobot.datasets.recording import RecordConfig, RecordDatasetConfig, record


def recording(root: Path, seed: int) -> Path:
    record(
        RecordConfig(
            task="put_apple",
            num_episodes=2,
            image_size=32,
            seed=seed,
            mix={"clean": 1.0},
            num_workers=0,
            dataset=RecordDatasetConfig(root=root, commit_every=1),  # one episode file a commit
        )
    )
    return root


def test_a_merged_set_merges_again_and_its_episode_rows_name_their_files(tmp_path):
    a, b, c = (recording(tmp_path / name, seed) for name, seed in (("a", 1), ("b", 2), ("c", 3)))
    assert len(list((a / "meta" / "episodes").rglob("*.parquet"))) == 2
    merge([a, b], tmp_path / "round1")
    merge([tmp_path / "round1", c], tmp_path / "round2")  # LeRobot's own rows named missing files
    for path in (tmp_path / "round2" / "meta" / "episodes").rglob("*.parquet"):
        rows = pd.read_parquet(path)
        chunk, file = (int(part.split("-")[1].split(".")[0]) for part in path.parts[-2:])
        assert (rows["meta/episodes/chunk_index"] == chunk).all()
        assert (rows["meta/episodes/file_index"] == file).all()
    assert dataset_summary(tmp_path / "round2")["episodes"] == 6
    merged = LeRobotDataset("local/round2", root=tmp_path / "round2", video_backend="pyav")
    assert int(merged[len(merged) - 1]["episode_index"]) == 5
