"""LeRobot env registration, so `lerobot-eval --env.type=sim_xarm7` runs any LeRobot policy on
the sim tasks.

LeRobot resolves `--env.type` while parsing the CLI, so this module must be imported first: the
plugin distribution `lerobot_env_sim_xarm7` (plugins/, installed by `make venv`) imports it, as
LeRobot's scripts import every installed `lerobot_env_*` distribution. Without that install,
`lerobot-eval --env.discover_packages_path=sim_xarm7 --env.type=sim_xarm7 --env.task=put_apple ...`
imports the `sim_xarm7` package with all its modules (lerobot's `load_plugin`). `--env.task` takes one task, a comma-separated list or `all` (one eval suite per task).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import gymnasium as gym
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

from sim_xarm7.model import CAMERAS
from sim_xarm7.recording import resolve_tasks
from sim_xarm7.tasks import ENV_STATE_DIM, TASKS

ENV_TYPE = "sim_xarm7"


def make_task_env(task: str, **kwargs) -> gym.Env:
    """gym.make by task name; module-level so async (forkserver) vector-env workers can unpickle it,
    importing this module and with it the sim's gymnasium registrations."""
    return gym.make(TASKS[task].gym_id(), **kwargs)


@EnvConfig.register_subclass(ENV_TYPE)
@dataclass
class SimXArm7EnvConfig(EnvConfig):
    """The simulated xArm7 tasks, with observations and actions as in the recorded datasets."""

    # A task name, comma-separated task names, or `all`.
    task: str = "put_apple"
    fps: int = 10
    # Square camera image size in pixels; match the dataset the policy was trained on.
    image_size: int = 96
    # Episode step limit; None keeps each task's own limit.
    episode_length: int | None = None
    # Swap target and distractor positions mid-episode (tasks that support it).
    swap_targets: bool = False
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            "environment_state": OBS_ENV_STATE,
            **{f"pixels/{camera}": f"{OBS_IMAGES}.{camera}" for camera in CAMERAS},
        }
    )

    def __post_init__(self):
        self.tasks = resolve_tasks(self.task)
        image = PolicyFeature(type=FeatureType.VISUAL, shape=(self.image_size, self.image_size, 3))
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(8,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(8,)),
            "environment_state": PolicyFeature(type=FeatureType.ENV, shape=(ENV_STATE_DIM,)),
            **{f"pixels/{camera}": image for camera in CAMERAS},
        }

    @property
    def package_name(self) -> str:
        return "sim_xarm7"

    @property
    def gym_id(self) -> str:
        return TASKS[self.tasks[0]].gym_id()

    @property
    def gym_kwargs(self) -> dict:
        kwargs = {"image_size": self.image_size, "fps": self.fps, "swap_targets": self.swap_targets}
        if self.episode_length is not None:
            kwargs["max_episode_steps"] = self.episode_length
        return kwargs

    def create_envs(
        self, n_envs: int, use_async_envs: bool = False
    ) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        """One vector env per task, keyed by task name (lerobot-eval reports each as a group)."""
        use_async = use_async_envs and n_envs > 1
        env_cls = gym.vector.AsyncVectorEnv if use_async else gym.vector.SyncVectorEnv
        extra = {"context": "forkserver"} if use_async else {}
        kwargs = {"disable_env_checker": self.disable_env_checker, **self.gym_kwargs}
        return {
            task: {
                0: env_cls(
                    [partial(make_task_env, task, **kwargs) for _ in range(n_envs)],
                    autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
                    **extra,
                )
            }
            for task in self.tasks
        }
