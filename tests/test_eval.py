"""srpo-eval on a tiny randomly initialised ACT (state + environment state), saved in the format
srpo-train writes: rollouts are reproducible per episode, independent of workers, agree action by
action with lerobot-eval on the registered env, and bad input fails with a message naming the fix.
"""

import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.datasets import LeRobotDataset
from lerobot.policies import make_pre_post_processors
from lerobot.policies.act.configuration_act import ACTConfig
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE

from sim_xarm7.env import XArm7Env
from sim_xarm7.recording import dataset_features
from sim_xarm7.tasks import ENV_STATE_DIM
from srpo_lerobot.eval.evaluate import PolicyPathConfig, SRPOEvalConfig, evaluate
from srpo_lerobot.eval.statistics import wilson_interval
from srpo_lerobot.scripts import eval as eval_script

TASK = "put_apple"
EPISODE_LENGTH = 12


def save_tiny_act(directory: Path, input_features: dict[str, PolicyFeature]) -> Path:
    """A random ACT whose normalisation centres its actions on the arm's home pose, so rollouts
    move the arm around home (different per episode, as the objects differ)."""
    home = np.append(XArm7Env(TASK, render_mode=None).home_qpos, 0.0).astype(np.float32)
    config = ACTConfig(
        input_features=input_features,
        output_features={ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(8,))},
        device="cpu",
        push_to_hub=False,
        pretrained_backbone_weights=None,
        chunk_size=4,
        n_action_steps=4,
        dim_model=32,
        dim_feedforward=64,
        n_heads=2,
        n_encoder_layers=1,
        n_decoder_layers=1,
        use_vae=False,
    )
    torch.manual_seed(0)
    policy = ACTPolicy(config)
    stats = {
        key: {"mean": np.zeros(ft.shape, np.float32), "std": np.full(ft.shape, 0.3, np.float32)}
        for key, ft in input_features.items()
    }
    stats[ACTION] = {"mean": home, "std": np.full(8, 0.3, np.float32)}
    stats.get(OBS_STATE, {}).update(mean=home)
    preprocessor, postprocessor = make_pre_post_processors(config, dataset_stats=stats)
    policy.save_pretrained(directory)
    preprocessor.save_pretrained(directory)
    postprocessor.save_pretrained(directory)
    return directory


STATE_INPUTS = {
    OBS_STATE: PolicyFeature(type=FeatureType.STATE, shape=(8,)),
    OBS_ENV_STATE: PolicyFeature(type=FeatureType.ENV, shape=(ENV_STATE_DIM,)),
}


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    return save_tiny_act(tmp_path_factory.mktemp("run") / "pretrained_model", STATE_INPUTS)


def eval_config(checkpoint: Path, output_dir: Path, **overrides) -> SRPOEvalConfig:
    return SRPOEvalConfig(
        policy=PolicyPathConfig(path=checkpoint),
        task=TASK,
        output_dir=output_dir,
        **{
            "episode_length": EPISODE_LENGTH,
            "num_episodes": 3,
            "seed": 7,
            "num_workers": 0,
            "num_videos": 0,
            **overrides,
        },
    )


def test_eval_info_rows_aggregates_videos_and_recording(checkpoint, tmp_path):
    record_root = tmp_path / "rollouts"
    info = evaluate(eval_config(checkpoint, tmp_path, num_videos=1, record_root=record_root))
    written = json.loads((tmp_path / "eval_info.json").read_text())
    assert written == json.loads(json.dumps(info))
    rows = written["per_episode"]
    assert [r["episode_index"] for r in rows] == [0, 1, 2]
    assert [r["seed"] for r in rows] == [7, 8, 9]
    assert all(r["length"] == EPISODE_LENGTH and not r["success"] for r in rows)
    assert all(0.0 <= r["final_progress"] <= r["max_progress"] <= 1.0 for r in rows)
    agg = written["aggregated"]
    assert agg["num_episodes"] == 3 and agg["successes"] == 0 and agg["success_rate"] == 0.0
    assert agg["success_rate_ci95"] == list(wilson_interval(0, 3))
    assert agg["mean_length"] == EPISODE_LENGTH
    video = tmp_path / rows[0]["video"]
    assert video.stat().st_size > 0 and rows[1]["video"] is None and rows[2]["video"] is None
    import av

    with av.open(str(video)) as container:
        frames = list(container.decode(video=0))
    assert len(frames) == EPISODE_LENGTH + 1  # the reset observation and one per step
    assert (frames[0].height, frames[0].width) == (96, 2 * 96)  # front | wrist

    # The rollouts as a dataset srpo-score / srpo-train read: one frame per step, labelled.
    recorded = LeRobotDataset("local/rollouts", root=record_root, video_backend="pyav")
    assert recorded.meta.total_episodes == 3 and recorded.meta.total_frames == 3 * EPISODE_LENGTH
    labels = recorded.meta.episodes
    assert list(labels["success"]) == [r["success"] for r in rows]
    assert set(labels["expert_mode"]) == {"policy"} and set(labels["task_name"]) == {TASK}
    assert set(recorded.features) >= set(dataset_features(96, ENV_STATE_DIM))
    first = recorded[0]
    assert first["task"] == rows[0]["task_description"]
    assert first["observation.images.front"].shape == (3, 96, 96)
    progress = np.array([recorded[i]["sim.progress"].item() for i in range(EPISODE_LENGTH)])
    # frame t holds the progress of observation t; the row adds the state after the last step
    assert max(progress.max(), rows[0]["final_progress"]) == pytest.approx(rows[0]["max_progress"])
    with pytest.raises(FileExistsError, match="already exists"):
        evaluate(eval_config(checkpoint, tmp_path / "again", record_root=record_root))


