"""The Task base class every sim_xarm7 task implements, the task registry and shared scene helpers.

A task owns everything task-specific (objects in the scene, layout randomisation, success and
stage progress from sim state, the privileged object state, the expert modes it supports; its
scripted expert lives in `sim_xarm7.experts`, registered under the task's name); `XArm7Env`
owns the arm, the cameras, stepping and the observation format. See docs/CONTRACTS.md.
"""

from __future__ import annotations

import abc
from typing import ClassVar

import mujoco
import numpy as np

ENV_STATE_DIM = 64  # fixed length of observation["environment_state"] for every task
TASKS: dict[str, type[Task]] = {}
PAD_GEOMS = ("left_pad", "right_pad")


def register_task(cls: type[Task]) -> type[Task]:
    """Class decorator: add a Task subclass to TASKS under `cls.name` (and so to gymnasium)."""
    if cls.name in TASKS:
        raise ValueError(
            f"task name {cls.name!r} is registered twice ({TASKS[cls.name]} and {cls})"
        )
    TASKS[cls.name] = cls
    return cls


class Task(abc.ABC):
    """One table-top task for the xArm7 scene.

    Lifecycle: the env builds the scene from `scene_xml()`, calls `bind(model, data)` once, then per
    episode resets the arm to the `home` keyframe and calls `reset(rng)`; every control step it
    calls `before_step(step)` then physics, then reads `evaluate()` (from `stage()` and
    `stage_fraction()`) and `object_state()`.
    """

    name: ClassVar[str]  # registry key, snake_case, e.g. "put_apple"
    stages: ClassVar[tuple[str, ...]]  # ordered stage names; reaching the last one is success
    supported_modes: ClassVar[tuple[str, ...]]  # expert modes (sim_xarm7.modes) its expert plans
    episode_seconds: ClassVar[float] = 20.0  # TimeLimit, in simulated seconds
    supports_swap: ClassVar[bool] = (
        False  # whether swap_targets (mid-episode position swap) applies
    )

    def __init__(self, swap_targets: bool = False):
        self.swap_targets = swap_targets
        self.model: mujoco.MjModel | None = None
        self.data: mujoco.MjData | None = None
        self.description = ""  # language instruction, set by reset()

    @classmethod
    def gym_id(cls) -> str:
        """Registered gymnasium id, e.g. put_apple -> sim_xarm7/PutApple-v0."""
        return "sim_xarm7/" + "".join(part.capitalize() for part in cls.name.split("_")) + "-v0"

    @classmethod
    def max_episode_steps(cls, fps: int) -> int:
        return round(cls.episode_seconds * fps)

    @abc.abstractmethod
    def scene_xml(self) -> str:
        """A `<mujoco>` fragment whose sections (asset, worldbody, default, ...) join the scene."""

    def bind(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Keep the compiled model/data; subclasses look up their body/geom ids here (call super)."""
        self.model, self.data = model, data
        self._pad_geoms = [model.geom(name).id for name in PAD_GEOMS]
        self._tcp_site = model.site("tcp").id

    @abc.abstractmethod
    def reset(self, rng: np.random.Generator) -> None:
        """Randomise the layout in `self.data` (arm already at home) and set `self.description`."""

    def before_step(self, step: int) -> None:  # noqa: B027 (optional hook)
        """Hook run before the physics of control step `step` (0-based); e.g. mid-episode swaps."""

    @abc.abstractmethod
    def stage(self) -> int:
        """Index of the furthest stage currently achieved, 0..len(stages); len(stages) = success."""

    def stage_fraction(self) -> float:
        """Partial progress in [0, 1] from the current stage toward the next (default: none)."""
        return 0.0

    def is_success(self) -> bool:
        return self.stage() == len(self.stages)

    def evaluate(self) -> tuple[bool, float, str]:
        """(is_success, progress, stage name) for the current sim state, from one stage() call.

        progress = (stage + fraction toward the next) / number of stages, in [0, 1].
        """
        stage = self.stage()
        if stage >= len(self.stages):
            return True, 1.0, self.stages[-1]
        fraction = float(np.clip(self.stage_fraction(), 0.0, 1.0))
        return (
            False,
            (stage + fraction) / len(self.stages),
            "start" if stage == 0 else self.stages[stage - 1],
        )

    @abc.abstractmethod
    def object_state(self) -> np.ndarray:
        """Privileged object state (poses, ...), at most ENV_STATE_DIM values, target first."""

    @abc.abstractmethod
    def keypoints(self) -> np.ndarray:
        """(K, 3) task points (where to grasp, where to put) that the env also reports relative to
        the TCP: learned policies generalise across layouts from these offsets, not raw poses."""

    # Helpers shared by tasks -------------------------------------------------------------------

    def tcp_position(self) -> np.ndarray:
        return self.data.site_xpos[self._tcp_site].copy()

    def touching_pads(self, body_id: int) -> tuple[bool, bool]:
        """Whether the left / right finger pad is in contact with any geom of body `body_id`."""
        geoms = self.data.contact.geom[: self.data.ncon]
        on_body = self.model.geom_bodyid[geoms] == body_id

        def touches(pad: int) -> bool:
            return bool(
                np.any((geoms[:, 0] == pad) & on_body[:, 1] | (geoms[:, 1] == pad) & on_body[:, 0])
            )

        left, right = self._pad_geoms
        return touches(left), touches(right)

    def is_grasped(self, body_id: int) -> bool:
        """Both pads touch the body: a parallel-gripper grasp."""
        return all(self.touching_pads(body_id))


class FreeBody:
    """A body with a free joint: read and teleport its pose (used for layouts and swaps)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, body: str):
        self.data = data
        self.body_id = model.body(body).id
        joint = model.body_jntadr[self.body_id]
        if joint < 0 or model.jnt_type[joint] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError(f"body {body!r} has no free joint; give it <freejoint/> in the scene")
        self._qpos = model.jnt_qposadr[joint]
        self._qvel = model.jnt_dofadr[joint]

    @property
    def position(self) -> np.ndarray:
        return self.data.qpos[self._qpos : self._qpos + 3].copy()

    @property
    def pose(self) -> np.ndarray:
        """(x, y, z, qw, qx, qy, qz)."""
        return self.data.qpos[self._qpos : self._qpos + 7].copy()

    def place(self, position: np.ndarray, yaw: float | None = None) -> None:
        """Teleport to `position` (at rest); `yaw` sets an upright orientation, None keeps it."""
        self.data.qpos[self._qpos : self._qpos + 3] = position
        if yaw is not None:
            self.data.qpos[self._qpos + 3 : self._qpos + 7] = [
                np.cos(yaw / 2),
                0.0,
                0.0,
                np.sin(yaw / 2),
            ]
        self.data.qvel[self._qvel : self._qvel + 6] = 0.0

    @property
    def yaw(self) -> float:
        w, x, y, z = self.pose[3:]
        return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def sample_layout(
    rng: np.random.Generator,
    radii: list[float],
    x_range: tuple[float, float],
    y_range: tuple[float, float],
    gap: float = 0.02,
    max_tries: int = 1000,
) -> np.ndarray:
    """Non-overlapping xy positions for discs of the given radii (rejection sampling)."""
    for _ in range(max_tries):
        xy = np.column_stack([rng.uniform(*x_range, len(radii)), rng.uniform(*y_range, len(radii))])
        r = np.asarray(radii)
        dist = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
        need = r[:, None] + r[None] + gap
        np.fill_diagonal(need, 0.0)
        if np.all(dist >= need):
            return xy
    raise RuntimeError(
        f"could not place {len(radii)} objects without overlap; enlarge the workspace"
    )
