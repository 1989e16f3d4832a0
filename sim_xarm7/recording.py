"""Sim side of srpo-record: the failure mix, per-episode plans drawn from the seed, and running
one scripted episode into arrays that map one-to-one onto the dataset's frame features.

Workers call `EpisodeSimulator.run(plan)`; the main process writes the returned `EpisodeRecord`s
in index order, so the dataset depends only on (seed, episode index), never on worker count.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import signal
from collections import deque
from collections.abc import Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from sim_xarm7.experts import MODES, make_expert
from sim_xarm7.model import CAMERAS, JOINT_NAMES
from sim_xarm7.processes import exit_with_parent
from sim_xarm7.tasks import TASKS

ALL_TASKS = "all"

# The paper's real-robot data: 700 successes / 300 failures per task. Successes include imperfect
# ones (pauses, regrasps); failures are spread evenly over the five kinds seen on the real robot.
PAPER_FAILURE_MIX: dict[str, float] = {
    "clean": 0.50,
    "pause": 0.10,
    "regrasp": 0.10,
    "grasp_miss": 0.06,
    "drop": 0.06,
    "wrong_object": 0.06,
    "stall": 0.06,
    "timeout": 0.06,
}

STATE_NAMES: list[str] = [*JOINT_NAMES, "gripper"]
CAMERA_KEYS = {camera: f"observation.images.{camera}" for camera in CAMERAS}
FRAME_FEATURES: tuple[str, ...] = (
    *CAMERA_KEYS.values(),
    "observation.state",
    "observation.environment_state",
    "action",
    "next.success",
    "sim.progress",
)


def resolve_tasks(task: str) -> tuple[str, ...]:
    """`put_apple` -> ("put_apple",); `put_apple,put_pear` -> both, in that order; `all` -> every
    registered task, in sorted order (so a recipe can pin a task set that new tasks do not change)."""
    names: list[str] = []
    for part in (p.strip() for p in task.split(",")):
        if part == ALL_TASKS:
            names += sorted(TASKS)
        elif part in TASKS:
            names.append(part)
        else:
            raise ValueError(
                f"unknown task {part!r}; valid tasks: {', '.join(sorted(TASKS))}, or 'all' "
                "(several: comma-separated)"
            )
    if len(set(names)) != len(names):
        raise ValueError(f"task list {task!r} names a task twice")
    return tuple(names)


def validate_mix(mix: dict[str, float]) -> dict[str, float]:
    """Check a failure mix (mode -> probability) and return it as plain floats.

    A mix is rejected when it names an unknown mode, has a negative or non-finite weight, or its
    weights do not sum to 1 (a typo like 0.6 for 0.06 should fail loudly, not be renormalised).
    """
    if not mix:
        raise ValueError(f"the failure mix is empty; give weights for some of {', '.join(MODES)}")
    unknown = sorted(set(mix) - set(MODES))
    if unknown:
        raise ValueError(
            f"unknown expert mode(s) {unknown} in the mix; valid modes: {', '.join(MODES)}"
        )
    weights = {mode: float(weight) for mode, weight in mix.items()}
    bad = {mode: w for mode, w in weights.items() if not math.isfinite(w) or w < 0}
    if bad:
        raise ValueError(f"mix weights must be finite and >= 0, got {bad}")
    total = sum(weights.values())
    if abs(total - 1.0) > 1e-6:
        raise ValueError(f"mix weights must sum to 1, they sum to {total:.6g}: {weights}")
    return weights


def task_mode_weights(task: str, mix: dict[str, float]) -> dict[str, float]:
    """The mix restricted to the modes `task` supports, renormalised (e.g. wipe_board has no
    wrong object). Raises when the task supports none of the modes the mix asks for."""
    supported = {m: w for m, w in mix.items() if w > 0 and m in TASKS[task].supported_modes}
    total = sum(supported.values())
    if total <= 0:
        asked = sorted(m for m, w in mix.items() if w > 0)
        raise ValueError(
            f"task {task!r} supports none of the mix's modes {asked}; it supports "
            f"{', '.join(TASKS[task].supported_modes)}"
        )
    return {m: w / total for m, w in supported.items()}


@dataclass(frozen=True)
class EpisodePlan:
    """What episode `index` will be: its task, planned expert mode and seeds."""

    index: int
    task: str
    mode: str
    env_seed: int
    expert_seed: int


def plan_episode(
    index: int, tasks: tuple[str, ...], mix: dict[str, float], seed: int
) -> EpisodePlan:
    """Episode `index`'s plan, from (seed, index) alone: tasks round-robin, mode drawn from the mix."""
    task = tasks[index % len(tasks)]
    weights = task_mode_weights(task, mix)
    rng = np.random.default_rng([seed, index])
    mode = str(rng.choice(list(weights), p=list(weights.values())))
    env_seed, expert_seed = (int(s) for s in rng.integers(0, 2**31 - 1, size=2))
    return EpisodePlan(
        index=index, task=task, mode=mode, env_seed=env_seed, expert_seed=expert_seed
    )


@dataclass
class EpisodeRecord:
    """One simulated episode: per-frame arrays keyed by dataset feature name, plus its labels.

    Frame t holds observation t, the action taken from it, `next.success` (the detector after that
    action) and `sim.progress` (ground-truth progress of the state shown in observation t). The
    observation after the last action has no action, so it is not a frame; `final_images` keeps
    its camera images (e.g. to show how an episode ended).
    """

    plan: EpisodePlan
    task_description: str
    frames: dict[str, np.ndarray]
    success: bool
    final_images: dict[str, np.ndarray]

    @property
    def length(self) -> int:
        return len(self.frames["action"])


