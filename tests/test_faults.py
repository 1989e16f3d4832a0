"""Fault injection into real small runs: kill -9 at points chosen with a fixed seed, truncated
files, a full disk, two runs at once, inconsistent inputs. Each test asserts what docs/reliability.md
states: nothing committed is lost, the one-line message names the fix, and a resumed result
equals the uninterrupted one."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from lerobot.datasets import LeRobotDataset
from test_train import (
    EPISODE_LENGTH,
    TINY_ACT,
    assert_same_weights,
    checkpoint_weights,
    write_dataset,
    write_progress,
)

from sim_xarm7.recording import dataset_features
from sim_xarm7.tasks import ENV_STATE_DIM
from srpo_lerobot.datasets import checkpointed_dataset
from srpo_lerobot.datasets.checkpointed_dataset import (
    LOCK_PATH,
    UncommittedRecordingError,
)
from srpo_lerobot.datasets.episodes import DatasetConfig, DatasetError, EpisodeReader
from srpo_lerobot.datasets.progress_file import PROGRESS_FILENAME, ProgressFileError, load_progress
from srpo_lerobot.datasets.recording import RecordConfig, RecordDatasetConfig, open_dataset, record
from srpo_lerobot.rewards.srpo.encoders.random_cnn import RandomCNNConfig
from srpo_lerobot.rewards.srpo.encoders.world_model import (
    FRAMES_FILE,
    FRAMES_WORKDIR,
    WorldModelConfig,
    WorldModelEncoder,
    fit_world_model,
)
from srpo_lerobot.rewards.srpo.scoring import (
    CACHE_DIR,
    CACHE_LOCK,
    ScoreConfig,
    score_dataset,
    write_outputs,
)
from srpo_lerobot.scripts import record as record_script
from srpo_lerobot.scripts import score as score_script
from srpo_lerobot.scripts import train as train_script
from srpo_lerobot.scripts import viz as viz_script
from srpo_lerobot.training import trainer
from srpo_lerobot.training.per_sample_loss import PER_SAMPLE_LOSSES
from srpo_lerobot.utils.safetensors_files import CorruptFileError

REPO = Path(__file__).resolve().parents[1]
SEED = 6
EPISODES = 2
RNG = np.random.default_rng(29)  # where the faults strike
# killed right after saving this episode, before its commit: an uncommitted tail
KILL_AFTER_EPISODE = int(RNG.integers(1, EPISODES))
ENV = {**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}


def config(root: Path, **overrides) -> RecordConfig:
    fields = {"task": "put_apple", "num_episodes": EPISODES, "image_size": 32, "seed": SEED}
    fields |= {"mix": {"clean": 1.0}, "num_workers": 0}
    return RecordConfig(
        **(fields | overrides), dataset=RecordDatasetConfig(root=root, commit_every=1)
    )


def dataset_bytes(root: Path) -> dict[str, bytes]:
    """Every file of a dataset but its lock and its card (README.md names the command that wrote
    it), by relative path."""
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.relative_to(root).as_posix() not in (LOCK_PATH, "README.md")
    }


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The uninterrupted recording every interrupted one is compared with."""
    root = tmp_path_factory.mktemp("faults") / "reference"
    record(config(root))
    return root


