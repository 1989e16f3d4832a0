"""Simulation-only worker processes: each owns some envs ("slots") and runs action chunks on them.

The policy stays in the main process and decides for all rollouts in one batched forward pass;
workers only step MuJoCo and render. Each worker is a fresh interpreter running this module
(`python -m srpo_lerobot.eval.sim_pool FD ...`), talking over a socket pair: it imports only the sim
(seconds, where a spawned copy of the CLI would import LeRobot), and shares no EGL or thread
state with the main process (a fork after rendering can hang).
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import traceback
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

import gymnasium as gym
import numpy as np

from sim_xarm7.tasks import TASKS


@dataclass
class ChunkResult:
    """What happened while a slot executed (up to) one action chunk."""

    observation: dict[str, Any]
    frames: list[np.ndarray]  # the video camera after each executed action
    executed: int
    done: bool
    success: bool
    progress: float


class SimSlots:
    """Envs by slot id; a slot is one rollout, its env is reused by later rollouts of that task."""

    def __init__(self, image_size: int, max_episode_steps: int | None, video_camera: str):
        self.image_size = image_size
        self.max_episode_steps = max_episode_steps
        self.video_camera = video_camera
        self._envs: dict[tuple[int, str], gym.Env] = {}
        self._current: dict[int, gym.Env] = {}

    def reset(self, slot: int, task: str, seed: int) -> tuple[dict[str, Any], str]:
        key = (slot, task)
        if key not in self._envs:
            kwargs: dict[str, Any] = {"image_size": self.image_size}
            if self.max_episode_steps is not None:
                kwargs["max_episode_steps"] = self.max_episode_steps
            self._envs[key] = gym.make(TASKS[task].gym_id(), **kwargs)
        env = self._current[slot] = self._envs[key]
        observation, _ = env.reset(seed=seed)
        return observation, env.unwrapped.task_description

    def step(self, slot: int, actions: np.ndarray) -> ChunkResult:
        env = self._current[slot]
        frames, done, info = [], False, {}
        for action in actions:
            observation, _, terminated, truncated, info = env.step(action)
            frames.append(observation["pixels"][self.video_camera])
            if terminated or truncated:
                done = True
                break
        return ChunkResult(
            observation=observation,
            frames=frames,
            executed=len(frames),
            done=done,
            success=bool(info["is_success"]),
            progress=float(info["progress"]),
        )

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()


def _serve(connection, image_size: int, max_episode_steps: int | None, video_camera: str) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the main process decides how to stop
    slots = SimSlots(image_size, max_episode_steps, video_camera)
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
    i % num_workers. Calls fan out to all workers at once and return results in slot order."""

    def __init__(
        self,
        num_workers: int,
        image_size: int,
        max_episode_steps: int | None = None,
        video_camera: str = "front",
    ):
        self.num_workers = num_workers
        self._local = (
            SimSlots(image_size, max_episode_steps, video_camera) if num_workers == 0 else None
        )
        self._connections: list[Connection] = []
        self._processes: list[subprocess.Popen] = []
        for _ in range(num_workers):
            ours, theirs = socket.socketpair()
            argv = [
                str(theirs.fileno()),
                str(image_size),
                str(max_episode_steps or 0),
                video_camera,
            ]
            self._processes.append(
                subprocess.Popen(
                    [sys.executable, "-m", "srpo_lerobot.eval.sim_pool", *argv],
                    pass_fds=(theirs.fileno(),),
                )
            )
            theirs.close()
            self._connections.append(Connection(ours.detach()))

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

    def reset(self, items: list[tuple[int, str, int]]) -> list[tuple[dict, str]]:
        """(slot, task, env seed) -> (first observation, task description), per item."""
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
    # Import the module under its own name so results unpickle as sim_workers.ChunkResult.
    from srpo_lerobot.eval.sim_pool import _serve as serve

    fd, size, steps, camera = sys.argv[1:5]
    serve(Connection(int(fd)), int(size), int(steps) or None, camera)
