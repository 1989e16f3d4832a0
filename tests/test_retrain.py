"""srpo-retrain end to end in the sim loop: a tiny state-only ACT trained by srpo-train on a random
policy's rollouts, then two rounds of new batches (an expert recording from srpo-record, then the
retrained policy's own rollouts recorded by srpo-eval); each round merges, re-scores, resumes
training and evaluates.
"""

import hashlib
import json
import sys
from pathlib import Path

import pandas as pd
import pytest
from safetensors.torch import load_file
from test_eval import STATE_INPUTS, save_tiny_act

from srpo_lerobot.datasets.episodes import DatasetConfig
from srpo_lerobot.datasets.progress_file import PROGRESS_FILENAME
from srpo_lerobot.datasets.recording import RecordConfig, RecordDatasetConfig, record
from srpo_lerobot.eval.evaluate import PolicyPathConfig, SRPOEvalConfig, evaluate
from srpo_lerobot.eval.statistics import wilson_interval
from srpo_lerobot.rewards.srpo.encoders.random_cnn import RandomCNNConfig
from srpo_lerobot.rewards.srpo.scoring import (
    SUMMARY_FILE,
    ScoreConfig,
    score_dataset,
    write_outputs,
)
from srpo_lerobot.scripts import retrain as retrain_script
from srpo_lerobot.scripts import train as train_script

TASK = "put_apple"
EPISODE_LENGTH = 10
STEPS = 3
TINY_ACT = [
    "--policy.type=act",
    "--policy.device=cpu",
    "--policy.push_to_hub=false",
    "--policy.pretrained_backbone_weights=null",
    "--policy.chunk_size=4",
    "--policy.n_action_steps=4",
    "--policy.dim_model=32",
    "--policy.dim_feedforward=64",
    "--policy.n_heads=2",
    "--policy.n_encoder_layers=1",
    "--policy.n_decoder_layers=1",
    "--policy.use_vae=false",
    "--input_features=[observation.state,observation.environment_state]",
    "--batch_size=4",
    "--log_freq=0",
]
RETRAIN = [
    f"--steps={STEPS}",
    "--seed=0",
    "--score.encoder.type=random_cnn",
    f"--eval.task={TASK}",
    "--eval.num_episodes=2",
    "--eval.num_workers=0",
    "--eval.num_videos=0",
    f"--eval.episode_length={EPISODE_LENGTH}",
]


def tree_digest(root: Path) -> str:
    """Hash of every file under `root` (names and bytes), to show inputs are left untouched."""
    digest = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        digest.update(path.relative_to(root).as_posix().encode() + path.read_bytes())
    return digest.hexdigest()


def rollouts(checkpoint: Path, root: Path, seed: int) -> Path:
    """srpo-eval --record_root: the policy's rollouts as a dataset."""
    evaluate(
        SRPOEvalConfig(
            policy=PolicyPathConfig(path=checkpoint),
            task=TASK,
            num_episodes=2,
            seed=seed,
            output_dir=root.with_name(f"{root.name}_eval"),
            num_workers=0,
            num_videos=0,
            episode_length=EPISODE_LENGTH,
            record_root=root,
        )
    )
    return root


def run_cli(monkeypatch, module, *args: str) -> None:
    monkeypatch.setattr(sys, "argv", [module.__name__, *args])
    module.main()


def frames_of(root: Path) -> int:
    return json.loads((root / "meta" / "info.json").read_text())["total_frames"]


@pytest.fixture(scope="module")
def first_run(tmp_path_factory) -> tuple[Path, Path, Path]:
    """(work dir, training set, srpo-train checkpoint): a run on a random policy's rollouts."""
    work = tmp_path_factory.mktemp("retrain")
    random_policy = save_tiny_act(work / "random" / "pretrained_model", STATE_INPUTS)
    base = rollouts(random_policy, work / "base", seed=0)
    score_cfg = ScoreConfig(dataset=DatasetConfig(root=base), encoder=RandomCNNConfig())
    write_outputs(score_dataset(score_cfg), base)
    with pytest.MonkeyPatch.context() as monkeypatch:
        run_cli(
            monkeypatch,
            train_script,
            f"--dataset.root={base}",
            "--dataset.episodes=[0]",  # a subset: later rounds keep it and add the new episodes
            "--weighting=awr_state",  # reads the progress: the rounds re-score (no success yet)
            *TINY_ACT,
            f"--steps={STEPS}",
            f"--output_dir={work / 'train'}",
            "--seed=0",
        )
    return work, base, work / "train" / "checkpoints" / "last" / "pretrained_model"


