"""The contact / deformable tasks `wipe_board` and `fold_towel`: layouts, detectors, experts.

Episodes run without cameras (render_mode=None): same physics and detectors, no rendering cost.
One env per task is reused across episodes (compiling the cloth scene is the slow part).
"""

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import sim_xarm7  # noqa: F401  (registers the gym ids)
from sim_xarm7.experts import FAILURE_MODES, make_expert
from sim_xarm7.tasks import ENV_STATE_DIM, TASKS

TASK_NAMES = ("wipe_board", "fold_towel")


@pytest.fixture(scope="module")
def envs():
    made = {name: gym.make(TASKS[name].gym_id(), render_mode=None) for name in TASK_NAMES}
    yield made
    for env in made.values():
        env.close()


def run_episode(env: gym.Env, mode: str, seed: int) -> dict:
    obs, info = env.reset(seed=seed)
    expert = make_expert(env, mode, np.random.default_rng(seed))
    task = env.unwrapped.task
    record = {"progress": [info["progress"]], "stage": [task.stage()], "success_steps": 0}
    terminated = truncated = False
    while not (terminated or truncated):
        obs, _, terminated, truncated, info = env.step(expert.act(obs))
        record["progress"].append(info["progress"])
        record["stage"].append(task.stage())
        record["success_steps"] += info["is_success"]
    record.update(success=info["is_success"], terminated=terminated, truncated=truncated, obs=obs)
    return record


def test_gym_ids_registered_with_the_task_time_limit():
    for name, gym_id in (
        ("wipe_board", "sim_xarm7/WipeBoard-v0"),
        ("fold_towel", "sim_xarm7/FoldTowel-v0"),
    ):
        spec = gym.spec(gym_id)
        assert spec.kwargs["task"] == name
        assert spec.max_episode_steps == round(TASKS[name].episode_seconds * 10)


@pytest.mark.parametrize("name", TASK_NAMES)
def test_observation_with_both_cameras_matches_the_contract(name):
    env = gym.make(TASKS[name].gym_id(), render_mode="rgb_array", image_size=64)
    obs, _ = env.reset(seed=0)
    obs, _, _, _, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    for camera in ("front", "wrist"):
        assert obs["pixels"][camera].shape == (64, 64, 3) and obs["pixels"][camera].std() > 10
    assert 0.0 <= info["progress"] <= 1.0 and info["stage"] in ("start", *TASKS[name].stages)
    env.close()


@pytest.mark.parametrize("name", TASK_NAMES)
def test_same_seed_same_expert_trajectory_in_a_new_env(envs, name):
    def rollout(env: gym.Env) -> np.ndarray:
        obs, _ = env.reset(seed=7)
        expert = make_expert(env, "clean", np.random.default_rng(7))
        states = []
        for _ in range(30):
            obs, *_ = env.step(expert.act(obs))
            states += [obs["environment_state"], obs["agent_pos"]]
        return np.concatenate(states)

    fresh = gym.make(TASKS[name].gym_id(), render_mode=None)
    np.testing.assert_array_equal(rollout(envs[name]), rollout(fresh))
    fresh.close()


def test_fold_instruction_names_the_corner_that_moves(envs):
    env = envs["fold_towel"]
    sides = set()
    for seed in range(6):
        env.reset(seed=seed)
        task = env.unwrapped.task
        side = "left" if "bring its left corner" in task.description else "right"
        sides.add(side)
        moved_y, target_y = task.initial_vertices[[task.moved_corner, task.target_corner], 1]
        assert (moved_y > target_y) == (side == "left")  # the robot's left is +y
    assert sides == {"left", "right"}


@pytest.mark.parametrize("name", TASK_NAMES)
def test_reset_is_seeded_and_randomises_the_layout(envs, name):
    env = envs[name]
    first, _ = env.reset(seed=3)
    description = env.unwrapped.task_description
    again, _ = env.reset(seed=3)
    other, _ = env.reset(seed=4)
    state = first["environment_state"]
    assert state.shape == (ENV_STATE_DIM,) and state.dtype == np.float32
    assert description
    np.testing.assert_array_equal(state, again["environment_state"])
    assert not np.allclose(state, other["environment_state"])
    used = env.unwrapped.environment_state_values().size
    assert np.all(state[used:] == 0)  # zero-padded to the shared size


