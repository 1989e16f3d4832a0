"""An IK-driven Cartesian waypoint follower: the motion layer every scripted expert builds on.

A plan is a queue of `Segment`s. Each segment moves the TCP (pointing down, at a yaw) from where
the previous one ended to its goal along a smooth straight line at a bounded speed, holding a
gripper command, then optionally holds still; a segment with a `via` point bends into a
quadratic Bezier curve through its pull instead of a straight line. Goals may be callables that
read the live sim state, so a target that moves (e.g. a mid-episode swap) is tracked while the
segment runs. Two follower-wide imperfections script an operator's style: `time_scale` (every
move and hold takes that many times the steps) and smoothed joint-target noise (a shaky hand).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sim_xarm7.ik import ArmIK, IKConfig, top_down_rotation

if TYPE_CHECKING:
    from sim_xarm7.env import XArm7Env

Goal = np.ndarray | Callable[[], np.ndarray]
FOREVER = 10**9  # hold_steps for a segment that never ends (stalls)


@dataclass
class Segment:
    """Move to `goal` (TCP position) at `yaw` with the gripper at `gripper`, then hold."""

    goal: Goal
    gripper: float  # 0 = open, 1 = closed
    yaw: float | None = None  # None keeps the previous segment's yaw
    speed: float = 0.3  # m/s, upper bound on the TCP speed along the line
    min_steps: int = 3  # control steps for the move, even when already there
    hold_steps: int = 0  # control steps to stay at the goal afterwards
    jitter: float = 0.0  # m, random wobble while holding (hesitation)
    name: str = ""
    via: Goal | None = None  # Bezier control point: the path bends toward it (not through it)

    def resolve(self) -> np.ndarray:
        return _resolve(self.goal)

    def resolve_via(self) -> np.ndarray | None:
        return None if self.via is None else _resolve(self.via)


def _resolve(goal: Goal) -> np.ndarray:
    return np.array(goal() if callable(goal) else goal, dtype=float)


def _smoothstep(s: float) -> float:
    return s * s * (3.0 - 2.0 * s)


class WaypointFollower:
    """Turns a queue of segments into 8-D joint-position actions, one per control step."""

    def __init__(
        self,
        env: XArm7Env,
        segments: Iterable[Segment] = (),
        rng: np.random.Generator | None = None,
        ik_config: IKConfig | None = None,
        time_scale: float = 1.0,
        joint_noise: float = 0.0,
        joint_noise_smoothing: float = 0.0,
    ):
        """`time_scale` multiplies every segment's move and hold steps (2 = half speed);
        `joint_noise` (rad) is the stationary std of an AR(1) noise added to the joint targets
        sent (not to the IK state), `joint_noise_smoothing` in [0, 1) its step-to-step correlation."""
        if time_scale <= 0 or joint_noise < 0 or not 0 <= joint_noise_smoothing < 1:
            raise ValueError(
                f"bad follower style {time_scale=} {joint_noise=} {joint_noise_smoothing=}"
            )
        self.time_scale = time_scale
        self.joint_noise = joint_noise
        self.joint_noise_smoothing = joint_noise_smoothing
        self._noise = np.zeros(7)
        self.env = env
        self.ik = ArmIK(env.model, ik_config)
        self.rng = rng or np.random.default_rng(0)
        self.queue: deque[Segment] = deque(segments)
        self.rest = env.home_qpos
        self.q_command = env.arm_qpos()
        tcp, rot = self.ik.tcp_pose(self.q_command)
        self.position = tcp  # commanded TCP position
        self.yaw = float(np.arctan2(rot[1, 0], rot[0, 0]))
        self.gripper = env.gripper_closure()
        self._current: Segment | None = None
        self._start = self.position
        self._start_yaw = self.yaw
        self._steps = 0
        self._hold_steps = 0
        self._k = 0

    @property
    def done(self) -> bool:
        return self._current is None and not self.queue

    @property
    def segment_name(self) -> str:
        return "" if self._current is None else self._current.name

    def extend(self, segments: Iterable[Segment]) -> None:
        self.queue.extend(segments)

    def _begin(self, segment: Segment) -> None:
        self._current = segment
        self._start = self.position.copy()
        self._start_yaw = self.yaw
        goal, via = segment.resolve(), segment.resolve_via()
        if via is None:
            distance = float(np.linalg.norm(goal - self._start))
        else:  # the control polygon bounds the curve's length
            distance = float(np.linalg.norm(via - self._start) + np.linalg.norm(goal - via))
        scale = self.time_scale
        self._steps = max(
            round(segment.min_steps * scale),
            math.ceil(distance * self.env.fps * scale / segment.speed),
        )
        hold = segment.hold_steps
        self._hold_steps = hold if hold >= FOREVER else round(hold * scale)
        self._k = 0

    def act(self, obs: dict | None = None) -> np.ndarray:
        if self._current is None and self.queue:
            self._begin(self.queue.popleft())
        segment = self._current
        if segment is not None:
            self._k += 1
            s = _smoothstep(min(1.0, self._k / self._steps))
            goal, via = segment.resolve(), segment.resolve_via()
            if via is None:
                self.position = self._start + s * (goal - self._start)
            else:
                self.position = (1 - s) ** 2 * self._start + 2 * (1 - s) * s * via + s**2 * goal
            if segment.yaw is not None:
                turn = (segment.yaw - self._start_yaw + np.pi) % (2 * np.pi) - np.pi
                self.yaw = self._start_yaw + s * turn
            self.gripper = segment.gripper
            target = self.position
            if self._k > self._steps and segment.jitter > 0:
                target = self.position + self.rng.normal(0.0, segment.jitter, 3)
            self.q_command = self.ik.solve(
                target, top_down_rotation(self.yaw), self.q_command, self.rest
            )
            if self._k >= self._steps + self._hold_steps:
                self._current = None
        return np.append(self.q_command + self._shake(), self.gripper).astype(np.float32)

    def _shake(self) -> np.ndarray:
        """The next sample of the smoothed joint noise (zeros, drawing nothing, when off)."""
        if self.joint_noise == 0:
            return self._noise
        a = self.joint_noise_smoothing
        self._noise = a * self._noise + np.sqrt(1 - a * a) * self.rng.normal(0, self.joint_noise, 7)
        return self._noise
