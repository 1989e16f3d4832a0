"""XArm7Env honours the observation/action contract, seeds, and rejects bad input clearly."""

import gymnasium as gym
import numpy as np
import pytest

import sim_xarm7  # noqa: F401  (registers the gym ids)
from sim_xarm7.env import XArm7Env
from sim_xarm7.tasks import ENV_STATE_DIM, TASKS

CORE_TASKS = ("put_apple", "put_pear", "select_card")


@pytest.mark.parametrize("name", CORE_TASKS)
def test_registered_with_time_limit(name):
    env = gym.make(TASKS[name].gym_id(), render_mode=None)
    assert env.spec.max_episode_steps == round(TASKS[name].episode_seconds * 10)
    assert isinstance(env.unwrapped, XArm7Env) and env.unwrapped.task.name == name
    env.close()


@pytest.mark.parametrize("name", CORE_TASKS)
def test_observation_matches_contract_with_both_cameras(name):
    env = XArm7Env(name, image_size=96)
    obs, info = env.reset(seed=0)
    obs, _, _, _, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    for camera in ("front", "wrist"):
        image = obs["pixels"][camera]
        assert image.shape == (96, 96, 3) and image.dtype == np.uint8
        assert image.std() > 10  # a real scene, not a blank frame
    assert not np.array_equal(obs["pixels"]["front"], obs["pixels"]["wrist"])
    assert obs["agent_pos"].shape == (8,) and obs["agent_pos"].dtype == np.float32
    assert obs["environment_state"].shape == (ENV_STATE_DIM,)
    assert set(info) >= {"is_success", "progress", "stage"} and 0.0 <= info["progress"] <= 1.0
    assert info["stage"] in ("start", *TASKS[name].stages)
    assert env.task_description and env.unwrapped.task_description == env.task_description
    env.close()


def test_same_seed_same_layout_and_trajectory():
    def rollout(seed):
        env = XArm7Env("put_apple", render_mode=None)
        obs, _ = env.reset(seed=seed)
        states = [obs["environment_state"]]
        action = np.append(env.home_qpos + 0.1, 1.0).astype(np.float32)
        for _ in range(5):
            obs, *_ = env.step(action)
            states.append(obs["environment_state"])
            states.append(obs["agent_pos"])
        return np.concatenate(states)

    np.testing.assert_array_equal(rollout(3), rollout(3))
    assert not np.allclose(rollout(3)[:ENV_STATE_DIM], rollout(4)[:ENV_STATE_DIM])


def test_select_card_instruction_names_a_card_and_varies():
    env = XArm7Env("select_card", render_mode=None)
    descriptions = set()
    for seed in range(12):
        env.reset(seed=seed)
        descriptions.add(env.task_description)
    assert len(descriptions) >= 3
    assert all(d.startswith("pick up the ") for d in descriptions)


def test_gripper_state_in_agent_pos():
    env = XArm7Env("put_apple", render_mode=None)
    obs, _ = env.reset(seed=0)
    assert obs["agent_pos"][7] == pytest.approx(0.0, abs=0.02)  # home: open
    obs, *_ = env.step(np.append(env.home_qpos, 1.0).astype(np.float32))
    obs, *_ = env.step(np.append(env.home_qpos, 1.0).astype(np.float32))
    assert obs["agent_pos"][7] == pytest.approx(1.0, abs=0.02)
    np.testing.assert_allclose(obs["agent_pos"][:7], env.home_qpos, atol=0.01)


def test_gripper_is_open_or_closed_at_the_half_way_command():
    # A policy's small spurious gripper outputs must not creep the gripper shut.
    env = XArm7Env("put_apple", render_mode=None)
    env.reset(seed=0)
    for _ in range(3):
        obs, *_ = env.step(np.append(env.home_qpos, 0.45).astype(np.float32))
    assert obs["agent_pos"][7] == pytest.approx(0.0, abs=0.02)
    for _ in range(3):
        obs, *_ = env.step(np.append(env.home_qpos, 0.55).astype(np.float32))
    assert obs["agent_pos"][7] == pytest.approx(1.0, abs=0.02)


def test_no_pixels_without_render_mode():
    env = XArm7Env("put_pear", render_mode=None)
    obs, _ = env.reset(seed=0)
    assert "pixels" not in obs and env.render() is None


def test_bad_input_is_rejected_with_a_clear_error():
    with pytest.raises(ValueError, match="unknown task"):
        XArm7Env("put_banana")
    with pytest.raises(ValueError, match="swap"):
        XArm7Env("select_card", swap_targets=True)
    with pytest.raises(ValueError, match="whole number"):
        XArm7Env("put_apple", fps=7)
    env = XArm7Env("put_apple", render_mode=None)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="8 finite numbers"):
        env.step(np.zeros(7))
    with pytest.raises(ValueError, match="8 finite numbers"):
        env.step(np.full(8, np.nan))


@pytest.mark.parametrize("name", CORE_TASKS)
def test_environment_state_is_tcp_and_keypoints_relative_to_it(name):
    env = XArm7Env(name, render_mode=None)
    obs, info = env.reset(seed=5)
    np.testing.assert_allclose(info["object_state"][:7], env.task.target.pose, atol=1e-6)
    state = obs["environment_state"]
    tcp = env.task.tcp_position()
    np.testing.assert_allclose(state[:3], tcp, atol=1e-6)
    keypoints = env.task.keypoints()
    np.testing.assert_allclose(
        state[3 : 3 + keypoints.size], (keypoints - tcp).reshape(-1), atol=1e-5
    )
    assert np.all(state[3 + keypoints.size :] == 0.0)  # zero padding up to ENV_STATE_DIM


@pytest.mark.parametrize("name", CORE_TASKS)
def test_an_object_off_the_table_ends_the_episode_as_a_failure(name):
    env = XArm7Env(name, render_mode=None)
    env.reset(seed=3)
    hold = np.append(env.home_qpos, 0.0).astype(np.float32)
    _, _, terminated, _, info = env.step(hold)
    assert not terminated and not info["off_table"]  # at rest on the table
    env.task.target.place(np.array([1.2, 0.0, -0.2]))  # beyond the table's edge, below its top
    _, reward, terminated, _, info = env.step(hold)
    assert terminated and info["off_table"] and not info["is_success"] and reward == 0.0