@pytest.fixture(scope="module")
def clean_runs(envs):
    """20 seeded clean episodes per task, shared by the tests that need them."""
    return {
        name: [run_episode(envs[name], "clean", seed) for seed in range(20)] for name in TASK_NAMES
    }


@pytest.mark.parametrize("name", TASK_NAMES)
def test_clean_expert_succeeds_in_at_least_95_percent(clean_runs, name):
    results = clean_runs[name]
    assert sum(r["success"] for r in results) >= 19
    for r in results:
        if r["success"]:
            assert r["terminated"] and r["progress"][-1] == 1.0
            assert np.all(np.diff(r["stage"]) >= 0)  # a clean run never goes back a stage
            assert set(r["stage"]) == set(range(len(TASKS[name].stages) + 1))


@pytest.mark.parametrize("name", TASK_NAMES)
@pytest.mark.parametrize("mode", ["pause", "regrasp"])
def test_imperfect_successes_still_succeed_and_take_longer(envs, clean_runs, name, mode):
    seed = 1
    r = run_episode(envs[name], mode, seed)
    assert r["success"]
    assert len(r["progress"]) > len(clean_runs[name][seed]["progress"])
    if mode == "regrasp":  # letting go of the first grasp shows as a dip in progress
        progress = np.array(r["progress"])
        assert np.max(np.maximum.accumulate(progress) - progress) > 0.2


@pytest.mark.parametrize("name", TASK_NAMES)
@pytest.mark.parametrize("mode", FAILURE_MODES)
def test_failure_modes_end_unsuccessful(envs, name, mode):
    grasped = TASKS[name].stages.index("grasped") + 1
    r = run_episode(envs[name], mode, seed=0)  # one full-length episode each: the test budget
    assert not r["success"] and r["truncated"] and not r["terminated"]
    assert r["success_steps"] == 0 and max(r["progress"]) < 1.0
    if mode in ("grasp_miss", "stall"):
        assert max(r["stage"]) < grasped  # nothing is ever held
    if mode == "drop":
        assert max(r["stage"]) >= grasped and r["stage"][-1] < grasped  # held, then lost
    if mode == "timeout":
        assert max(r["stage"]) >= grasped  # working on it, just too slowly


def test_wipe_wrong_area_leaves_the_dirt(envs):
    for seed in (2, 3):
        r = run_episode(envs["wipe_board"], "wrong_object", seed)
        task = envs["wipe_board"].unwrapped.task
        assert task.clean_fraction() == 0.0  # it wiped the mirror-image area at the other end
        assert max(r["stage"]) == task.stages.index("grasped") + 1  # held, never on the dirt


def test_fold_wrong_corner_moves_the_corner_that_should_stay(envs):
    run_episode(envs["fold_towel"], "wrong_object", seed=2)
    task = envs["fold_towel"].unwrapped.task
    v = task.vertices()
    moved, target = task.moved_corner, task.target_corner
    assert np.linalg.norm(v[target, :2] - task.initial_vertices[moved, :2]) < 0.05  # other fold
    assert np.linalg.norm(v[moved] - task.initial_vertices[moved]) < 0.03  # named corner idle


