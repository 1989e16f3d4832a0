"""The expert registry: each expert module registers a factory under the task names it scripts, so
`make_expert` finds a task's expert by `env.unwrapped.task.name` and no task imports its expert."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

import gymnasium as gym
import numpy as np

from sim_xarm7.modes import MODES

if TYPE_CHECKING:
    from sim_xarm7.env import XArm7Env


class Expert(Protocol):
    """A scripted policy; it may read privileged sim state through the env it was made for."""

    def act(self, obs: dict) -> np.ndarray:
        """8-D action (7 joint targets + gripper command) for the current step."""
        ...


ExpertFactory = Callable[["XArm7Env", str, np.random.Generator], Expert]
EXPERTS: dict[str, ExpertFactory] = {}  # task name -> factory(env, mode, rng)


def register_expert(*task_names: str) -> Callable[[ExpertFactory], ExpertFactory]:
    """Decorator: `factory(env, mode, rng)` scripts the tasks `task_names` (registry keys)."""

    def register(factory: ExpertFactory) -> ExpertFactory:
        for name in task_names:
            if name in EXPERTS:
                raise ValueError(f"task {name!r} has two experts ({EXPERTS[name]} and {factory})")
            EXPERTS[name] = factory
        return factory

    return register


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
    if task.name not in EXPERTS:
        raise ValueError(
            f"no expert is registered for task {task.name!r}; add a module under "
            f"sim_xarm7/experts/ that decorates its factory with @register_expert({task.name!r})"
        )
    return EXPERTS[task.name](base, mode, rng)
