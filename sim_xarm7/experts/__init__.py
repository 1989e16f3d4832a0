"""Scripted experts: `make_expert(env, mode, rng)` dispatches to the task's own expert.

Modes (docs/CONTRACTS.md): `clean`; successes with imperfections `pause`, `regrasp`; failures
`grasp_miss`, `drop`, `wrong_object`, `stall`, `timeout`. The reusable machinery lives in
`sim_xarm7.experts.waypoints` (IK-driven Cartesian waypoint follower) and
`sim_xarm7.experts.pick_place` (pick-and-place plans for every mode).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import gymnasium as gym
import numpy as np

if TYPE_CHECKING:
    from sim_xarm7.env import XArm7Env

SUCCESS_MODES: tuple[str, ...] = ("clean", "pause", "regrasp")
FAILURE_MODES: tuple[str, ...] = ("grasp_miss", "drop", "wrong_object", "stall", "timeout")
MODES = SUCCESS_MODES + FAILURE_MODES


class Expert(Protocol):
    """A scripted policy; it may read privileged sim state through the env it was made for."""

    def act(self, obs: dict) -> np.ndarray:
        """8-D action (7 joint targets + gripper command) for the current step."""
        ...


def make_expert(env: gym.Env, mode: str, rng: np.random.Generator) -> Expert:
    """The scripted expert of `env`'s task in `mode`; call after `env.reset()`."""
    base: XArm7Env = env.unwrapped
    task = base.task
    if mode not in MODES:
        raise ValueError(f"unknown expert mode {mode!r}; choose one of {MODES}")
    if mode not in task.supported_modes:
        raise ValueError(
            f"task {task.name!r} does not script mode {mode!r}; it supports {task.supported_modes}"
        )
    return task.make_expert(base, mode, rng)