def test_eraser_erases_only_when_pressed_and_only_under_its_pad():
    env = gym.make("sim_xarm7/WipeBoard-v0", render_mode="rgb_array", image_size=128).unwrapped
    env.reset(seed=5)
    task = env.task
    hold = np.append(env.home_qpos, 0.0)
    aside = np.array([0.3, 0.3, task.pad_half_size()[2]])  # on the table, off the board

    def view_with_eraser_aside() -> np.ndarray:
        task.eraser.place(aside, yaw=0.0)
        mujoco.mj_forward(env.model, env.data)
        return env.render()

    dirty_view = view_with_eraser_aside()
    corner_mark = task.board_to_world(
        task.mark_local_xy()[task.dirt][0]
    )  # pad over part of the dirt
    task.eraser.place(
        np.append(corner_mark, task.board_top() + task.pad_half_size()[2]), yaw=task.board_yaw
    )
    for _ in range(5):  # resting on the dirt under its own weight: nothing is erased
        env.step(hold)
    assert task.clean_fraction() == 0.0 and not task.is_pressed()

    under_pad = task.marks_under_pad() & task.dirt
    assert under_pad.any() and not under_pad.all()
    env.data.xfrc_applied[task.eraser.body_id, 2] = -8.0  # push down, like the arm does
    for _ in range(3):
        env.step(hold)
    np.testing.assert_array_equal(task.erased, under_pad)

    env.data.xfrc_applied[task.eraser.body_id] = 0.0
    wiped_view = view_with_eraser_aside()
    alpha = env.model.geom_rgba[task.mark_grid, 3]
    assert np.all(alpha[under_pad] == 0) and np.all(alpha[task.dirt & ~under_pad] > 0)
    brightened = wiped_view.mean(axis=-1) - dirty_view.mean(axis=-1) > 60  # dark ink -> white board
    assert np.count_nonzero(brightened) >= np.count_nonzero(under_pad)  # a pixel or more per mark
    env.close()


def test_a_fast_pressed_stroke_erases_what_it_passed_over():
    env = gym.make("sim_xarm7/WipeBoard-v0", render_mode=None).unwrapped
    env.reset(seed=0)
    task = env.task
    hold = np.append(env.home_qpos, 0.0)
    marks = task.mark_local_xy()
    columns = np.flatnonzero(task.dirt.any(axis=0))
    at_first_end = columns[0] < marks.shape[1] / 2
    outer = 0 if at_first_end else marks.shape[1] - 1  # the board's end beyond the dirt
    inner = columns[-1] + 2 if at_first_end else columns[0] - 2  # two columns clear of the dirt
    row = np.flatnonzero(task.dirt.any(axis=1))[0]
    z = task.board_top() + task.pad_half_size()[2]

    def pressed_at(column: int) -> None:
        """Put the eraser there pushed down, and hold it two control steps (sampled pressed)."""
        xy = task.board_to_world(marks[row, column])
        task.eraser.place(np.append(xy, z), yaw=task.board_yaw)
        env.data.xfrc_applied[task.eraser.body_id, 2] = -8.0
        env.step(hold)
        env.step(hold)

    pressed_at(inner)
    assert not task.erased.any()  # nothing under the pad there
    pressed_at(outer)  # a step later the pad is at the board's end: a fast stroke along the row
    stroke = np.zeros_like(task.dirt)
    stroke[row, min(outer, inner) : max(outer, inner) + 1] = True
    assert np.all(task.erased[stroke & task.dirt])  # incl. the columns the pad never rested on
    assert not task.marks_under_pad()[stroke & task.dirt].all()  # it ends beyond some of them
    env.close()


def test_towel_detector_reads_corner_distances(envs):
    env = envs["fold_towel"]
    env.reset(seed=6)
    task = env.unwrapped.task
    flat = task.initial_vertices
    assert not task.is_folded()

    def folded_over(moving_corner: int) -> np.ndarray:
        """Mirror the half of the towel nearer `moving_corner` across the fold line (flat)."""
        a, b = flat[0, :2], flat[-1, :2]
        normal = np.array([-(b - a)[1], (b - a)[0]]) / np.linalg.norm(b - a)
        side = np.sign((flat[:, :2] - a) @ normal)
        moving_side = np.sign((flat[moving_corner, :2] - a) @ normal)
        mirrored = flat.copy()
        flip = side == moving_side
        mirrored[flip, :2] -= 2 * ((flat[flip, :2] - a) @ normal)[:, None] * normal
        return mirrored

    task.set_vertices(folded_over(task.moved_corner))
    assert task.is_folded()
    task.set_vertices(folded_over(task.target_corner))  # folded, but the wrong way
    assert not task.is_folded()
