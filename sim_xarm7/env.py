"""`XArm7Env`: the gymnasium env around one task (observation/action format in docs/CONTRACTS.md).

One control step holds the 8-D joint-position action for 1/fps s of physics (the gripper is an
open/close device: a command >= 0.5 closes it, so a learned policy's near-0 outputs cannot creep
it shut), then renders the
`front` and `wrist` cameras. `render_mode=None` skips the cameras (fast expert tests, IK
rollouts); the observation then has no "pixels" entry. An episode ends (a failure) when an object
(any free body: fruit, plate, card, eraser) falls below the table top (`info["off_table"]`): one
knocked off the table falls without end (the floor is scenery), and its keypoint offsets in the
environment state would grow without bound.
"""

from __future__ import annotations

import time
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from sim_xarm7.model import (
    CAMERAS,
    FINGER_JOINTS,
    GRIPPER_ACTUATOR,
    GRIPPER_MAX_OPENING,
    JOINT_LOWER,
    JOINT_NAMES,
    JOINT_UPPER,
    load_model,
)
from sim_xarm7.tasks import ENV_STATE_DIM, TASKS, Task

GRIPPER_CLOSE_THRESHOLD = 0.5  # gripper commands at or above this close the gripper
# An object this far below the table top (z = 0) has left the table: nothing recovers it, so the
# episode ends there, as an operator would stop it (objects resting on the table sit above z = 0).
OFF_TABLE_Z = -0.05


