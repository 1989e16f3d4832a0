"""The `sim_xarm7` LeRobot env type: what lerobot-eval builds, observes and counts as success."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from lerobot.envs import env_to_policy_features, make_env, make_env_config, preprocess_observation

from sim_xarm7.experts import make_expert
from sim_xarm7.lerobot_env import SimXArm7EnvConfig
from sim_xarm7.tasks import TASKS

IMAGE_SIZE = 32


def test_env_type_is_registered_and_resolves_tasks():
    cfg = make_env_config("sim_xarm7", task="all", image_size=IMAGE_SIZE)
    assert isinstance(cfg, SimXArm7EnvConfig)
    assert cfg.tasks == tuple(sorted(TASKS))
    assert make_env_config("sim_xarm7", task="put_pear, select_card").tasks == (
        "put_pear",
        "select_card",
    )
    with pytest.raises(ValueError, match="valid tasks: " + ", ".join(sorted(TASKS))):
        make_env_config("sim_xarm7", task="put_banana")


def test_vector_env_observations_match_policy_features_and_report_success():
    cfg = SimXArm7EnvConfig(task="put_apple", image_size=IMAGE_SIZE)
    vec = make_env(cfg, n_envs=1)["put_apple"][0]
    try:
        obs, _ = vec.reset(seed=[3])
        batch = preprocess_observation(obs)
        expected = env_to_policy_features(cfg)
        assert {k: tuple(v.shape[1:]) for k, v in batch.items()} == {
            k: f.shape for k, f in expected.items() if k != "action"
        }
        assert vec.call("task_description")[0] == vec.envs[0].unwrapped.task_description
        expert = make_expert(vec.envs[0], "clean", np.random.default_rng(0))
        for _ in range(vec.call("_max_episode_steps")[0]):
            single = {
                "agent_pos": obs["agent_pos"][0],
                "environment_state": obs["environment_state"][0],
            }
            single["pixels"] = {cam: img[0] for cam, img in obs["pixels"].items()}
            obs, _, terminated, truncated, info = vec.step(expert.act(single)[None])
            if terminated[0] or truncated[0]:
                break
        # lerobot-eval reads the outcome from here (gymnasium >= 1.0, same-step autoreset).
        assert terminated[0] and bool(info["final_info"]["is_success"][0])
    finally:
        vec.close()


def test_lerobot_eval_cli_runs_a_policy_on_the_sim(tmp_path: Path):
    lerobot_eval = Path(sys.executable).with_name("lerobot-eval")
    command = [
        str(lerobot_eval),
        "--env.discover_packages_path=sim_xarm7",
        "--env.type=sim_xarm7",
        "--env.task=put_apple",
        f"--env.image_size={IMAGE_SIZE}",
        "--env.episode_length=2",
        "--policy.type=act",
        "--policy.pretrained_backbone_weights=null",
        "--policy.device=cpu",
        "--eval.n_episodes=1",
        "--eval.batch_size=1",
        f"--output_dir={tmp_path / 'eval'}",
    ]
    result = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    info = json.loads((tmp_path / "eval/eval_info.json").read_text())
    assert info["per_group"]["put_apple"]["n_episodes"] == 1
