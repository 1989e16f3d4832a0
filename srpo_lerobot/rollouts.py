"""Policy rollouts in the sim for online SRPO, in parallel worker processes.

Each rollout keeps its own video (front camera, every step), so every rollout gets its own
embedding: the reference code merged a group's videos into one and collapsed SRPO to GRPO.
A rollout also keeps what the policy update needs: the observation, sampled tokens and their
log-probs at each decision, and how many of the chunk's actions were executed. Workers load the
policy from the round's checkpoint folder, so weights travel by file, not by pickling. Results
depend only on each plan's seeds, never on the number of workers.
"""

from __future__ import annotations

import multiprocessing
import signal
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from lerobot.configs import PreTrainedConfig
from lerobot.envs.utils import preprocess_observation
from lerobot.policies import make_pre_post_processors
from lerobot.policies.factory import get_policy_class

import srpo_lerobot.policies.srpo_tokens  # noqa: F401  registers --policy.type=srpo_tokens
from sim_xarm7.model import CAMERAS
from sim_xarm7.tasks import TASKS
from srpo_lerobot.policies.srpo_tokens.modeling_srpo_tokens import tokens_to_action

OBS_KEYS = ("agent_pos", "environment_state")


@dataclass(frozen=True)
class RolloutPlan:
    """One rollout: which group it belongs to and the seeds that fix its outcome."""

    round: int
    group: int
    sample: int
    task: str
    env_seed: int  # the group's initial state
    sample_seed: int  # this rollout's token sampling
    policy_dir: str
    temperature: float


@dataclass
class Rollout:
    plan: RolloutPlan
    task_description: str
    success: bool
    length: int
    # Ground-truth sim progress at the end (for analysis only; never used as a reward).
    final_progress: float
    video: np.ndarray  # (length + 1, H, W, 3) uint8: the video camera, initial frame first
    # Per decision (K of them): the env observation, tokens, their log-probs, actions executed.
    pixels: dict[str, np.ndarray]  # camera -> (K, H, W, 3) uint8
    observations: dict[str, np.ndarray]  # agent_pos (K, 8), environment_state (K, E)
    tokens: np.ndarray  # (K, chunk, action_dim) int64
    log_probs: np.ndarray  # (K, chunk, action_dim) float32
    executed: np.ndarray  # (K,) int64


def load_policy(policy_dir: str | Path, device: str = "cpu"):
    """A saved policy and its pre/post processors, in eval mode."""
    config = PreTrainedConfig.from_pretrained(policy_dir)
    config.device = device
    policy = get_policy_class(config.type).from_pretrained(policy_dir, config=config)
    policy.eval()
    preprocessor, postprocessor = make_pre_post_processors(
        config,
        pretrained_path=str(policy_dir),
        preprocessor_overrides={"device_processor": {"device": device}},
    )
    return policy, preprocessor, postprocessor


def observation_batch(
    pixels: dict[str, np.ndarray], observations: dict[str, np.ndarray], tasks: list[str]
) -> dict:
    """Raw env observations stacked over a batch -> LeRobot's observation batch (+ task)."""
    batch = preprocess_observation({"pixels": pixels, **observations})
    batch["task"] = tasks
    return batch


