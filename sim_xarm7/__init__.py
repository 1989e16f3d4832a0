"""A MuJoCo xArm7 that stands in for the real arm: model, tasks, scripted experts, envs.

Importing the package registers one gymnasium id per task in `sim_xarm7.tasks.TASKS`
(`sim_xarm7/<TaskName>-v0`, wrapped in a TimeLimit of the task's episode length at 10 fps).
"""

import gymnasium as gym

from sim_xarm7.tasks import ENV_STATE_DIM, TASKS

DEFAULT_FPS = 10
__all__ = ["DEFAULT_FPS", "ENV_STATE_DIM", "TASKS"]

for _task in TASKS.values():
    if _task.gym_id() not in gym.registry:
        gym.register(
            id=_task.gym_id(),
            entry_point="sim_xarm7.env:XArm7Env",
            max_episode_steps=_task.max_episode_steps(DEFAULT_FPS),
            kwargs={"task": _task.name, "fps": DEFAULT_FPS},
        )