def run_python(script: str, *args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    """Run `script` in a fresh interpreter (a kill -9 there is a real one)."""
    return subprocess.run(
        [sys.executable, "-c", script, *args],
        env=env or ENV,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        timeout=300,
    )


# srpo-record whose process SIGKILLs itself right after saving episode K, before it is committed.
KILLED_RECORD = """
import os, signal, sys
from srpo_lerobot.datasets.checkpointed_dataset import CheckpointedDataset
from srpo_lerobot.scripts.record import main
kill_after, save = int(sys.argv[1]), CheckpointedDataset.add_episode
def add_episode_then_kill(self, *args, **kwargs):
    save(self, *args, **kwargs)
    if self.num_episodes > kill_after:
        os.kill(os.getpid(), signal.SIGKILL)
CheckpointedDataset.add_episode = add_episode_then_kill
sys.argv = ["srpo-record", *sys.argv[2:]]
main()
"""


def cli(monkeypatch, capsys, module, *args: str) -> tuple[int | str, str]:
    """Run a srpo-* CLI in this process; returns (exit code, stderr then stdout)."""
    monkeypatch.setattr(sys, "argv", [module.__name__, *args])
    code: int | str = 0
    try:
        module.main()
    except SystemExit as exit_:
        code = exit_.code
    captured = capsys.readouterr()
    return code, captured.err + captured.out


def test_record_killed_with_an_uncommitted_tail_is_refused_everywhere_then_repaired(
    reference, tmp_path, monkeypatch, capsys
):
    root = tmp_path / "killed"
    flags = [
        f"--dataset.root={root}",
        "--task=put_apple",
        f"--num_episodes={EPISODES}",
        "--image_size=32",
        f"--seed={SEED}",
        "--mix={clean: 1.0}",
        "--num_workers=0",
        "--dataset.commit_every=1",
    ]
    killed = run_python(KILLED_RECORD, str(KILL_AFTER_EPISODE), *flags)
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-2000:]
    repair = f"srpo-record --repair=true --dataset.root={root}"
    # Every reader names the repair instead of a parquet error (or a silent partial score).
    with pytest.raises(UncommittedRecordingError, match="uncommitted tail") as error:
        EpisodeReader(DatasetConfig(root=root))
    assert repair in str(error.value)
    code, err = cli(monkeypatch, capsys, score_script, f"--dataset.root={root}")
    assert code == 2 and repair in err and "Traceback" not in err
    code, err = cli(
        monkeypatch, capsys, train_script, f"--dataset.root={root}", *TINY_ACT, "--steps=1",
        f"--output_dir={tmp_path / 'train'}", "--seed=0",
    )  # fmt: skip
    assert code == 2 and repair in err and not (tmp_path / "train").exists()
    code, _ = cli(monkeypatch, capsys, viz_script, f"--dataset.root={root}")
    assert repair in str(code)

    code, out = cli(monkeypatch, capsys, record_script, "--repair=true", f"--dataset.root={root}")
    assert code == 0 and f"repaired {root}" in out
    committed = dataset_bytes(root)
    assert EpisodeReader(DatasetConfig(root=root)).indices == list(range(KILL_AFTER_EPISODE))
    expected = dataset_bytes(reference)
    for path in (p for p in committed if p.startswith(("data/", "videos/"))):
        assert committed[path] == expected[path], f"committed {path} changed"  # nothing lost
    record(config(root, resume=True))
    assert dataset_bytes(root) == expected  # the resumed recording is the uninterrupted one


def test_record_killed_before_its_first_commit_starts_afresh(tmp_path, caplog):
    """The folder a kill right after LeRobotDataset.create leaves (meta/info.json, the lock)."""
    for resume in (False, True):
        root = tmp_path / f"resume_{resume}"
        LeRobotDataset.create(
            "local/x", fps=10, features=dataset_features(32, ENV_STATE_DIM), root=root,
            use_videos=True, video_backend="pyav",
        )  # fmt: skip
        (root / LOCK_PATH).touch()
        with caplog.at_level("WARNING"):
            writer = open_dataset(config(root, resume=resume))
        writer.release()
        assert "holds no committed episode" in caplog.text and "afresh" in caplog.text
        assert writer.committed_episodes == 0
    record(config(root, num_episodes=1, resume=True))
    assert LeRobotDataset("local/x", root=root, video_backend="pyav").num_episodes == 1
    user_folder = tmp_path / "mine"
    user_folder.mkdir()
    (user_folder / "notes.txt").write_text("keep me")
    with pytest.raises(FileExistsError, match="--resume"):
        record(config(user_folder))
    assert [p.name for p in user_folder.iterdir()] == ["notes.txt"]


def test_record_on_a_full_disk_says_so_and_resumes(tmp_path, monkeypatch, capsys):
    root = tmp_path / "full"
    calls = []
    write = checkpointed_dataset.write_atomically

    def disk_fills_after_the_first_commit(path, data):
        calls.append(path)
        if len(calls) > 3:  # create's state, then episode 0's labels and state
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        write(path, data)

    monkeypatch.setattr(checkpointed_dataset, "write_atomically", disk_fills_after_the_first_commit)
    flags = [f"--dataset.root={root}", "--num_episodes=2", "--image_size=32", f"--seed={SEED}"]
    flags += ["--mix={clean: 1.0}", "--num_workers=0", "--dataset.commit_every=1"]
    code, _ = cli(monkeypatch, capsys, record_script, *flags)
    message = str(code)
    assert "disk is full" in message and "keeps its 1 committed" in message
    assert "--resume=true" in message
    monkeypatch.setattr(checkpointed_dataset, "write_atomically", write)
    record(config(root, resume=True))
    assert EpisodeReader(DatasetConfig(root=root)).indices == [0, 1]