def test_rounds_merge_rescore_resume_and_keep_a_history(first_run, tmp_path, monkeypatch):
    _, base, start = first_run
    expert = tmp_path / "expert"
    record(
        RecordConfig(
            task=TASK,
            num_episodes=1,
            mix={"clean": 1.0},
            dataset=RecordDatasetConfig(root=expert),
            num_workers=0,
        )
    )
    inputs = {root: tree_digest(root) for root in (base, expert, start.parent)}
    out = tmp_path / "retrain"
    args = [f"--output_dir={out}", *RETRAIN]
    run_cli(
        monkeypatch,
        retrain_script,
        *args,
        f"--dataset.root={base}",
        f"--policy.path={start}",
        f"--new_episodes=[{expert}]",
    )
    rounds = json.loads((out / "retrain_history.json").read_text())["rounds"]
    assert [r["round"] for r in rounds] == [0, 1]
    assert rounds[0]["dataset"]["episodes"] == 2 and rounds[0]["episodes_added"] == 0
    assert rounds[0]["train_step"] == STEPS and rounds[0]["checkpoint"] == str(start.resolve())
    merged = Path(rounds[1]["dataset"]["root"])
    assert rounds[1]["dataset"] == {
        "root": str(merged),
        "episodes": 3,
        "frames": frames_of(base) + frames_of(expert),
        "successes": 1,
    }
    assert rounds[1]["episodes_added"] == 1 and rounds[1]["sources"] == [str(expert)]
    assert rounds[1]["successes_added"] == 1 and rounds[1]["init"] == "finetune"
    # --init=finetune (the default): a new run from the start's weights, its own schedule
    assert rounds[1]["train_step"] == STEPS
    new_checkpoint = Path(rounds[1]["checkpoint"])
    train_config = json.loads((new_checkpoint / "train_config.json").read_text())
    assert train_config["policy"]["pretrained_path"] == str(start.resolve())
    assert train_config["resume"] is False and train_config["steps"] == STEPS
    assert set(rounds[1]["seconds"]) == {"merge", "score", "train", "eval"}
    assert train_config["dataset"]["root"] == str(merged)
    assert train_config["progress_path"] == str(merged / PROGRESS_FILENAME)
    assert train_config["dataset"]["episodes"] == [0, 2]
    for row in rounds:
        evaluation = json.loads(Path(row["eval"]["eval_info"]).read_text())["aggregated"]
        assert row["eval"]["successes"] == evaluation["successes"]
        assert row["eval"]["success_rate"] == evaluation["successes"] / 2
        assert row["eval"]["success_rate_ci95"] == list(wilson_interval(evaluation["successes"], 2))

    # Re-scored on the merged set: every frame, with references from the expert's success
    # (the starting set had none, so its failures were unshaped).
    progress = pd.read_parquet(merged / PROGRESS_FILENAME)
    assert len(progress) == rounds[1]["dataset"]["frames"]
    summary = json.loads((merged / SUMMARY_FILE).read_text())
    assert json.loads((base / SUMMARY_FILE).read_text())["unshaped_tasks"]
    assert summary["unshaped_tasks"] == [] and summary["counts"]["successes"] == 1
    failures = progress[progress["episode_index"] < 2]
    assert failures["progress"].max() > 0  # now measured against the success reference

    before, after = (
        load_file(start / "model.safetensors"),
        load_file(new_checkpoint / "model.safetensors"),
    )
    assert any(not (before[k] == after[k]).all() for k in before)

    # The next batch: the retrained policy's own rollouts; the history remembers where it is.
    own = rollouts(new_checkpoint, tmp_path / "own", seed=100)
    inputs[own] = tree_digest(own)
    run_cli(monkeypatch, retrain_script, *args, f"--new_episodes=[{own}]")
    rounds = json.loads((out / "retrain_history.json").read_text())["rounds"]
    assert [r["round"] for r in rounds] == [0, 1, 2]
    assert rounds[2]["dataset"]["episodes"] == 5 and rounds[2]["episodes_added"] == 2
    assert rounds[2]["train_step"] == STEPS
    train_config = json.loads((Path(rounds[2]["checkpoint"]) / "train_config.json").read_text())
    assert train_config["dataset"]["episodes"] == [0, 2, 3, 4]
    assert train_config["policy"]["pretrained_path"] == str(new_checkpoint)  # the last round's
    assert {root: tree_digest(root) for root in inputs} == inputs  # no input modified

    with pytest.raises(SystemExit, match="already appended in round 2"):
        run_cli(monkeypatch, retrain_script, *args, f"--new_episodes=[{own}]")


