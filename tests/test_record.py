"""srpo-record: the dataset it writes, its labels, determinism, bad input and interruption."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import draccus
import numpy as np
import pandas as pd
import pytest
from lerobot.datasets import LeRobotDataset, LeRobotDatasetMetadata, video_utils

from sim_xarm7.experts import FAILURE_MODES, SUCCESS_MODES
from sim_xarm7.recording import (
    CAMERA_KEYS,
    PAPER_FAILURE_MIX,
    dataset_features,
    plan_episode,
    resolve_tasks,
    task_mode_weights,
    validate_mix,
)
from sim_xarm7.tasks import ENV_STATE_DIM, TASKS
from srpo_lerobot.datasets.checkpointed_dataset import STATE_PATH, CheckpointedDataset
from srpo_lerobot.datasets.recording import (
    RecordConfig,
    RecordDatasetConfig,
    open_dataset,
    record,
    validate,
)
from srpo_lerobot.scripts.record import main

# Small images keep rendering cheap. Failures run to the time limit (200 steps), so the tests use
# few of them: with this seed and MIX the plans are clean, clean, grasp_miss.
IMAGE_SIZE = 32
FPS = 10
SEED = 6
MIX = {"clean": 0.6, "grasp_miss": 0.4}


def config(root: Path, **overrides) -> RecordConfig:
    fields = {
        "task": "put_apple",
        "num_episodes": 3,
        "image_size": IMAGE_SIZE,
        "fps": FPS,
        "seed": SEED,
    }
    fields |= {"mix": MIX, "num_workers": 0}
    dataset = RecordDatasetConfig(root=root, commit_every=overrides.pop("commit_every", 10))
    return RecordConfig(**(fields | overrides), dataset=dataset)


def frame_table(root: Path) -> pd.DataFrame:
    return pd.read_parquet(root / "data").sort_values("index").reset_index(drop=True)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> tuple[RecordConfig, dict]:
    cfg = config(tmp_path_factory.mktemp("record") / "dataset")
    return cfg, record(cfg)


def test_dataset_loads_and_yields_action_chunks(recorded):
    cfg, summary = recorded
    chunk = 4
    dataset = LeRobotDataset(
        "local/sim_xarm7",
        root=cfg.dataset.root,
        delta_timestamps={"action": [i / FPS for i in range(chunk)]},
        video_backend="pyav",
    )
    assert dataset.num_episodes == 3 and len(dataset) == summary["frames_recorded"]
    first = dataset[0]
    assert first["action"].shape == (chunk, 8)
    assert not first["action_is_pad"].any()
    assert first["observation.images.front"].shape == (3, IMAGE_SIZE, IMAGE_SIZE)
    assert first["observation.images.wrist"].shape == (3, IMAGE_SIZE, IMAGE_SIZE)
    assert first["observation.state"].shape == (8,)
    assert "apple" in first["task"]  # the language instruction of the episode
    # The chunk from an episode's last frame is padded, never borrowed from the next episode.
    end = dataset.meta.episodes["dataset_to_index"][0] - 1
    last = dataset[end]
    assert last["episode_index"] == 0
    assert last["action_is_pad"].tolist() == [False] + [True] * (chunk - 1)
    frames = frame_table(cfg.dataset.root)
    assert np.allclose(last["action"][0].numpy(), frames.loc[end, "action"])
    progress = frames["sim.progress"].to_numpy()
    assert ((progress >= 0) & (progress <= 1)).all()


def test_finished_dataset_has_a_card_named_features_and_no_lock(recorded):
    """Runs before the tests that reopen the recorded dataset (they hold its lock)."""
    cfg, summary = recorded
    root = cfg.dataset.root
    assert not (root / "meta" / ".srpo_record.lock").exists()
    card = (root / "README.md").read_text()
    assert f"episodes: {summary['episodes_total']}" in card and "| put_apple |" in card
    assert f"success rate: {summary['success_rate']:.1%}" in card
    features = json.loads((root / "meta" / "info.json").read_text())["features"]
    names = features["observation.environment_state"]["names"]
    assert len(names) == ENV_STATE_DIM == len(set(names)) and names[:3] == [
        "tcp.x",
        "tcp.y",
        "tcp.z",
    ]


def test_episode_labels_are_the_detector_outcome_and_the_planned_mode(recorded):
    cfg, _ = recorded
    episodes = pd.read_parquet(cfg.dataset.root / "meta/episodes").sort_values("episode_index")
    frames = frame_table(cfg.dataset.root)
    tasks = resolve_tasks(cfg.task)
    mix = validate_mix(cfg.mix)
    for row in episodes.itertuples():
        steps = frames[frames["episode_index"] == row.episode_index]
        assert row.success == bool(steps["next.success"].iloc[-1])
        assert row.expert_mode == plan_episode(row.episode_index, tasks, mix, cfg.seed).mode
        assert row.task_name == "put_apple"
        # Successful episodes end at the first success; failures never reach it.
        assert steps["next.success"].iloc[:-1].sum() == 0


def test_worker_count_does_not_change_the_dataset(recorded, tmp_path):
    cfg, _ = recorded
    parallel = config(tmp_path / "parallel", num_episodes=2, num_workers=2)
    record(parallel)
    serial_frames = frame_table(cfg.dataset.root)
    serial_frames = serial_frames[serial_frames["episode_index"] < 2]
    columns = [
        "observation.state",
        "observation.environment_state",
        "action",
        "next.success",
        "sim.progress",
    ]
    parallel_frames = frame_table(parallel.dataset.root)
    for column in columns:
        assert np.array_equal(np.stack(serial_frames[column]), np.stack(parallel_frames[column])), (
            column
        )


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"task": "put_banana"}, "valid tasks: " + ", ".join(sorted(TASKS))),
        ({"mix": {"clean": 0.7, "fly_away": 0.3}}, "unknown expert mode"),
        ({"mix": {"clean": 0.7, "drop": 0.6}}, "sum to 1"),
        ({"mix": {"clean": 1.2, "drop": -0.2}}, ">= 0"),
        ({"mix": {}}, "empty"),
        ({"image_size": 8}, "image_size >= 16"),
    ],
)
def test_bad_input_is_rejected_with_the_reason(tmp_path, overrides, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        record(config(tmp_path / "never", **overrides))
    assert not (tmp_path / "never").exists()


def test_cli_error_names_the_valid_tasks(tmp_path, monkeypatch):
    monkeypatch.setattr(
        sys, "argv", ["srpo-record", "--task=nope", f"--dataset.root={tmp_path / 'x'}"]
    )
    with pytest.raises(SystemExit) as error:
        main()
    assert "unknown task 'nope'" in str(error.value) and "put_apple" in str(error.value)


def test_a_task_list_pins_the_round_robin_order():
    # A recipe naming its tasks keeps its episodes when a new task is registered (`all` would not).
    tasks = resolve_tasks("put_pear, fold_towel")
    assert tasks == ("put_pear", "fold_towel")
    assert [plan_episode(i, tasks, PAPER_FAILURE_MIX, SEED).task for i in range(3)] == [
        "put_pear",
        "fold_towel",
        "put_pear",
    ]
    assert resolve_tasks("all") == tuple(sorted(TASKS))
    with pytest.raises(ValueError, match="names a task twice"):
        resolve_tasks("put_pear,put_pear")
    with pytest.raises(ValueError, match="unknown task 'put_banana'"):
        resolve_tasks("put_pear,put_banana")


def test_existing_root_is_never_overwritten(tmp_path):
    root = tmp_path / "mine"
    root.mkdir()
    (root / "notes.txt").write_text("keep me")
    with pytest.raises(FileExistsError, match="--resume"):
        record(config(root))
    with pytest.raises(FileNotFoundError, match="not written by srpo-record"):
        record(config(root, resume=True))
    assert [p.name for p in root.iterdir()] == ["notes.txt"]


def test_resume_with_a_different_recipe_is_refused(recorded):
    cfg, _ = recorded
    before = (cfg.dataset.root / STATE_PATH).read_text()
    with pytest.raises(ValueError, match=f"seed: stored {SEED}, asked {SEED + 1}"):
        record(config(cfg.dataset.root, seed=SEED + 1, num_episodes=5, resume=True))
    assert (cfg.dataset.root / STATE_PATH).read_text() == before


def test_a_second_writer_is_refused(recorded):
    cfg, _ = recorded
    same = config(cfg.dataset.root, resume=True)
    writer = open_dataset(same)
    try:
        with pytest.raises(BlockingIOError, match="another srpo-record process is writing"):
            open_dataset(same)
    finally:
        writer.commit(reopen=False)
    assert open_dataset(same).committed_episodes == 3  # the lock went with the first writer


def _start_cli(root: Path, *args: str) -> subprocess.Popen:
    command = [
        sys.executable,
        "-m",
        "srpo_lerobot.scripts.record",
        f"--dataset.root={root}",
        "--task=put_apple",
    ]
    command += [
        f"--image_size={IMAGE_SIZE}",
        f"--seed={SEED}",
        "--mix={clean: 1.0}",
        "--num_workers=0",
    ]
    return subprocess.Popen(
        [*command, *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )


def _wait_for(condition, process: subprocess.Popen, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert process.poll() is None, process.stderr.read()
        assert time.monotonic() < deadline, "recording made no progress"
        time.sleep(0.2)


def _read_count(path: Path, key: str) -> int:
    """A count from a JSON file another process is writing (0 while missing or half-written)."""
    try:
        return json.loads(path.read_text())[key]
    except (FileNotFoundError, json.JSONDecodeError):
        return 0


def test_interrupted_recording_keeps_saved_episodes_and_resume_completes(tmp_path, monkeypatch):
    root = tmp_path / "dataset"
    target = 4
    clean = {"clean": 1.0}
    # Ctrl-C after the first commit: the run saves what it has and the dataset loads as is. The
    # SIGINT is sent from inside the recording loop, so it cannot miss its moment on a slow machine.
    committed = threading.Event()
    add_episode = CheckpointedDataset.add_episode

    def add_episode_then_ctrl_c(self, *args, **kwargs):
        add_episode(self, *args, **kwargs)
        if self.committed_episodes >= 1 and not committed.is_set():
            committed.set()
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(CheckpointedDataset, "add_episode", add_episode_then_ctrl_c)
    with pytest.raises(KeyboardInterrupt):
        record(config(root, num_episodes=target, mix=clean, commit_every=1))
    monkeypatch.undo()
    assert committed.is_set()
    saved = LeRobotDataset("local/sim_xarm7", root=root, video_backend="pyav").num_episodes
    assert 1 <= saved < target
    first_episode = frame_table(root).query("episode_index == 0")

    # A hard kill in the middle of an uncommitted batch of episodes: resume rolls it back, goes on.
    process = _start_cli(root, f"--num_episodes={target}", "--dataset.commit_every=100", "--resume")
    _wait_for(lambda: _read_count(root / "meta/info.json", "total_episodes") > saved, process)
    os.kill(process.pid, signal.SIGKILL)
    process.wait(timeout=60)

    record(config(root, num_episodes=target, mix=clean, resume=True))
    dataset = LeRobotDataset("local/sim_xarm7", root=root, video_backend="pyav")
    assert dataset.num_episodes == target
    frames = frame_table(root)
    assert frames["index"].tolist() == list(range(len(frames)))
    assert frames.query("episode_index == 0").equals(first_episode)
    state = json.loads((root / STATE_PATH).read_text())
    on_disk = sorted(
        path.relative_to(root).as_posix()
        for directory in ("data", "videos", "meta/episodes")
        for path in (root / directory).rglob("*")
        if path.is_file()
    )
    assert state["files"] == on_disk
    assert dataset[len(dataset) - 1]["observation.images.front"].shape == (
        3,
        IMAGE_SIZE,
        IMAGE_SIZE,
    )


@pytest.mark.parametrize(
    "recipe", sorted((Path(__file__).parents[1] / "datasets").glob("*.yaml")), ids=lambda p: p.name
)
def test_dataset_recipes_are_valid(recipe, tmp_path):
    cfg = draccus.parse(
        RecordConfig, config_path=recipe, args=[f"--dataset.root={tmp_path / 'new'}"]
    )
    tasks, mix = validate(cfg)
    success_share = sum(w for mode, w in mix.items() if mode in SUCCESS_MODES)
    assert 0 < success_share < 1, "a recipe for SRPO needs both successes and failures"
    for task in tasks:
        task_mode_weights(task, mix)


def test_default_mix_is_the_paper_ratio():
    assert sum(
        w for mode, w in PAPER_FAILURE_MIX.items() if mode in SUCCESS_MODES
    ) == pytest.approx(0.7)
    # The paper's real-robot kinds: clean, pause, regrasp and the five classic failures (the
    # imperfect-operator and near-miss modes belong to the regimes recipes, not the default).
    assert {mode for mode, w in PAPER_FAILURE_MIX.items() if w > 0} == {
        "clean",
        "pause",
        "regrasp",
        "grasp_miss",
        "drop",
        "wrong_object",
        "stall",
        "timeout",
    }
    assert set(PAPER_FAILURE_MIX) <= set(SUCCESS_MODES + FAILURE_MODES)


def test_sigterm_while_an_episode_is_saved_keeps_that_episode(tmp_path, monkeypatch):
    """`kill PID` lands inside LeRobot's save_episode (after it has consumed the episode buffer's
    size): the save completes, the interruption follows, and the episode is committed."""
    root = tmp_path / "dataset"
    save_episode_tasks = LeRobotDatasetMetadata.save_episode_tasks

    def save_episode_tasks_then_sigterm(self, *args, **kwargs):
        os.kill(os.getpid(), signal.SIGTERM)
        return save_episode_tasks(self, *args, **kwargs)

    monkeypatch.setattr(
        LeRobotDatasetMetadata, "save_episode_tasks", save_episode_tasks_then_sigterm
    )
    with pytest.raises(KeyboardInterrupt, match="signal 15"):
        record(config(root, num_episodes=3, mix={"clean": 1.0}, commit_every=10))
    monkeypatch.undo()
    assert json.loads((root / STATE_PATH).read_text())["episodes"] == 1
    assert LeRobotDataset("local/sim_xarm7", root=root, video_backend="pyav").num_episodes == 1


def test_a_starved_video_encoder_loses_no_frame(tmp_path, monkeypatch):
    """LeRobot's streaming encoder drops frames once its queue is full; a recorder whose encoder
    thread falls behind the sim (busy cores) must still write every frame to the video."""
    run = video_utils._CameraEncoderThread.run

    def late_run(self):
        time.sleep(2.0)  # the episode's 50 frames arrive before the encoder takes any
        run(self)

    monkeypatch.setattr(video_utils._CameraEncoderThread, "run", late_run)
    length, root = 50, tmp_path / "dataset"
    features = dataset_features(IMAGE_SIZE, ENV_STATE_DIM)
    writer = CheckpointedDataset.create(root, "local/starved", FPS, features, {}, "xarm7")
    rng = np.random.default_rng(0)
    frames = {
        key: rng.integers(0, 255, (length, *spec["shape"]), dtype=np.uint8)
        if spec["dtype"] == "video"
        else np.zeros((length, *spec["shape"]), dtype=spec["dtype"])
        for key, spec in features.items()
    }
    writer.add_episode(frames, "put the apple on the plate", {"success": True})
    writer.commit(reopen=False)
    dataset = LeRobotDataset("local/starved", root=root, video_backend="pyav")
    last = dataset[length - 1]  # decodes the video's final timestamp
    assert all(last[key].shape == (3, IMAGE_SIZE, IMAGE_SIZE) for key in CAMERA_KEYS.values())