@pytest.fixture(scope="module")
def train_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("train") / "synthetic"
    write_dataset(root)
    write_progress(root)
    return root


def train_cli(monkeypatch, capsys, *args: str) -> tuple[int, str]:
    return cli(monkeypatch, capsys, train_script, *args)


@pytest.mark.parametrize("steps", [0, -3])
def test_train_refuses_no_steps(train_root, tmp_path, monkeypatch, capsys, steps):
    out = tmp_path / "out"
    code, err = train_cli(
        monkeypatch, capsys, f"--dataset.root={train_root}", *TINY_ACT, f"--steps={steps}",
        f"--output_dir={out}", "--seed=0",
    )  # fmt: skip
    assert code == 2 and "--steps must be >= 1" in err and f"got {steps}" in err
    assert not out.exists()


def test_train_validation_error_is_one_line(train_root, tmp_path, monkeypatch, capsys):
    args = [f"--dataset.root={train_root}", *TINY_ACT, "--awr.beta=0", "--steps=1"]
    code, err = train_cli(monkeypatch, capsys, *args, f"--output_dir={tmp_path / 'o'}")
    assert code == 2 and "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith("srpo-train: error: --awr.beta must be > 0")


def test_train_sigterm_names_the_resume_and_the_resume_is_exact(
    train_root, tmp_path, monkeypatch, capsys
):
    args = [f"--dataset.root={train_root}", *TINY_ACT, "--steps=4", "--save_freq=2", "--seed=5"]
    uninterrupted, out = tmp_path / "uninterrupted", tmp_path / "run"
    assert train_cli(monkeypatch, capsys, *args, f"--output_dir={uninterrupted}")[0] == 0
    act_loss, calls = PER_SAMPLE_LOSSES["act"], []

    def loss_then_sigterm_at_step_3(policy, batch):
        calls.append(1)
        if len(calls) == 3:
            os.kill(os.getpid(), signal.SIGTERM)
        return act_loss(policy, batch)

    monkeypatch.setitem(PER_SAMPLE_LOSSES, "act", loss_then_sigterm_at_step_3)
    code, err = train_cli(monkeypatch, capsys, *args, f"--output_dir={out}")
    resume = f"srpo-train --resume=true --output_dir={out}"
    assert code == 130 and resume in err and "KeyboardInterrupt" not in err
    monkeypatch.setitem(PER_SAMPLE_LOSSES, "act", act_loss)
    assert train_cli(monkeypatch, capsys, "--resume=true", f"--output_dir={out}")[0] == 0
    assert_same_weights(checkpoint_weights(uninterrupted), checkpoint_weights(out))

    # A checkpoint cut short (a full disk, a kill): resuming names the file and the way back.
    weights = out / "checkpoints" / "last" / "pretrained_model" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:100])
    code, err = train_cli(monkeypatch, capsys, "--resume=true", f"--output_dir={out}")
    assert code == 2 and str(weights) in err and "truncated" in err and "000002" in err


def test_train_on_a_full_disk_says_so(train_root, tmp_path, monkeypatch, capsys):
    def full_disk(**checkpoint):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(trainer, "save_checkpoint", full_disk)
    out = tmp_path / "run"
    args = [f"--dataset.root={train_root}", *TINY_ACT, "--steps=2", "--save_freq=1"]
    code, err = train_cli(monkeypatch, capsys, *args, f"--output_dir={out}", "--seed=0")
    # (a "--- Logging error ---" may show: LeRobot's log handler kept an earlier test's stderr)
    assert code == 1 and "srpo-train: error: the disk is full" in err and "OSError:" not in err
    assert f"delete {out} and run the same command again" in err
    assert not any(p.name.startswith(".") for p in (out / "checkpoints").iterdir())  # no torn files


