"""The reusable expert machinery (waypoint following, mode validation, the registry) and the
operator-style modes: near misses never succeed; slow, jitter and detour succeed differently."""

import numpy as np
import pytest

from sim_xarm7.env import XArm7Env
from sim_xarm7.experts import EXPERTS, FAILURE_MODES, MODES, SUCCESS_MODES, make_expert
from sim_xarm7.experts.waypoints import Segment, WaypointFollower
from sim_xarm7.tasks import TASKS


def test_waypoint_follower_reaches_each_goal_and_gripper_command():
    env = XArm7Env("put_apple", render_mode=None)
    obs, _ = env.reset(seed=0)
    goals = [np.array([0.45, 0.15, 0.15]), np.array([0.35, -0.2, 0.08])]
    follower = WaypointFollower(
        env,
        [
            Segment(goals[0], gripper=1.0, yaw=0.5, hold_steps=5, name="a"),
            Segment(goals[1], gripper=0.0, yaw=-0.5, hold_steps=5, name="b"),
        ],
    )
    reached, name = {}, None
    while not follower.done:
        obs, *_ = env.step(follower.act(obs))
        name = follower.segment_name or name  # "" right after a segment's last step
        reached[name] = (env.task.tcp_position(), env.gripper_closure())
    for (tcp, gripper), goal, closed in zip(reached.values(), goals, (1.0, 0.0), strict=True):
        assert np.linalg.norm(tcp - goal) < 0.005
        assert gripper == pytest.approx(closed, abs=0.05)


def test_make_expert_rejects_unknown_modes():
    env = XArm7Env("select_card", render_mode=None)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="unknown expert mode"):
        make_expert(env, "sloppy", np.random.default_rng(0))


CORE_TASKS = ("put_apple", "put_pear", "select_card")


def rollout(name: str, mode: str, seed: int) -> dict:
    """One camera-less scripted episode: actions, TCP path, stages, outcome, the env at the end."""
    env = XArm7Env(name, render_mode=None)
    obs, info = env.reset(seed=seed)
    expert = make_expert(env, mode, np.random.default_rng(seed))
    actions, tcp, stages = [], [env.task.tcp_position()], []
    limit = env.task.max_episode_steps(env.fps)
    while len(actions) < limit:
        action = expert.act(obs)
        obs, _, terminated, _, info = env.step(action)
        actions.append(action)
        tcp.append(env.task.tcp_position())
        stages.append(env.task.stage())
        if terminated:
            break
    return {
        "actions": np.array(actions),
        "tcp": np.array(tcp),
        "stages": stages,
        "success": info["is_success"],
        "env": env,
    }


@pytest.mark.parametrize("name", CORE_TASKS)
def test_near_miss_does_all_but_the_last_step_and_never_succeeds(name):
    lifted = TASKS[name].stages.index("lifted") + 1
    for seed in (1, 2):  # seed 0 runs in test_sim_tasks' failure-mode test
        r = rollout(name, "near_miss", seed)
        assert not r["success"] and len(r["actions"]) == TASKS[name].max_episode_steps(10)
        assert max(r["stages"]) >= lifted  # grasped and lifted the right object
        task = r["env"].task
        assert not task.is_grasped(task.target.body_id)  # and let go of it
        if name != "select_card":  # beside the plate, not on it
            distance = np.linalg.norm(task.target.position[:2] - task.plate.position[:2])
            assert 0.09 < distance < 0.25


@pytest.mark.parametrize("name", CORE_TASKS)
def test_slow_succeeds_and_takes_longer_than_clean_on_the_same_layout(name):
    seed = 3
    clean, slow = rollout(name, "clean", seed), rollout(name, "slow", seed)
    assert clean["success"] and slow["success"]
    assert len(slow["actions"]) > 1.6 * len(clean["actions"])  # half speed, less the final hold


def path_length(tcp: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(tcp, axis=0), axis=1)))


@pytest.mark.parametrize("name", CORE_TASKS)
def test_jitter_and_detour_succeed_and_differ_from_clean(name):
    seed = 4
    grasped = TASKS[name].stages.index("grasped") + 1
    clean, jitter, detour = (rollout(name, mode, seed) for mode in ("clean", "jitter", "detour"))
    assert clean["success"] and jitter["success"] and detour["success"]
    steps = min(len(clean["actions"]), len(jitter["actions"]))
    shake = jitter["actions"][:steps, :7] - clean["actions"][:steps, :7]
    assert 0.002 < shake.std() < 0.02  # rad: a shaky hand, not a different plan
    assert np.corrcoef(shake[1:, 0], shake[:-1, 0])[0, 1] > 0.5  # smoothed, not white noise
    # The detour's path is longer, and once the object is held it bends away from the clean one.
    assert path_length(detour["tcp"]) > path_length(clean["tcp"]) + 0.05
    carried = [r["tcp"][1:][np.array(r["stages"]) >= grasped] for r in (detour, clean)]
    lateral = np.min(np.linalg.norm(carried[0][:, None, :2] - carried[1][None, :, :2], axis=2), 1)
    assert lateral.max() > 0.05


def test_every_task_has_a_registered_expert_for_its_modes():
    for name, task in TASKS.items():
        assert name in EXPERTS
        assert set(task.supported_modes) <= set(MODES)
        assert set(SUCCESS_MODES).isdisjoint(FAILURE_MODES)