def test_same_seed_same_result_whatever_the_workers(checkpoint, tmp_path):
    """Episode i depends on (seed, i) only: two workers reproduce the in-process rows, and a
    run with another seed rolls out other episodes."""
    rows = {}
    for name, workers, seed in (("serial", 0, 7), ("parallel", 2, 7), ("other", 0, 8)):
        info = evaluate(eval_config(checkpoint, tmp_path / name, num_workers=workers, seed=seed))
        rows[name] = info["per_episode"]
    assert rows["parallel"] == rows["serial"]
    assert rows["other"][0] == {**rows["serial"][1], "episode_index": 0}  # seed 8 + 0 == 7 + 1
    assert rows["other"][0]["final_progress"] != rows["serial"][0]["final_progress"]


class RecordedActions:
    """Wraps ACTPolicy.select_action/reset to keep each rollout's actions, whoever calls them."""

    def __init__(self, monkeypatch):
        self.episodes: list[list[np.ndarray]] = []
        select_action, reset = ACTPolicy.select_action, ACTPolicy.reset

        def recording_select_action(policy, batch):
            action = select_action(policy, batch)
            self.episodes[-1].append(action.numpy().copy())
            return action

        def recording_reset(policy):
            self.episodes.append([])
            reset(policy)

        monkeypatch.setattr(ACTPolicy, "select_action", recording_select_action)
        monkeypatch.setattr(ACTPolicy, "reset", recording_reset)

    def take(self) -> list[np.ndarray]:
        episodes = [np.concatenate(e) for e in self.episodes if e]
        self.episodes = []
        return episodes


def test_agrees_with_lerobot_eval(checkpoint, tmp_path, monkeypatch):
    """The same checkpoint through `lerobot-eval --env.type=sim_xarm7` on the same seeds: compared
    are every episode's success flag and its whole sequence of policy actions (so also its length),
    which must be identical, not close."""
    from lerobot.scripts.lerobot_eval import eval_main

    recorded = RecordedActions(monkeypatch)
    ours = evaluate(eval_config(checkpoint, tmp_path / "srpo", num_videos=3))
    our_actions = recorded.take()

    monkeypatch.setattr(
        sys,
        "argv",
        [
            "lerobot-eval",
            f"--policy.path={checkpoint}",
            "--policy.device=cpu",
            "--env.type=sim_xarm7",
            f"--env.task={TASK}",
            f"--env.episode_length={EPISODE_LENGTH}",
            "--eval.n_episodes=3",
            "--eval.batch_size=1",
            "--seed=7",
            f"--output_dir={tmp_path / 'lerobot'}",
        ],
    )
    eval_main()
    lerobot_actions = recorded.take()
    lerobot_info = json.loads((tmp_path / "lerobot" / "eval_info.json").read_text())

    assert len(our_actions) == len(lerobot_actions) == 3
    for ours_ep, theirs_ep in zip(our_actions, lerobot_actions, strict=True):
        np.testing.assert_array_equal(ours_ep, theirs_ep)
    assert not np.array_equal(our_actions[0][0], our_actions[1][0])  # episodes differ
    (task_metrics,) = [t["metrics"] for t in lerobot_info["per_task"]]
    assert task_metrics["successes"] == [r["success"] for r in ours["per_episode"]]
    assert [len(a) for a in our_actions] == [r["length"] for r in ours["per_episode"]]

    # eval_info.json in lerobot-eval's layout too: same keys, same figures, same video names
    assert set(ours["overall"]) == set(lerobot_info["overall"])
    assert set(ours["per_group"]) == set(lerobot_info["per_group"]) == {TASK}
    assert set(ours["per_group"][TASK]) == set(lerobot_info["per_group"][TASK])
    (our_task,) = ours["per_task"]
    assert set(our_task) == set(lerobot_info["per_task"][0]) == {"task_group", "task_id", "metrics"}
    assert set(our_task["metrics"]) == set(task_metrics)
    for key in ("pc_success", "avg_sum_reward", "avg_max_reward", "n_episodes"):
        assert ours["overall"][key] == lerobot_info["overall"][key], key
    assert our_task["metrics"]["sum_rewards"] == task_metrics["sum_rewards"]

    def video_names(info, root):
        return [str(Path(p).relative_to(root)) for p in info["overall"]["video_paths"]]

    assert video_names(ours, tmp_path / "srpo") == video_names(lerobot_info, tmp_path / "lerobot")
    assert video_names(ours, tmp_path / "srpo")[0] == f"videos/{TASK}_0/eval_episode_0.mp4"
    assert [r["video"] for r in ours["per_episode"]] == video_names(ours, tmp_path / "srpo")
    assert all(Path(p).stat().st_size > 0 for p in ours["overall"]["video_paths"])