class XArm7Env(gym.Env):
    """The simulated xArm7 on a table, doing one registered task."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        task: str,
        image_size: int = 96,
        fps: int = 10,
        swap_targets: bool = False,
        render_mode: str | None = "rgb_array",
        terminate_on_success: bool = True,
    ):
        if task not in TASKS:
            raise ValueError(f"unknown task {task!r}; choose one of {sorted(TASKS)}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be 'rgb_array' or None, got {render_mode!r}")
        if image_size < 16 or fps <= 0:
            raise ValueError(f"need image_size >= 16 and fps > 0, got {image_size=} {fps=}")
        self.task: Task = TASKS[task](swap_targets=swap_targets)
        if swap_targets and not self.task.supports_swap:
            raise ValueError(f"task {task!r} has no targets to swap; drop swap_targets")
        self.model = load_model(self.task.scene_xml())
        self.data = mujoco.MjData(self.model)
        self.fps = fps
        self.n_substeps = max(1, round(1.0 / (fps * self.model.opt.timestep)))
        if abs(self.n_substeps * self.model.opt.timestep * fps - 1.0) > 1e-6:
            raise ValueError(
                f"fps {fps} is not a whole number of {self.model.opt.timestep} s physics steps"
            )
        self.metadata = {**self.metadata, "render_fps": fps}
        self.image_size = image_size
        self.render_mode = render_mode
        self.terminate_on_success = terminate_on_success
        self.task.bind(self.model, self.data)

        self._arm_qpos = np.array([self.model.joint(n).qposadr[0] for n in JOINT_NAMES])
        self._finger_qpos = np.array([self.model.joint(n).qposadr[0] for n in FINGER_JOINTS])
        self._arm_ctrl = np.array([self.model.actuator(f"act{i}").id for i in range(1, 8)])
        self._gripper_ctrl = self.model.actuator(GRIPPER_ACTUATOR).id
        self._home_key = self.model.key("home").id
        self._free_body_z = np.array(
            [
                self.model.jnt_qposadr[j] + 2
                for j in range(self.model.njnt)
                if self.model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE
            ],
            dtype=int,
        )
        self._renderer: mujoco.Renderer | None = None
        self._step_count = 0
        self.physics_seconds = 0.0  # wall time spent in mj_step, for sim_xarm7.bench
        self.render_seconds = 0.0  # wall time spent rendering cameras

        self.action_space = gym.spaces.Box(
            np.append(JOINT_LOWER, 0.0).astype(np.float32),
            np.append(JOINT_UPPER, 1.0).astype(np.float32),
            dtype=np.float32,
        )
        spaces: dict[str, gym.Space] = {
            "agent_pos": gym.spaces.Box(-np.inf, np.inf, (8,), np.float32),
            "environment_state": gym.spaces.Box(-np.inf, np.inf, (ENV_STATE_DIM,), np.float32),
        }
        if render_mode is not None:
            image = gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
            spaces["pixels"] = gym.spaces.Dict({cam: image for cam in CAMERAS})
        self.observation_space = gym.spaces.Dict(spaces)

    @property
    def task_description(self) -> str:
        return self.task.description

    @property
    def home_qpos(self) -> np.ndarray:
        """Arm joints of the `home` keyframe."""
        return self.model.key_qpos[self._home_key][self._arm_qpos].copy()

    def arm_qpos(self) -> np.ndarray:
        return self.data.qpos[self._arm_qpos].copy()

    def gripper_closure(self) -> float:
        """Gripper state in [0, 1], 0 = fully open (85 mm), as in agent_pos."""
        opening = float(np.sum(self.data.qpos[self._finger_qpos]))
        return float(np.clip(1.0 - opening / GRIPPER_MAX_OPENING, 0.0, 1.0))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        mujoco.mj_resetDataKeyframe(self.model, self.data, self._home_key)
        self.task.reset(self.np_random)
        mujoco.mj_forward(self.model, self.data)
        self._step_count = 0
        return self._observation(), self._info()

    def step(self, action: np.ndarray):
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (8,) or not np.all(np.isfinite(action)):
            raise ValueError(
                f"action must be 8 finite numbers (7 joint targets + gripper), got {action!r}"
            )
        action = np.clip(action, self.action_space.low, self.action_space.high)
        self.data.ctrl[self._arm_ctrl] = action[:7]
        closed = action[7] >= GRIPPER_CLOSE_THRESHOLD
        self.data.ctrl[self._gripper_ctrl] = 0.0 if closed else GRIPPER_MAX_OPENING / 2
        self.task.before_step(self._step_count)
        start = time.perf_counter()
        mujoco.mj_step(self.model, self.data, nstep=self.n_substeps)
        self.physics_seconds += time.perf_counter() - start
        self._step_count += 1
        info = self._info()
        terminated = bool(self.terminate_on_success and info["is_success"]) or info["off_table"]
        return self._observation(), float(info["is_success"]), terminated, False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        return self.render_camera("front")

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def render_camera(self, camera: str) -> np.ndarray:
        """RGB image (image_size^2) from camera `camera` ("front" or "wrist") of the current state."""
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.image_size, self.image_size)
            flags = self._renderer.scene.flags
            for flag in ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX", "mjRND_HAZE"):
                flags[getattr(mujoco.mjtRndFlag, flag)] = 0
        start = time.perf_counter()
        self._renderer.update_scene(self.data, camera=camera)
        image = self._renderer.render()
        self.render_seconds += time.perf_counter() - start
        return image

    def environment_state_values(self) -> np.ndarray:
        """The TCP position, then each task keypoint minus the TCP position: what a perception
        stack would report. Absolute poses of every object (distractors, orientations) are left
        to info["object_state"]: with them a state policy memorises layouts instead of
        generalising (MLP over chunks, 210 successes: 14/30 closed loop with them, 30/30 without)."""
        tcp = self.task.tcp_position()
        relative = np.asarray(self.task.keypoints(), dtype=float).reshape(-1, 3) - tcp
        return np.concatenate([tcp, relative.reshape(-1)])

    def _observation(self) -> dict[str, Any]:
        values = self.environment_state_values().astype(np.float32)
        if values.size > ENV_STATE_DIM:
            raise ValueError(
                f"task {self.task.name!r} reports {values.size} environment-state values, more "
                f"than ENV_STATE_DIM={ENV_STATE_DIM}; give it fewer keypoints()"
            )
        environment_state = np.zeros(ENV_STATE_DIM, np.float32)
        environment_state[: values.size] = values
        obs: dict[str, Any] = {
            "agent_pos": np.append(self.arm_qpos(), self.gripper_closure()).astype(np.float32),
            "environment_state": environment_state,
        }
        if self.render_mode is not None:
            obs["pixels"] = {cam: self.render_camera(cam) for cam in CAMERAS}
        return obs

    def _info(self) -> dict[str, Any]:
        is_success, progress, stage = self.task.evaluate()
        return {
            "is_success": is_success,
            "progress": progress,
            "stage": stage,
            "object_state": np.asarray(self.task.object_state(), dtype=np.float32),
            "off_table": bool(np.any(self.data.qpos[self._free_body_z] < OFF_TABLE_Z)),
        }