class RolloutWorker:
    """One env per task and the current policy; simulates rollouts one after another."""

    def __init__(self, image_size: int, max_episode_steps: int | None, video_camera: str):
        self.image_size = image_size
        self.max_episode_steps = max_episode_steps
        self.video_camera = video_camera
        self._envs: dict[str, gym.Env] = {}
        self._policy_dir: str | None = None
        self._loaded = None

    def env(self, task: str) -> gym.Env:
        if task not in self._envs:
            kwargs = {"image_size": self.image_size}
            if self.max_episode_steps is not None:
                kwargs["max_episode_steps"] = self.max_episode_steps
            self._envs[task] = gym.make(TASKS[task].gym_id(), **kwargs)
        return self._envs[task]

    def policy(self, policy_dir: str):
        if policy_dir != self._policy_dir:
            self._loaded = load_policy(policy_dir)
            self._policy_dir = policy_dir
        return self._loaded

    @torch.no_grad()
    def run(self, plan: RolloutPlan) -> Rollout:
        policy, preprocessor, postprocessor = self.policy(plan.policy_dir)
        config = policy.config
        env = self.env(plan.task)
        obs, info = env.reset(seed=plan.env_seed)
        description = env.unwrapped.task_description
        generator = torch.Generator().manual_seed(plan.sample_seed)
        video = [obs["pixels"][self.video_camera]]
        pixels: dict[str, list] = {camera: [] for camera in CAMERAS}
        observations: dict[str, list] = {key: [] for key in OBS_KEYS}
        tokens, log_probs, executed = [], [], []
        done = False
        while not done:
            for camera in CAMERAS:
                pixels[camera].append(obs["pixels"][camera])
            for key in OBS_KEYS:
                observations[key].append(obs[key])
            batch = preprocessor(
                observation_batch(
                    {c: obs["pixels"][c][None] for c in CAMERAS},
                    {k: obs[k][None] for k in OBS_KEYS},
                    [description],
                )
            )
            chunk_tokens, chunk_log_probs = policy.sample_tokens(batch, plan.temperature, generator)
            actions = postprocessor(tokens_to_action(chunk_tokens, config.n_bins))[0].numpy()
            tokens.append(chunk_tokens[0].numpy())
            log_probs.append(chunk_log_probs[0].numpy())
            steps = 0
            for action in actions[: config.n_action_steps]:
                obs, _, terminated, truncated, info = env.step(action)
                video.append(obs["pixels"][self.video_camera])
                steps += 1
                if terminated or truncated:
                    done = True
                    break
            executed.append(steps)
        return Rollout(
            plan=plan,
            task_description=description,
            success=bool(info["is_success"]),
            length=len(video) - 1,
            final_progress=float(info["progress"]),
            video=np.stack(video),
            pixels={c: np.stack(v) for c, v in pixels.items()},
            observations={k: np.stack(v).astype(np.float32) for k, v in observations.items()},
            tokens=np.stack(tokens).astype(np.int64),
            log_probs=np.stack(log_probs).astype(np.float32),
            executed=np.asarray(executed, dtype=np.int64),
        )

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()


_worker: RolloutWorker | None = None


def _init_worker(image_size: int, max_episode_steps: int | None, video_camera: str) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the main process decides how to stop
    torch.set_num_threads(1)
    global _worker
    _worker = RolloutWorker(image_size, max_episode_steps, video_camera)


def _run_in_worker(plan: RolloutPlan) -> Rollout:
    return _worker.run(plan)


class RolloutPool:
    """`num_workers` spawned simulation processes (0 = run in this process), kept across rounds."""

    def __init__(
        self,
        num_workers: int,
        image_size: int,
        max_episode_steps: int | None = None,
        video_camera: str = "front",
    ):
        if video_camera not in CAMERAS:
            raise ValueError(f"video camera {video_camera!r} is not one of {CAMERAS}")
        self.num_workers = num_workers
        args = (image_size, max_episode_steps, video_camera)
        if num_workers == 0:
            self._local = RolloutWorker(*args)
            self._pool = None
        else:
            # spawn, not fork: each worker opens its own EGL context.
            self._pool = ProcessPoolExecutor(
                num_workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_init_worker,
                initargs=args,
            )

    def run(self, plans: list[RolloutPlan]) -> list[Rollout]:
        """Rollouts in plan order."""
        if self._pool is None:
            threads = torch.get_num_threads()
            torch.set_num_threads(1)  # same numerics as the single-threaded workers
            try:
                return [self._local.run(plan) for plan in plans]
            finally:
                torch.set_num_threads(threads)
        return list(self._pool.map(_run_in_worker, plans))

    def close(self) -> None:
        if self._pool is None:
            self._local.close()
        else:
            self._pool.shutdown(wait=True, cancel_futures=True)