def test_awr_warns_on_no_success_and_on_a_horizon_unlike_the_chunk(
    train_root, tmp_path, monkeypatch, capfd
):
    root = tmp_path / "failures"
    shutil.copytree(train_root, root)
    for path in (root / "meta" / "episodes").rglob("*.parquet"):
        episodes = pd.read_parquet(path)
        episodes["success"] = False
        episodes.to_parquet(path)
    summary = {"counts": {"successes": 0}, "advantage": {"horizon": 2}}
    (root / "srpo_progress.json").write_text(json.dumps(summary))
    args = [f"--dataset.root={root}", *TINY_ACT, "--steps=1", f"--output_dir={tmp_path / 'o'}"]
    # the default (awr_episode_pace) learns from successes alone: it refuses, naming the fixes
    monkeypatch.setattr(sys, "argv", ["srpo-train", *args, "--seed=0"])
    with pytest.raises(SystemExit):
        train_script.main()
    err = capfd.readouterr().err
    assert "no successful episode" in err and "srpo-label" in err and "--weighting=bc" in err
    monkeypatch.setattr(sys, "argv", ["srpo-train", *args, "--weighting=awr", "--seed=0"])
    train_script.main()
    err = capfd.readouterr().err
    assert "no successful episode" in err and "trains as plain BC" in err
    assert "--advantage.horizon=2" in err and "--policy.n_action_steps=4" in err


def test_progress_file_refuses_nan_progress(train_root, tmp_path):
    root = tmp_path / "nan"
    shutil.copytree(train_root, root)
    progress = pd.read_parquet(root / PROGRESS_FILENAME)
    progress.loc[EPISODE_LENGTH + 3, "progress"] = np.nan  # episode 1; advantages stay finite
    progress.to_parquet(root / PROGRESS_FILENAME)
    meta = EpisodeReader(DatasetConfig(root=root)).meta
    with pytest.raises(ProgressFileError, match=r"1 non-finite progress values .*episode 1"):
        load_progress(root / PROGRESS_FILENAME, meta)


def score_config(root: Path, out: Path | None = None) -> ScoreConfig:
    return ScoreConfig(
        dataset=DatasetConfig(root=root), encoder=RandomCNNConfig(), output_dir=out, seed=0
    )


@pytest.fixture(scope="module")
def scored(reference, tmp_path_factory) -> Path:
    """A copy of the reference recording with its progress file."""
    root = tmp_path_factory.mktemp("scored") / "dataset"
    shutil.copytree(reference, root)
    write_outputs(score_dataset(score_config(root)), root)
    return root


def test_progress_file_of_another_recording_with_the_same_layout_is_refused(
    scored, train_root, tmp_path
):
    other = tmp_path / "other"  # the same frames, episodes and features; other content
    shutil.copytree(scored, other)
    for path in (other / "meta" / "episodes").rglob("*.parquet"):
        episodes = pd.read_parquet(path)
        episodes["stats/action/mean"] = [np.asarray(m) + 1.0 for m in episodes["stats/action/mean"]]
        episodes.to_parquet(path)
    meta = EpisodeReader(DatasetConfig(root=other)).meta
    with pytest.raises(
        ProgressFileError, match=r"scored on another dataset .*fingerprint"
    ) as error:
        load_progress(other / PROGRESS_FILENAME, meta)
    assert str(other) in str(error.value) and "srpo-score" in str(error.value)
    load_progress(scored / PROGRESS_FILENAME, EpisodeReader(DatasetConfig(root=scored)).meta)


