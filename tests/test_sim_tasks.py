"""Scripted experts: clean ones succeed, imperfect successes still succeed, failures fail.

Episodes run without cameras (render_mode=None): same physics and detectors, no rendering cost.
"""

import gymnasium as gym
import numpy as np
import pytest

import sim_xarm7  # noqa: F401  (registers the gym ids)
from sim_xarm7.experts import FAILURE_MODES, make_expert
from sim_xarm7.tasks import TASKS

CORE_TASKS = ("put_apple", "put_pear", "select_card")


def run_episode(name: str, mode: str, seed: int, **env_kwargs) -> dict:
    env = gym.make(TASKS[name].gym_id(), render_mode=None, **env_kwargs)
    obs, info = env.reset(seed=seed)
    expert = make_expert(env, mode, np.random.default_rng(seed))
    task = env.unwrapped.task
    record = {"progress": [], "stage": [], "start": task.object_state().copy()}
    terminated = truncated = False
    while not (terminated or truncated):
        obs, _, terminated, truncated, info = env.step(expert.act(obs))
        record["progress"].append(info["progress"])
        record["stage"].append(task.stage())
    record.update(success=info["is_success"], terminated=terminated, truncated=truncated, env=env)
    return record


@pytest.mark.parametrize("name", CORE_TASKS)
def test_clean_expert_succeeds(name):
    results = [run_episode(name, "clean", seed) for seed in range(20)]
    assert sum(r["success"] for r in results) >= 19
    for r in results:
        if r["success"]:
            assert r["terminated"] and r["progress"][-1] == 1.0


@pytest.mark.parametrize("name", CORE_TASKS)
@pytest.mark.parametrize("mode", ["pause", "regrasp"])
def test_imperfect_successes_still_succeed(name, mode):
    for seed in (1,):
        clean_length = len(run_episode(name, "clean", seed)["progress"])
        r = run_episode(name, mode, seed)
        assert r["success"]
        assert len(r["progress"]) > clean_length  # the pause / second grasp costs time
        if mode == "regrasp":  # letting go of the first grasp shows as a dip in progress
            progress = np.array(r["progress"])
            assert np.max(np.maximum.accumulate(progress) - progress) > 0.2


@pytest.mark.parametrize("name", CORE_TASKS)
@pytest.mark.parametrize("mode", FAILURE_MODES)
def test_failure_modes_end_unsuccessful(name, mode):
    grasped = TASKS[name].stages.index("grasped") + 1
    for seed in (0,):  # one full-length episode each keeps the suite in budget; bench/ runs more
        r = run_episode(name, mode, seed)
        assert not r["success"] and r["truncated"] and not r["terminated"]
        assert max(r["progress"]) < 1.0
        if mode in ("grasp_miss", "stall", "wrong_object"):
            assert max(r["stage"]) < grasped  # the target is never held
        if mode == "drop":
            assert max(r["stage"]) > grasped and r["stage"][-1] < grasped  # held, lifted, lost
        if mode == "timeout":
            assert max(r["stage"]) >= grasped  # working on it, just too slowly


def test_wrong_object_ends_with_a_distractor_in_the_plate():
    for seed in (1,):
        r = run_episode("put_apple", "wrong_object", seed)
        task = r["env"].unwrapped.task
        plate = task.plate.position[:2]
        distances = [np.linalg.norm(task.fruits[n].position[:2] - plate) for n in task.fruit_names]
        assert distances[0] > 0.09 and min(distances[1:]) < 0.09


@pytest.mark.parametrize("name", ["put_apple", "put_pear"])
def test_swap_targets_moves_the_target_and_expert_follows(name):
    for seed in range(2):
        r = run_episode(name, "clean", seed, swap_targets=True)
        task = r["env"].unwrapped.task
        assert r["success"]
        start_target_xy = r["start"][:2]
        partner_start = [r["start"][7 * i : 7 * i + 2] for i in range(1, len(task.fruit_names))]
        # The apple/pear went into the plate from a distractor's starting spot.
        assert np.linalg.norm(start_target_xy - task.target.position[:2]) > 0.05
        assert any(
            np.linalg.norm(task.fruits[n].position[:2] - start_target_xy) < 0.02
            for n in task.fruit_names[1:]
        )
        assert partner_start  # layout had distractors to swap with