def test_camera_policy_gets_its_image_size(tmp_path):
    """A policy reading both cameras at 64 px: the env renders at 64 px for it (and the video)."""
    image = PolicyFeature(type=FeatureType.VISUAL, shape=(3, 64, 64))
    inputs = {**STATE_INPUTS, **{f"observation.images.{cam}": image for cam in ("front", "wrist")}}
    checkpoint = save_tiny_act(tmp_path / "pretrained_model", inputs)
    cfg = eval_config(checkpoint, tmp_path / "eval", num_episodes=1, num_videos=1, episode_length=4)
    (row,) = evaluate(cfg)["per_episode"]
    assert row["length"] == 4
    import av

    with av.open(str(tmp_path / "eval" / row["video"])) as container:
        frame = next(container.decode(video=0))
    assert (frame.height, frame.width) == (64, 128)


def test_lerobot_flag_spellings(checkpoint, tmp_path, monkeypatch):
    """--env.task, --eval.n_episodes and --eval.batch_size mean --task, --num_episodes and
    --batch_size; both `--flag=value` and `--flag value` forms."""
    assert eval_script.rewrite_aliases(["--env.task", "put_pear", "--eval.n_episodes=3"]) == [
        "--task",
        "put_pear",
        "--num_episodes=3",
    ]
    monkeypatch.setattr(
        sys,
        "argv",
        [
            "srpo-eval",
            f"--policy.path={checkpoint}",
            f"--output_dir={tmp_path}",
            "--env.task=put_pear",
            "--eval.n_episodes=2",
            "--eval.batch_size=2",
            "--num_workers=0",
            "--num_videos=0",
            "--episode_length=3",
        ],
    )
    eval_script.main()
    info = json.loads((tmp_path / "eval_info.json").read_text())
    assert info["task"] == "put_pear" and info["config"]["batch_size"] == 2
    assert info["overall"]["n_episodes"] == 2 and len(info["per_episode"]) == 2


def test_wilson_interval_known_values():
    low, high = wilson_interval(0, 10)
    assert low == 0.0 and high == pytest.approx(0.2775, abs=1e-4)
    low, high = wilson_interval(5, 10)
    assert (low, high) == (pytest.approx(0.2366, abs=1e-4), pytest.approx(0.7634, abs=1e-4))


def cli_error(monkeypatch, *args: str) -> str:
    monkeypatch.setattr(sys, "argv", ["srpo-eval", *args])
    with pytest.raises(SystemExit) as exit_info:
        eval_script.main()
    return str(exit_info.value.code)


def test_not_a_checkpoint_names_the_folder_to_pass(checkpoint, tmp_path, monkeypatch):
    run_dir = checkpoint.parent
    message = cli_error(monkeypatch, f"--policy.path={run_dir}", f"--output_dir={tmp_path}")
    assert "no config.json" in message and f"--policy.path={checkpoint}" in message
    message = cli_error(monkeypatch, f"--policy.path={tmp_path}", f"--output_dir={tmp_path}")
    assert "no config.json" in message and "checkpoints/last/pretrained_model" in message
    message = cli_error(monkeypatch, f"--output_dir={tmp_path}")
    assert "--policy.path is required" in message


def test_unknown_task_lists_the_valid_ones(checkpoint, tmp_path, monkeypatch):
    message = cli_error(
        monkeypatch, f"--policy.path={checkpoint}", "--task=put_banana", f"--output_dir={tmp_path}"
    )
    assert "put_banana" in message and "put_apple" in message and "put_pear" in message


