"""A real robot's dataset, start to finish: label -> score -> viz -> train, on a LeRobot-written
480x640 h264 dataset with the keys `image` / `state` / `actions` and no success labels."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from real_dataset_fixture import (
    CAMERA,
    is_success,
    write_real_dataset,
    write_v21_dataset,
)

from srpo_lerobot.datasets.episodes import DatasetConfig, DatasetError, EpisodeReader
from srpo_lerobot.datasets.labels import LABELS_FILENAME, LabelsError
from srpo_lerobot.datasets.progress_file import PROGRESS_FILENAME
from srpo_lerobot.rewards.srpo.encoders.random_cnn import RandomCNNConfig
from srpo_lerobot.rewards.srpo.encoders.world_model import WorldModelConfig
from srpo_lerobot.rewards.srpo.scoring import ScoreConfig, score_dataset, write_outputs
from srpo_lerobot.scripts import label as label_script
from srpo_lerobot.scripts import train as train_script
from srpo_lerobot.viz.rerun_views import VizConfig, visualize

EPISODES, FRAMES = 4, 20
# LeRobot's ACT refuses a state-only input ("at least one image or the environment state"),
# so the state-only policy here is the project's srpo_flow.
TINY_STATE_POLICY = [
    "--policy.type=srpo_flow",
    "--policy.device=cpu",
    "--batch_size=4",
    '--rename_map={"state": "observation.state", "actions": "action"}',
    "--input_features=[observation.state]",
]


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    """The fixture as LeRobot wrote it (copied by each test before anything writes beside it)."""
    return write_real_dataset(
        tmp_path_factory.mktemp("own") / "robot", EPISODES, FRAMES, with_reward=True
    )


@pytest.fixture
def root(pristine, tmp_path) -> Path:
    copy = tmp_path / "robot"
    shutil.copytree(pristine, copy)
    return copy


def dataset_files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name != LABELS_FILENAME
    }


def label(monkeypatch, *args: str) -> None:
    monkeypatch.setattr(sys, "argv", ["srpo-label", *args])
    label_script.main()


def score(root: Path, out: Path | None = None, **dataset) -> dict:
    cfg = ScoreConfig(
        dataset=DatasetConfig(root=root, camera=CAMERA, **dataset),
        encoder=RandomCNNConfig(image_size=32),
        output_dir=out,
    )
    result = score_dataset(cfg)
    write_outputs(result, Path(out or root))
    return result.summary


def test_fixture_looks_like_a_real_robot_dataset(pristine):
    info = json.loads((pristine / "meta" / "info.json").read_text())
    features = info["features"]
    assert info["codebase_version"] == "v3.0" and info["fps"] == 30
    assert features[CAMERA]["dtype"] == "video" and features[CAMERA]["shape"] == [480, 640, 3]
    assert features[CAMERA]["info"]["video.codec"] == "h264"
    assert {"state", "actions"} <= set(features)
    assert not any(k.startswith("observation.") or "success" in k for k in features)


def test_camera_key_exact_name_wins_and_unknown_lists_videos(pristine):
    reader = EpisodeReader(DatasetConfig(root=pristine, camera="image"), require_labels=False)
    assert reader.cfg.camera == "image" and reader.frame_shape == (480, 640, 3)
    small = EpisodeReader(
        DatasetConfig(root=pristine, camera="image"), require_labels=False, image_size=48
    )
    for ep in range(EPISODES):  # every frame reached the video (each timestamp decodes)
        assert small.read(ep).frames.shape == (FRAMES, 48, 48, 3)
    with pytest.raises(DatasetError, match=r"choose from \['image'\]"):
        EpisodeReader(DatasetConfig(root=pristine, camera="wrist"), require_labels=False)


def test_unlabelled_dataset_error_names_srpo_label(pristine):
    with pytest.raises(DatasetError, match=r"srpo-label --dataset\.root="):
        EpisodeReader(DatasetConfig(root=pristine, camera=CAMERA))


def test_label_sources_agree_and_never_touch_the_dataset(root, monkeypatch, tmp_path):
    before = dataset_files(root)
    truth = {ep: is_success(ep) for ep in range(EPISODES)}
    label(monkeypatch, f"--dataset.root={root}", "--from_feature=next.reward")
    by_feature = json.loads((root / LABELS_FILENAME).read_text())["episodes"]
    assert {int(k): v["success"] for k, v in by_feature.items()} == truth

    csv = tmp_path / "labels.csv"
    csv.write_text("episode_index,success\n" + "".join(f"{e},{int(s)}\n" for e, s in truth.items()))
    other = tmp_path / "other.json"
    label(monkeypatch, f"--dataset.root={root}", f"--csv={csv}", f"--dataset.labels={other}")
    by_csv = json.loads(other.read_text())["episodes"]
    assert {int(k): v["success"] for k, v in by_csv.items()} == truth
    assert dataset_files(root) == before

    with pytest.raises(SystemExit):
        label(monkeypatch, f"--dataset.root={root}", "--success=[0]", "--failure=[0]")
    with pytest.raises(SystemExit):
        label(monkeypatch, f"--dataset.root={root}", "--success=[99]")


def test_review_is_resumable_and_saves_each_answer(root, monkeypatch, capsys, tmp_path):
    label(monkeypatch, f"--dataset.root={root}", "--success=[0]")
    answers = iter(["maybe", "n"])  # then input runs out: stop, keep what was said

    def ask(prompt):
        try:
            return next(answers)
        except StopIteration:
            raise EOFError from None

    monkeypatch.setattr("builtins.input", ask)
    review_dir = tmp_path / "review"
    label(monkeypatch, f"--dataset.root={root}", "--review=true", f"--review_dir={review_dir}")
    saved = json.loads((root / LABELS_FILENAME).read_text())["episodes"]
    assert saved["1"] == {"success": False, "length": FRAMES, "source": "review"}
    assert set(saved) == {"0", "1"}
    assert (review_dir / "episode_000001_image_last.png").is_file()
    out = capsys.readouterr().out
    assert "episode 1: 20 frames" in out and "please answer" in out

    answers = iter(["y", "s"])
    label(monkeypatch, f"--dataset.root={root}", "--review=true", f"--review_dir={review_dir}")
    saved = json.loads((root / LABELS_FILENAME).read_text())["episodes"]
    assert saved["2"]["success"] is True and "3" not in saved  # 0, 1 not asked again; 3 skipped


def test_labels_for_another_dataset_are_refused(root, monkeypatch):
    label(monkeypatch, f"--dataset.root={root}", "--success=[0]")
    record = json.loads((root / LABELS_FILENAME).read_text())
    record["episodes"]["0"]["length"] = 7
    (root / LABELS_FILENAME).write_text(json.dumps(record))
    with pytest.raises(LabelsError, match="another dataset"):
        EpisodeReader(DatasetConfig(root=root, camera=CAMERA))


def test_unlabelled_episodes_are_left_out_or_scored_as_failures(root, monkeypatch):
    label(monkeypatch, f"--dataset.root={root}", "--success=[0,2]", "--failure=[1]")
    summary = score(root)
    assert summary["counts"]["episodes"] == 3 and summary["dataset"]["labels"]["unlabelled"] == 1
    progress = pd.read_parquet(root / PROGRESS_FILENAME)
    assert sorted(progress["episode_index"].unique()) == [0, 1, 2]
    summary = score(root, unlabelled="failure")
    assert summary["counts"] == {**summary["counts"], "episodes": 4, "failures": 2}


def test_label_score_viz_train_on_the_fixture(root, monkeypatch, tmp_path):
    """The whole path, with results kept out of the dataset folder (--output_dir)."""
    before = dataset_files(root)
    label(monkeypatch, f"--dataset.root={root}", "--success=[0,2]", "--failure=[1,3]")
    out = tmp_path / "out"
    summary = score(root, out=out, episodes=[0, 1, 2])  # a subset, as srpo-score allows
    assert summary["counts"]["frames"] == 3 * FRAMES and summary["dataset"]["image_size"] == 32
    progress_path = out / PROGRESS_FILENAME

    viz = visualize(
        VizConfig(
            dataset=DatasetConfig(root=root, camera=CAMERA),
            progress_path=progress_path,
            save=tmp_path / "viz.rrd",
            plots_dir=tmp_path / "plots",
        )
    )
    assert set(viz["episodes"]) <= {0, 1, 2} and Path(viz["rrd"]).is_file()
    with pytest.raises(ValueError, match="not in the progress file"):
        visualize(
            VizConfig(
                dataset=DatasetConfig(root=root, camera=CAMERA),
                progress_path=progress_path,
                episodes=[3],
                save=tmp_path / "x.rrd",
                plots_dir=tmp_path / "plots",
            )
        )

    run = tmp_path / "run"
    # awr_state (the default) reads observation.state from the dataset itself; renamed keys: awr
    args = [f"--dataset.root={root}", *TINY_STATE_POLICY, "--weighting=awr", "--steps=20"]
    args += ["--save_freq=20"]
    args += [f"--progress_path={progress_path}", f"--output_dir={run}", "--seed=0"]
    monkeypatch.setattr(sys, "argv", ["srpo-train", *args])
    train_script.main()
    config = json.loads((run / "checkpoints/last/pretrained_model/train_config.json").read_text())
    assert config["dataset"]["episodes"] == [0, 1, 2]  # the scored episodes only
    policy = json.loads((run / "checkpoints/last/pretrained_model/config.json").read_text())
    assert set(policy["input_features"]) == {"observation.state"}
    assert set(policy["output_features"]) == {"action"}
    assert dataset_files(root) == before


def test_world_model_goes_under_output_dir_with_small_frames(root, monkeypatch, tmp_path):
    label(monkeypatch, f"--dataset.root={root}", "--success=[0,2]", "--failure=[1,3]")
    out = tmp_path / "out"
    cfg = ScoreConfig(
        dataset=DatasetConfig(root=root, camera=CAMERA),
        encoder=WorldModelConfig(image_size=32, steps=3, batch_pairs=8),
        output_dir=out,
    )
    summary = score_dataset(cfg).summary
    record = json.loads((out / "srpo_world_model" / "config.json").read_text())
    assert record["image_shape"] == [32, 32, 3]
    assert record["frames_file_bytes"] < EPISODES * FRAMES * 32 * 32 * 3 + 4096
    assert summary["encoder"]["frames_file_bytes"] == record["frames_file_bytes"]
    assert not (root / "srpo_world_model").exists()
    assert not list((out / "srpo_world_model").glob(".srpo_wm_*"))  # frames removed


def test_v21_dataset_names_the_offline_convert_command_which_works(tmp_path):
    root = write_v21_dataset(tmp_path / "old", episodes=3, frames=10)
    with pytest.raises(DatasetError, match=r"v2\.1") as err:
        EpisodeReader(DatasetConfig(root=root, camera=CAMERA), require_labels=False)
    command = str(err.value).split(": ", 2)[-1]
    assert "--push-to-hub=false" in command
    argv = command.split()
    assert argv[0] == "python"
    subprocess.run([sys.executable, *argv[1:]], check=True, capture_output=True, timeout=240)
    reader = EpisodeReader(DatasetConfig(root=root, camera=CAMERA), require_labels=False)
    assert reader.meta.total_episodes == 3
    frames = reader.read(2).frames
    assert frames.shape == (10, 96, 128, 3)