def test_bad_input_names_the_fix(first_run, tmp_path, monkeypatch):
    work, base, start = first_run
    out = tmp_path / "retrain"

    def error(*args: str) -> str:
        with pytest.raises(SystemExit) as exit_info:
            run_cli(monkeypatch, retrain_script, f"--output_dir={out}", *RETRAIN, *args)
        return str(exit_info.value.code)

    assert "--new_episodes is empty" in error(f"--dataset.root={base}", f"--policy.path={start}")
    assert "not a LeRobotDataset" in error(f"--new_episodes=[{tmp_path}]")
    message = error(f"--new_episodes=[{base}]", "--eval.task=put_banana")
    assert "unknown task 'put_banana'" in message and "put_apple" in message
    message = error(f"--new_episodes=[{base}]")
    assert "needs --dataset.root" in message and "--policy.path" in message
    random_policy = work / "random" / "pretrained_model"
    message = error(
        f"--dataset.root={base}", f"--policy.path={random_policy}", f"--new_episodes=[{base}]"
    )
    assert "cannot be resumed" in message and "checkpoints/last/pretrained_model" in message
    assert not (out / "retrain_history.json").exists()


def test_a_failed_round_is_finished_by_the_rerun(first_run, tmp_path, monkeypatch):
    """Training fails (bad flag): the error says to rerun; the rerun keeps the merged, scored
    set and redoes only the training and the eval. --init=resume continues the start's run."""
    _, base, start = first_run
    out = tmp_path / "retrain"
    batch = rollouts(start, tmp_path / "own", seed=50)
    args = [f"--output_dir={out}", *RETRAIN, "--init=resume", f"--new_episodes=[{batch}]"]
    with pytest.raises(SystemExit) as exit_info:
        run_cli(
            monkeypatch,
            retrain_script,
            *args,
            f"--dataset.root={base}",
            f"--policy.path={start}",
            "--train_args=[--batch_size=0]",
        )
    message = str(exit_info.value.code)
    assert "srpo-train" in message and "batch_size" in message and "rerun" in message
    merged = out / "round_001" / "dataset"
    scored = (merged / PROGRESS_FILENAME).stat().st_mtime_ns
    assert len(json.loads((out / "retrain_history.json").read_text())["rounds"]) == 1

    run_cli(monkeypatch, retrain_script, *args)
    rounds = json.loads((out / "retrain_history.json").read_text())["rounds"]
    assert [r["round"] for r in rounds] == [0, 1] and rounds[1]["train_step"] == 2 * STEPS
    assert (merged / PROGRESS_FILENAME).stat().st_mtime_ns == scored


def test_a_resumed_schedule_that_starts_low_is_named_with_what_to_do_instead():
    """LeRobot refits a resumed run's schedule to the new --steps: past the cosine's decay every
    step is at the floor; before it the rate restarts part-way down (the case a check of the
    decay steps alone misses). A fresh run (--init=finetune) is the fix."""
    from srpo_lerobot.pipelines.retrain import decayed_schedule, resumed_learning_rate

    cosine = {"scheduler": {"type": "cosine_decay_with_warmup", "num_warmup_steps": 200,
                            "num_decay_steps": 8000, "decay_lr": 3e-6, "peak_lr": 3e-4},
              "optimizer": {"lr": 3e-4}}  # fmt: skip
    assert resumed_learning_rate(cosine, 8000, 9000) == pytest.approx((0.01, 0.01))
    message = decayed_schedule(cosine, 8000, 9000)
    assert "from 1.0% to 1.0% of its learning rate 0.0003" in message
    assert "--init=finetune" in message
    # 2,000 steps resumed for 1,000 more: refitted to 3,000 steps, it restarts at 25.8 %
    low, _ = resumed_learning_rate(cosine, 2000, 3000)
    assert low == pytest.approx(0.25 * 0.99 + 0.01)
    assert "from 25.8%" in decayed_schedule(cosine, 2000, 3000)
    assert decayed_schedule(cosine, 4000, 12000) is None  # half-way down a longer run: it learns
    assert decayed_schedule({"scheduler": None}, 8000, 9000) is None  # constant (ACT's preset)


def test_scratch_round_retrains_with_the_start_settings_from_new_weights(tmp_path):
    from srpo_lerobot.pipelines.retrain import ROUND_INITS, scratch_run_args

    start, later = tmp_path / "start", tmp_path / "round_1"
    for folder, loaded in ((start, None), (later, str(start))):
        folder.mkdir()
        config = {"policy": {"type": "act", "pretrained_path": loaded}, "steps": 8}
        (folder / "train_config.json").write_text(json.dumps(config))
    rounds = [{"checkpoint": str(start)}, {"checkpoint": str(later)}]
    assert ROUND_INITS["scratch"].weights is None and not ROUND_INITS["scratch"].resume
    args = scratch_run_args(rounds, 5)
    assert args == [f"--config_path={start / 'train_config.json'}", "--resume=false", "--steps=5"]
    assert not any(a.startswith("--policy.path") for a in args)  # nothing loaded: new weights
    with pytest.raises(ValueError, match="was itself trained from"):
        scratch_run_args(rounds[::-1], 5)  # a start that loaded weights would load them again