def test_policy_inputs_not_in_env_name_both_sides(tmp_path, monkeypatch):
    inputs = {
        OBS_STATE: PolicyFeature(type=FeatureType.STATE, shape=(14,)),
        "observation.images.top": PolicyFeature(type=FeatureType.VISUAL, shape=(3, 96, 96)),
    }
    checkpoint = save_tiny_act(tmp_path / "pretrained_model", inputs)
    message = cli_error(monkeypatch, f"--policy.path={checkpoint}", f"--output_dir={tmp_path}")
    assert "do not match the env" in message
    assert "observation.images.top" in message and "(14,)" in message  # what the policy reads
    assert "observation.images.front" in message and "(8,)" in message  # what the env provides
    assert not (tmp_path / "eval_info.json").exists()


def test_action_noise_explores_reproducibly(checkpoint, tmp_path, monkeypatch):
    """--action_noise: each recorded action is the policy's own plus the episode's AR(1) draw on
    the seven joint targets (the gripper untouched), drawn from the env seed alone (two workers
    roll out the same episodes), and the rollouts leave the noise-free ones."""
    from srpo_lerobot.eval.policy_decider import JointNoise

    home = np.append(XArm7Env(TASK, render_mode=None).home_qpos, 0.0).astype(np.float32)
    recorded = RecordedActions(monkeypatch)
    clean = evaluate(eval_config(checkpoint, tmp_path / "clean", num_episodes=2))
    recorded.take()
    noisy_cfg = eval_config(
        checkpoint,
        tmp_path / "noisy",
        num_episodes=2,
        action_noise=0.05,
        record_root=tmp_path / "ds",
    )
    noisy = evaluate(noisy_cfg)
    chosen = recorded.take()  # normalised, as select_action returns them
    dataset = LeRobotDataset("local/ds", root=tmp_path / "ds", video_backend="pyav")
    for episode, policy_actions in enumerate(chosen):
        frames = dataset.meta.episodes[episode]
        start, stop = frames["dataset_from_index"], frames["dataset_to_index"]
        executed = np.stack([dataset.hf_dataset[i]["action"].numpy() for i in range(start, stop)])
        own = policy_actions * 0.3 + home  # the checkpoint's action statistics (save_tiny_act)
        noise = JointNoise(0.05, 0.8)
        state = noise.start(noisy["per_episode"][episode]["seed"])
        expected = np.stack([noise.add(state, a[None])[0] for a in own])
        np.testing.assert_allclose(executed, expected, atol=1e-5)
        np.testing.assert_allclose(executed[:, 7], own[:, 7], atol=1e-5)  # gripper as chosen
        assert np.abs(executed[:, :7] - own[:, :7]).max() > 0.01
    two_workers = replace(noisy_cfg, output_dir=tmp_path / "two", record_root=None, num_workers=2)
    parallel = evaluate(two_workers)
    assert parallel["per_episode"] == noisy["per_episode"]
    assert [r["final_progress"] for r in noisy["per_episode"]] != [
        r["final_progress"] for r in clean["per_episode"]
    ]


def test_tries_per_layout_repeat_each_layout_with_its_own_noise(checkpoint, tmp_path, monkeypatch):
    """--tries_per_layout=2: episodes 2i and 2i+1 start from env seed `seed + i`; the first try is
    the one-try run's episode, the second explores with its own noise, and the recording keeps
    every try."""
    recorded = RecordedActions(monkeypatch)
    one = evaluate(eval_config(checkpoint, tmp_path / "one", num_episodes=2, action_noise=0.05))
    recorded.take()
    tries_cfg = eval_config(
        checkpoint,
        tmp_path / "tries",
        num_episodes=4,
        action_noise=0.05,
        tries_per_layout=2,
        record_root=tmp_path / "ds",
    )
    tries = evaluate(tries_cfg)["per_episode"]
    assert [(r["seed"], r["attempt"]) for r in tries] == [(7, 0), (7, 1), (8, 0), (8, 1)]
    for first, alone in zip(tries[::2], one["per_episode"], strict=True):
        assert {**first, "episode_index": 0, "video": None} == {
            **alone,
            "episode_index": 0,
            "video": None,
        }
    assert tries[0]["final_progress"] != tries[1]["final_progress"]
    dataset = LeRobotDataset("local/ds", root=tmp_path / "ds", video_backend="pyav")
    assert dataset.meta.total_episodes == 4
    with pytest.raises(ValueError, match="--tries_per_layout"):
        evaluate(eval_config(checkpoint, tmp_path / "bad", tries_per_layout=0))


def test_bad_action_noise_is_refused(checkpoint, tmp_path):
    bad = [("--action_noise", {"action_noise": -0.1}),
           ("--action_noise", {"action_noise": float("nan")}),
           ("--action_noise_smoothing", {"action_noise_smoothing": 1.0})]  # fmt: skip
    for flag, overrides in bad:
        with pytest.raises(ValueError, match=flag):
            evaluate(eval_config(checkpoint, tmp_path, **overrides))