def environment_state_names(env_state_dim: int) -> list[str]:
    """Names of the env-state layout (XArm7Env.environment_state_values): the TCP position, then
    each task keypoint minus the TCP, zero-padded to a fixed width so that one policy reads every
    task; a task with fewer keypoints leaves the later `keypoint*` dimensions at 0."""
    names = ["tcp.x", "tcp.y", "tcp.z"]
    keypoints = (env_state_dim - 3) // 3
    names += [f"keypoint{k}.d{axis}" for k in range(keypoints) for axis in "xyz"]
    return names + [f"pad.{i}" for i in range(env_state_dim - len(names))]


def dataset_features(image_size: int, env_state_dim: int) -> dict[str, dict]:
    """LeRobotDataset feature spec for recorded sim episodes (docs/CONTRACTS.md, Dataset)."""
    image = {
        "dtype": "video",
        "shape": (image_size, image_size, 3),
        "names": ["height", "width", "channel"],
    }
    return {
        **{key: dict(image) for key in CAMERA_KEYS.values()},
        "observation.state": {"dtype": "float32", "shape": (8,), "names": STATE_NAMES},
        "observation.environment_state": {
            "dtype": "float32",
            "shape": (env_state_dim,),
            "names": environment_state_names(env_state_dim),
        },
        "action": {"dtype": "float32", "shape": (8,), "names": STATE_NAMES},
        "next.success": {"dtype": "bool", "shape": (1,), "names": None},
        "sim.progress": {"dtype": "float32", "shape": (1,), "names": None},
    }


class EpisodeSimulator:
    """Runs planned episodes with the scripted experts; keeps one env per task (building the scene
    and the renderer is the slow part)."""

    def __init__(self, image_size: int, fps: int):
        self.image_size = image_size
        self.fps = fps
        self._envs: dict[str, gym.Env] = {}

    def env(self, task: str) -> gym.Env:
        if task not in self._envs:
            self._envs[task] = gym.make(
                TASKS[task].gym_id(), image_size=self.image_size, fps=self.fps
            )
        return self._envs[task]

    def run(self, plan: EpisodePlan) -> EpisodeRecord:
        try:
            return self._run(plan)
        except Exception as error:
            raise RuntimeError(
                f"episode {plan.index} failed to simulate ({plan}); rerun it alone with "
                f"EpisodeSimulator(image_size={self.image_size}, fps={self.fps}).run(plan): {error!r}"
            ) from error

    def _run(self, plan: EpisodePlan) -> EpisodeRecord:
        env = self.env(plan.task)
        obs, info = env.reset(seed=plan.env_seed)
        expert = make_expert(env, plan.mode, np.random.default_rng(plan.expert_seed))
        columns: dict[str, list] = {key: [] for key in FRAME_FEATURES}
        progress = info["progress"]
        while True:
            action = np.asarray(expert.act(obs), dtype=np.float32)
            next_obs, _, terminated, truncated, info = env.step(action)
            for camera, key in CAMERA_KEYS.items():
                columns[key].append(obs["pixels"][camera])
            columns["observation.state"].append(obs["agent_pos"])
            columns["observation.environment_state"].append(obs["environment_state"])
            columns["action"].append(action)
            columns["next.success"].append([bool(info["is_success"])])
            columns["sim.progress"].append([progress])
            progress, obs = info["progress"], next_obs
            if terminated or truncated:
                break
        frames = {key: np.asarray(values) for key, values in columns.items()}
        frames["next.success"] = frames["next.success"].astype(bool)
        frames["sim.progress"] = frames["sim.progress"].astype(np.float32)
        return EpisodeRecord(
            plan=plan,
            task_description=env.unwrapped.task_description,
            frames=frames,
            success=bool(info["is_success"]),
            final_images=dict(obs["pixels"]),
        )

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()


_worker_simulator: EpisodeSimulator | None = None


def _init_worker(image_size: int, fps: int, parent_pid: int) -> None:
    exit_with_parent(parent_pid)
    # Ctrl-C goes to the whole process group; the main process alone decides how to stop.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    global _worker_simulator
    _worker_simulator = EpisodeSimulator(image_size, fps)


def _run_in_worker(plan: EpisodePlan) -> EpisodeRecord:
    return _worker_simulator.run(plan)


def simulate_episodes(
    plans: Iterable[EpisodePlan], image_size: int, fps: int, num_workers: int
) -> Iterator[EpisodeRecord]:
    """Simulate `plans` on `num_workers` processes (0 = in this process), yielding records in plan
    order. At most two episodes per worker are in flight, which bounds memory."""
    if num_workers == 0:
        simulator = EpisodeSimulator(image_size, fps)
        try:
            yield from (simulator.run(plan) for plan in plans)
        finally:
            simulator.close()
        return
    # spawn, not fork: each worker opens its own EGL context, and the parent may run encoder threads.
    pool = ProcessPoolExecutor(
        num_workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_init_worker,
        initargs=(image_size, fps, os.getpid()),
    )
    in_flight: deque[Future[EpisodeRecord]] = deque()
    plans = iter(plans)
    try:
        for plan in plans:
            in_flight.append(pool.submit(_run_in_worker, plan))
            if len(in_flight) >= 2 * num_workers:
                yield in_flight.popleft().result()
        while in_flight:
            yield in_flight.popleft().result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