def test_truncated_video_is_refused_naming_the_episode_and_the_fix(reference, tmp_path):
    root = tmp_path / "truncated"
    shutil.copytree(reference, root)
    video = root / "videos/observation.images.front/chunk-000/file-001.mp4"  # episode 1's
    video.write_bytes(video.read_bytes()[: video.stat().st_size // 3])
    with pytest.raises(DatasetError, match="episode 1: ") as error:
        score_dataset(score_config(root))
    message = str(error.value)
    assert "1 episode(s)" in message and "delete_episodes" in message and "[1]" in message
    assert not (root / PROGRESS_FILENAME).exists()


def test_two_score_runs_at_once_the_second_names_the_first(
    reference, tmp_path, monkeypatch, capsys
):
    root = tmp_path / "shared"
    shutil.copytree(reference, root)
    lock = root / CACHE_DIR / CACHE_LOCK
    holder = subprocess.Popen(  # another srpo-score holding the cache
        [sys.executable, "-c", HOLD_LOCK, str(lock)], env=ENV, stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        args = [f"--dataset.root={root}", "--encoder.type=random_cnn"]
        code, err = cli(monkeypatch, capsys, score_script, *args)
        assert code == 2 and "another srpo-score run is using" in err
        assert f"pid {holder.pid}" in err and "--output_dir" in err
    finally:
        holder.kill()  # like kill -9: the lock goes with the process
        holder.wait()
    assert cli(monkeypatch, capsys, score_script, *args)[0] == 0
    assert (root / PROGRESS_FILENAME).is_file() and not (root / CACHE_DIR).exists()


HOLD_LOCK = """
import sys, time
from pathlib import Path
from srpo_lerobot.utils.locks import exclusive_lock
with exclusive_lock(Path(sys.argv[1]), "busy"):
    print("locked", flush=True)
    time.sleep(300)
"""

# The world-model fit, SIGKILLed once every frame is decoded (its largest temp file written).
KILLED_FIT = """
import os, signal, sys
from srpo_lerobot.rewards.srpo.encoders import world_model
from srpo_lerobot.scripts.fit_encoder import main
collect = world_model.collect_frames
def collect_then_kill(*args):
    collect(*args)
    os.kill(os.getpid(), signal.SIGKILL)
world_model.collect_frames = collect_then_kill
sys.argv = ["srpo-fit-encoder", *sys.argv[1:]]
main()
"""


def test_world_model_fit_killed_leaves_no_system_temp_and_the_next_fit_cleans(reference, tmp_path):
    system_temp, out = tmp_path / "tmp", tmp_path / "wm"
    system_temp.mkdir()
    killed = run_python(
        KILLED_FIT, f"--dataset.root={reference}", f"--output_dir={out}",
        env={**ENV, "TMPDIR": str(system_temp)},
    )  # fmt: skip
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-2000:]
    assert not list(system_temp.iterdir())  # nothing in the system temp folder
    assert (out / FRAMES_WORKDIR / FRAMES_FILE).is_file()  # under the run's own folder
    cfg = WorldModelConfig(steps=2, batch_pairs=4)
    fit_world_model(cfg, EpisodeReader(DatasetConfig(root=reference)), out, seed=0)
    assert not (out / FRAMES_WORKDIR).exists() and (out / "model.safetensors").is_file()

    weights = out / "model.safetensors"  # then cut short, as by a full disk
    weights.write_bytes(weights.read_bytes()[:50])
    with pytest.raises(CorruptFileError, match="truncated or corrupt") as error:
        WorldModelEncoder.load(WorldModelConfig(path=str(out)))
    assert str(weights) in str(error.value) and f"delete {out}" in str(error.value)


def test_episode_labels_and_videos_are_looked_up_by_episode_index(reference, tmp_path):
    """meta/episodes rows in another order than episode_index (as after an edit or a merge)."""
    ordered, shuffled = tmp_path / "ordered", tmp_path / "shuffled"
    for root in (ordered, shuffled):
        shutil.copytree(reference, root)
        (root / checkpointed_dataset.STATE_PATH).unlink()  # no longer srpo-record's own files
        for path in (root / "meta" / "episodes").rglob("*.parquet"):
            episodes = pd.read_parquet(path)
            episodes["success"] = episodes["episode_index"] == 1
            episodes.to_parquet(path)
    files = sorted((shuffled / "meta" / "episodes").rglob("*.parquet"))
    first, second = (pd.read_parquet(f) for f in files[:2])
    first.to_parquet(files[1])  # row order now: episode 1, episode 0
    second.to_parquet(files[0])
    reader = EpisodeReader(DatasetConfig(root=shuffled))
    assert [int(e) for e in reader.meta.episodes["episode_index"]] == [1, 0]
    expected = EpisodeReader(DatasetConfig(root=ordered))
    for ep in (0, 1):
        got, want = reader.read(ep), expected.read(ep)
        assert got.success == want.success == (ep == 1)
        np.testing.assert_array_equal(got.index, want.index)
        assert torch.equal(torch.from_numpy(got.frames), torch.from_numpy(want.frames))


def test_a_few_extreme_episodes_that_set_a_dimensions_normalisation_are_named():
    from srpo_lerobot.training.checks import outlier_dimensions

    rng = np.random.default_rng(0)
    episodes = np.repeat(np.arange(10), 20)
    values = np.stack(
        [
            rng.uniform(0, 1, 200),  # ordinary motion
            np.linspace(0, -0.3, 200),  # an object's height, until episode 3 drops it off the table
            np.repeat(rng.uniform(-0.2, 0.2, 10), 20),  # a layout: constant within each episode
            np.zeros(200),  # padding
        ],
        axis=1,
    )
    values[episodes == 3, 1] = -np.geomspace(1, 1000, 20)  # falling without end
    found = outlier_dimensions(values, episodes)
    assert [(hit["dim"], hit["episodes"]) for hit in found] == [(1, [3])]
    values[episodes == 3, 1] = -0.3  # the same episode, caught by a floor
    assert outlier_dimensions(values, episodes) == []
