"""Simulation-only worker processes: each owns some envs ("slots") and runs action chunks on them.

The policy stays in the main process and decides for all rollouts in one batched forward pass;
workers only step MuJoCo and render. Each worker is a fresh interpreter running this module
(`python -m srpo_lerobot.eval.sim_pool FD PARENT_PID SETTINGS`), talking over a socket pair: it
imports only the sim (seconds, where a spawned copy of the CLI would import LeRobot), shares no EGL
or thread state with the main process (a fork after rendering can hang), and dies with its parent
(sim_xarm7.processes, shared with srpo-record's workers), so a `kill -9` of the command leaves no worker behind.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import traceback
from dataclasses import asdict, dataclass
from multiprocessing.connection import Connection
from typing import Any

import gymnasium as gym
import numpy as np

from sim_xarm7.tasks import TASKS


@dataclass(frozen=True)
class SimSettings:
    """How every env of the pool is built (the task and seed come with each reset)."""

    image_size: int
    max_episode_steps: int | None = None  # None keeps the task's own limit
    fps: int | None = None  # None keeps the env's default
    swap_targets: bool = False
    video_cameras: tuple[str, ...] = ("front",)  # side by side in each video frame

    def env_kwargs(self, render: bool) -> dict[str, Any]:
        kwargs: dict[str, Any] = {"image_size": self.image_size}
        if self.max_episode_steps is not None:
            kwargs["max_episode_steps"] = self.max_episode_steps
        if self.fps is not None:
            kwargs["fps"] = self.fps
        if self.swap_targets:
            kwargs["swap_targets"] = True
        if not render:
            kwargs["render_mode"] = None
        return kwargs


def video_frame(observation: dict[str, Any], cameras: tuple[str, ...]) -> np.ndarray:
    """The cameras of one observation side by side (one camera: its image)."""
    return np.concatenate([observation["pixels"][camera] for camera in cameras], axis=1)


@dataclass
class ResetResult:
    observation: dict[str, Any]
    task_description: str
    progress: float  # ground-truth progress of the first observation


@dataclass
class ChunkResult:
    """What happened while a slot executed (up to) one action chunk."""

    observation: dict[str, Any]
    frames: list[np.ndarray]  # the video cameras after each executed action (if asked at reset)
    executed: int
    done: bool
    success: bool
    progress: float
    progresses: list[float]  # after each executed action
    rewards: list[float]  # the env's reward for each executed action
    stage: str


class SimSlots:
    """Envs by slot id; a slot is one rollout, its env is reused by later rollouts of that task."""

    def __init__(self, settings: SimSettings):
        self.settings = settings
        self._envs: dict[tuple[int, str, bool], gym.Env] = {}
        self._current: dict[int, tuple[gym.Env, bool]] = {}

    def reset(self, slot: int, task: str, seed: int, render: bool, video: bool) -> ResetResult:
        """Start a rollout in `slot`; `render` turns the cameras on, `video` keeps their frames."""
        key = (slot, task, render or video)
        if key not in self._envs:
            kwargs = self.settings.env_kwargs(render=key[2])
            self._envs[key] = gym.make(TASKS[task].gym_id(), **kwargs)
        env = self._envs[key]
        self._current[slot] = (env, video)
        observation, info = env.reset(seed=seed)
        return ResetResult(observation, env.unwrapped.task_description, float(info["progress"]))

    def step(self, slot: int, actions: np.ndarray) -> ChunkResult:
        env, video = self._current[slot]
        frames, progresses, rewards, done, info = [], [], [], False, {}
        for action in actions:
            observation, reward, terminated, truncated, info = env.step(action)
            if video:
                frames.append(video_frame(observation, self.settings.video_cameras))
            progresses.append(float(info["progress"]))
            rewards.append(float(reward))
            if terminated or truncated:
                done = True
                break
        return ChunkResult(
            observation=observation,
            frames=frames,
            executed=len(progresses),
            done=done,
            success=bool(info["is_success"]),
            progress=progresses[-1],
            progresses=progresses,
            rewards=rewards,
            stage=str(info["stage"]),
        )

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()


def _serve(connection: Connection, settings: SimSettings) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the main process decides how to stop
    slots = SimSlots(settings)
    try:
        while True:
            try:
                command, payload = connection.recv()
            except EOFError:  # the main process is gone
                break
            if command == "close":
                break
            try:
                if command == "reset":
                    result = [slots.reset(*args) for args in payload]
                else:
                    result = [slots.step(slot, actions) for slot, actions in payload]
                connection.send(("ok", result))
            except Exception:
                connection.send(("error", traceback.format_exc()))
    finally:
        slots.close()
        connection.close()


class SimPool:
    """`num_workers` simulation processes (0 = simulate in this process); slot i lives on worker
    i % num_workers. Calls fan out to all workers at once and return results in slot order.

    Create it from the main thread: its workers die with the thread that started them."""

    def __init__(
        self,
        num_workers: int,
        image_size: int,
        max_episode_steps: int | None = None,
        video_cameras: str | tuple[str, ...] = "front",
        fps: int | None = None,
        swap_targets: bool = False,
    ):
        if isinstance(video_cameras, str):
            video_cameras = (video_cameras,)
        settings = SimSettings(image_size, max_episode_steps, fps, swap_targets, video_cameras)
        self.settings = settings
        self.num_workers = num_workers
        self._local = SimSlots(settings) if num_workers == 0 else None
        self._connections: list[Connection] = []
        self._processes: list[subprocess.Popen] = []
        for _ in range(num_workers):
            ours, theirs = socket.socketpair()
            argv = [str(theirs.fileno()), str(os.getpid()), json.dumps(asdict(settings))]
            self._processes.append(
                subprocess.Popen(
                    [sys.executable, "-m", "srpo_lerobot.eval.sim_pool", *argv],
                    pass_fds=(theirs.fileno(),),
                )
            )
            theirs.close()
            self._connections.append(Connection(ours.detach()))

    @property
    def pids(self) -> list[int]:
        return [process.pid for process in self._processes]

    def _fan_out(self, command: str, items: list[tuple]) -> list:
        if self._local is not None:
            if command == "reset":
                return [self._local.reset(*item) for item in items]
            return [self._local.step(*item) for item in items]
        per_worker: list[list[int]] = [[] for _ in self._connections]
        for position, item in enumerate(items):
            per_worker[item[0] % self.num_workers].append(position)
        for worker, positions in enumerate(per_worker):
            if positions:
                self._connections[worker].send((command, [items[p] for p in positions]))
        results: list = [None] * len(items)
        for worker, positions in enumerate(per_worker):
            if not positions:
                continue
            try:
                status, payload = self._connections[worker].recv()
            except EOFError as err:
                raise RuntimeError(
                    f"simulation worker {worker} exited (exit code "
                    f"{self._processes[worker].poll()}); see its traceback above"
                ) from err
            if status != "ok":
                raise RuntimeError(f"simulation worker {worker} failed:\n{payload}")
            for position, result in zip(positions, payload, strict=True):
                results[position] = result
        return results

    def reset(self, items: list[tuple[int, str, int, bool, bool]]) -> list[ResetResult]:
        """(slot, task, env seed, render, video) -> the first observation, per item."""
        return self._fan_out("reset", items)

    def step(self, items: list[tuple[int, np.ndarray]]) -> list[ChunkResult]:
        """(slot, actions (n, 8)) -> the chunk's result, per item."""
        return self._fan_out("step", items)

    def close(self) -> None:
        if self._local is not None:
            self._local.close()
        for connection in self._connections:
            try:
                connection.send(("close", None))
            except OSError:
                pass  # the worker is already gone
            connection.close()
        for process in self._processes:
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        self._connections, self._processes = [], []


if __name__ == "__main__":
    # Import the module under its own name so results unpickle as sim_pool.ChunkResult.
    from sim_xarm7.processes import exit_with_parent
    from srpo_lerobot.eval.sim_pool import SimSettings as Settings
    from srpo_lerobot.eval.sim_pool import _serve as serve

    fd, parent_pid, settings = sys.argv[1:4]
    exit_with_parent(int(parent_pid))
    values = json.loads(settings)
    serve(
        Connection(int(fd)), Settings(**{**values, "video_cameras": tuple(values["video_cameras"])})
    )
