"""Generic pick(-and-place) expert: one plan per expert mode on top of the waypoint follower.

The task supplies where to grasp (live TCP goal + yaw), where to release (or None: pick up and
present), and for `wrong_object` where the wrong grasp is. Everything else (approach, close,
lift, transit, release, retreat, and the scripted imperfections and failures) is shared.
Operator styles: `slow` and `jitter` act on the whole follower (twice the steps; smoothed
joint-target noise), `detour` bends the transport into a curve pulled sideways toward the
workspace centre, `near_miss` releases the object `near_miss_offset` short of the place point
(pick-only tasks: raises it below the success height and puts it back).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from sim_xarm7.experts.waypoints import FOREVER, Segment, WaypointFollower

if TYPE_CHECKING:
    from sim_xarm7.env import XArm7Env

Point = Callable[[], np.ndarray]


@dataclass
class PickPlaceConfig:
    """Motion parameters of the scripted pick-and-place (metres, m/s, control steps)."""

    approach_height: float = 0.10  # above the grasp point before descending
    carry_height: float = 0.20  # TCP z while carrying
    release_height: float = 0.04  # above the place goal when opening
    speed: float = 0.3
    slow_speed: float = 0.08  # descents and the last approach
    close_steps: int = 5
    open_steps: int = 4
    miss_offset: float = 0.06  # grasp_miss lateral error, along the fingers' long side
    regrasp_lift: float = 0.04  # regrasp: how far the first grasp lifts before setting down
    drop_fraction: float = 0.3  # where along the carry the object is let go (drop mode)
    pause_steps: tuple[int, int] = (8, 16)  # a pause lasts this many control steps (inclusive)
    timeout_slowdown: float = 0.25  # speed factor in timeout mode
    stall_fraction: tuple[float, float] = (0.3, 0.8)  # how far toward the object a stall gets
    speed_variation: float = 0.2  # each episode's speeds are scaled by U(1 - v, 1 + v)
    slow_time_scale: float = 2.0  # slow mode: every move and hold takes this many times the steps
    shake_std: float = 0.006  # rad, jitter mode: stationary std of the joint-target noise
    shake_smoothing: float = 0.8  # jitter mode: step-to-step correlation of that noise
    detour_bulge: tuple[float, float] = (0.2, 0.3)  # m, detour: sideways pull (peak offset: half)
    detour_rise: float = 0.05  # m, detour: how much higher the pull point is than the carry
    detour_lift: float = 0.03  # m, detour of a pick-only task: straight up before the curve
    detour_low_height: float = 0.07  # m, TCP z cap of a pick-only task's curve (below success)
    near_miss_offset: float = 0.15  # m, near_miss: release this far from the place point
    near_miss_raise: float = 0.07  # m, near_miss of a pick-only task: TCP z it raises to
    workspace_centre: tuple[float, float] = (0.44, 0.0)  # detours bend toward this (xy)


@dataclass
class PickTarget:
    """What a task tells the expert about one object to pick."""

    grasp: Point  # TCP position that grasps the object
    yaw: Callable[[], float]  # gripper yaw that grasps it


class PickPlaceExpert:
    """Scripted expert for `mode`; `place=None` means pick the object up and hold it raised."""

    def __init__(
        self,
        env: XArm7Env,
        mode: str,
        rng: np.random.Generator,
        target: PickTarget,
        place: Point | None,
        wrong_target: PickTarget | None = None,
        config: PickPlaceConfig | None = None,
    ):
        config = config or PickPlaceConfig()
        scale = rng.uniform(1.0 - config.speed_variation, 1.0 + config.speed_variation)
        self.cfg = replace(config, speed=config.speed * scale, slow_speed=config.slow_speed * scale)
        self.rng = rng
        if mode == "wrong_object":
            if wrong_target is None:
                raise ValueError(
                    "wrong_object mode needs a wrong_target; the task has no distractor"
                )
            target = wrong_target
        self._start_tcp = env.task.tcp_position()
        self.follower = WaypointFollower(env, (), rng, **self._style(mode))
        self.follower.extend(self._plan(mode, target, place))

    def _style(self, mode: str) -> dict:
        """Follower-wide imperfections: `slow` stretches every segment, `jitter` shakes the joints."""
        if mode == "slow":
            return {"time_scale": self.cfg.slow_time_scale}
        if mode == "jitter":
            return {
                "joint_noise": self.cfg.shake_std,
                "joint_noise_smoothing": self.cfg.shake_smoothing,
            }
        return {}

    def act(self, obs: dict | None = None) -> np.ndarray:
        return self.follower.act(obs)

    # Plan pieces --------------------------------------------------------------------------------

    def _grasp(
        self, target: PickTarget, offset: np.ndarray | None = None, speed: float = 1.0
    ) -> list[Segment]:
        """Approach above, descend, close the gripper (all at `speed` x the normal speed)."""
        cfg, yaw = self.cfg, target.yaw()
        at = shifted(target.grasp, offset=offset)
        return [
            Segment(
                shifted(target.grasp, cfg.approach_height, offset),
                0.0,
                yaw,
                cfg.speed * speed,
                min_steps=round(12 / speed),
                name="approach",
            ),
            Segment(at, 0.0, yaw, cfg.slow_speed * speed, name="descend"),
            Segment(
                at, 1.0, yaw, min_steps=1, hold_steps=round(cfg.close_steps / speed), name="close"
            ),
        ]

    def _miss_offset(self, target: PickTarget) -> np.ndarray:
        """Offset along the fingers' long side (perpendicular to closing), so the pads close on air."""
        yaw = target.yaw()
        side = self.rng.choice([-1.0, 1.0])
        return side * self.cfg.miss_offset * np.array([np.cos(yaw), np.sin(yaw), 0.0])

    def _hold(self, name: str, steps: int, gripper: float, jitter: float = 0.0) -> Segment:
        """Stay where the previous segment ended."""
        return Segment(self._here, gripper, min_steps=1, hold_steps=steps, jitter=jitter, name=name)

    def _here(self) -> np.ndarray:
        return self.follower.position

    def _pause(self, gripper: float) -> Segment:
        low, high = self.cfg.pause_steps
        return self._hold("pause", int(self.rng.integers(low, high + 1)), gripper)

    def _grasp_phase(self, mode: str, target: PickTarget) -> list[Segment]:
        """The mode's way to the closed grasp (missed, regrasped, slowed, paused); subclasses
        that do something else than carry the object reuse it and plan only what follows."""
        cfg = self.cfg
        if mode == "grasp_miss":
            plan = self._grasp(target, self._miss_offset(target))
        else:
            plan = self._grasp(target, speed=cfg.timeout_slowdown if mode == "timeout" else 1.0)
        if mode == "regrasp":
            # Unhappy with the grasp: lift a little, set it back down, let go, back off, grasp again.
            up, down = shifted(target.grasp, cfg.regrasp_lift), shifted(target.grasp)
            plan += [
                Segment(up, 1.0, speed=cfg.slow_speed, name="lift"),
                Segment(down, 1.0, speed=cfg.slow_speed, name="set_down"),
                Segment(down, 0.0, min_steps=1, hold_steps=cfg.open_steps, name="open"),
                Segment(
                    shifted(target.grasp, cfg.regrasp_lift + 0.02),
                    0.0,
                    speed=cfg.slow_speed,
                    name="back_off",
                ),
                *self._grasp(target)[1:],
            ]
        if mode == "pause":
            plan.insert(1, self._pause(0.0))
        return plan

    def _plan(self, mode: str, target: PickTarget, place: Point | None) -> list[Segment]:
        """Every task grasps alike (misses, regrasps, a stall before closing); what the object
        does once grasped is the task's own `_after_grasp`."""
        if mode == "stall":
            return self._stall_plan(target)
        speed = self.cfg.timeout_slowdown if mode == "timeout" else 1.0
        return self._grasp_phase(mode, target) + self._after_grasp(mode, target, place, speed)

    def _after_grasp(
        self, mode: str, target: PickTarget, place: Point | None, speed: float
    ) -> list[Segment]:
        """Pick and place: lift, carry (dropping it part-way in `drop`), lower, release, retreat;
        `speed` < 1 slows the moves of a `timeout` episode."""
        cfg = self.cfg
        carried = shifted(target.grasp, height=None, z=cfg.carry_height)
        if place is None:
            return self._present_plan(mode, target, carried, speed)
        goal = shifted(place, height=None, z=cfg.carry_height)
        plan = [Segment(carried, 1.0, speed=cfg.slow_speed * 2 * speed, name="lift")]
        if mode == "pause":
            plan.append(self._pause(1.0))
        if mode == "timeout":
            return [*plan, self._hold("hesitate", FOREVER, 1.0, jitter=0.003)]
        gripper = 1.0
        if mode == "drop":
            lifted = carried()

            def drop_at() -> np.ndarray:
                return lifted + cfg.drop_fraction * (goal() - lifted)

            plan += [
                Segment(drop_at, 1.0, speed=cfg.speed, name="carry"),
                Segment(drop_at, 0.0, min_steps=1, hold_steps=cfg.open_steps, name="drop"),
            ]
            gripper = 0.0
        if mode == "near_miss":  # short of the goal, back toward where the object came from
            place = beside(place, target.grasp(), cfg.near_miss_offset)
            goal = shifted(place, height=None, z=cfg.carry_height)
        via = None
        if mode == "detour":
            via = self._detour_via(carried(), goal())
        release = shifted(place, cfg.release_height)
        return [
            *plan,
            Segment(goal, gripper, speed=cfg.speed, min_steps=8, name="carry", via=via),
            Segment(release, gripper, speed=cfg.slow_speed * 2, name="lower"),
            Segment(release, 0.0, min_steps=1, hold_steps=cfg.open_steps, name="release"),
            Segment(goal, 0.0, speed=cfg.speed, name="retreat"),
            self._hold("done", FOREVER, 0.0),
        ]

    def _present_plan(
        self, mode: str, target: PickTarget, raised: Point, speed: float
    ) -> list[Segment]:
        """Pick-only tasks: raise the object and hold it up."""
        cfg = self.cfg
        if mode == "drop":
            low = shifted(target.grasp, 0.05)
            return [
                Segment(low, 1.0, speed=cfg.slow_speed, name="lift"),
                Segment(low, 0.0, min_steps=1, hold_steps=cfg.open_steps, name="drop"),
                Segment(raised, 0.0, speed=cfg.slow_speed * 2, name="raise"),
                self._hold("done", FOREVER, 0.0),
            ]
        if mode == "timeout":
            low = shifted(target.grasp, 0.03)
            return [
                Segment(low, 1.0, speed=cfg.slow_speed * speed, name="lift"),
                self._hold("hesitate", FOREVER, 1.0, jitter=0.003),
            ]
        if mode == "near_miss":  # raises it not quite high enough, then puts it back
            too_low = shifted(target.grasp, height=None, z=cfg.near_miss_raise)
            down = target.grasp()
            down[2] += 0.005
            return [
                Segment(too_low, 1.0, speed=cfg.slow_speed * 2, name="raise"),
                self._hold("present", cfg.open_steps * 2, 1.0),
                Segment(down, 1.0, speed=cfg.slow_speed, name="set_down"),
                Segment(down, 0.0, min_steps=1, hold_steps=cfg.open_steps, name="release"),
                Segment(raised(), 0.0, speed=cfg.slow_speed * 2, name="retreat"),
                self._hold("done", FOREVER, 0.0),
            ]
        plan = [Segment(raised, 1.0, speed=cfg.slow_speed * 2, name="raise")]
        if mode == "pause":
            plan.insert(0, self._pause(1.0))
        if mode == "detour":  # up a little, then swing sideways on a curve while rising
            start = target.grasp()
            low = start + np.array([0.0, 0.0, cfg.detour_lift])
            end = raised()
            via = self._detour_via(low, end, z_cap=cfg.detour_low_height)
            plan = [
                Segment(low, 1.0, speed=cfg.slow_speed, name="lift"),
                Segment(end, 1.0, speed=cfg.slow_speed * 2, name="raise", via=via),
            ]
        return [*plan, self._hold("present", FOREVER, 1.0)]

    def _detour_via(
        self, start: np.ndarray, end: np.ndarray, z_cap: float | None = None
    ) -> np.ndarray:
        """Bezier pull point for a detour from `start` to `end`: sideways of their midpoint (the
        side toward the workspace centre, or either side for a vertical move), raised by
        `detour_rise`, or at `z_cap` when given (a pick-only task must not succeed mid-curve)."""
        cfg = self.cfg
        middle = (start + end) / 2
        along = end[:2] - start[:2]
        if np.linalg.norm(along) < 0.02:  # a vertical move: bend toward the workspace centre
            side = np.asarray(cfg.workspace_centre) - middle[:2]
        else:
            side = np.array([-along[1], along[0]])
            if np.dot(side, np.asarray(cfg.workspace_centre) - middle[:2]) < 0:
                side = -side
        norm = np.linalg.norm(side)
        side = side / norm if norm > 1e-6 else np.array([0.0, 1.0])
        via = middle.copy()
        via[:2] += self.rng.uniform(*cfg.detour_bulge) * side
        via[2] = max(start[2], end[2]) + cfg.detour_rise if z_cap is None else z_cap
        return via

    def _stall_plan(self, target: PickTarget) -> list[Segment]:
        """Head part of the way toward the object, then hesitate in place until time runs out."""
        fraction = self.rng.uniform(*self.cfg.stall_fraction)
        above = shifted(target.grasp, self.cfg.approach_height)
        start = self._start_tcp

        def partway() -> np.ndarray:
            return start + fraction * (above() - start)

        return [
            Segment(partway, 0.0, target.yaw(), self.cfg.speed, min_steps=12, name="approach"),
            self._hold("stall", FOREVER, 0.0, jitter=0.003),
        ]


def beside(place: Point, toward: np.ndarray, distance: float) -> Point:
    """A live goal: `place()` moved `distance` (xy) toward the point `toward`."""

    def goal() -> np.ndarray:
        p = np.array(place(), dtype=float)
        direction = np.asarray(toward, dtype=float)[:2] - p[:2]
        p[:2] += distance * direction / max(float(np.linalg.norm(direction)), 1e-9)
        return p

    return goal


def shifted(
    point: Point,
    height: float | None = 0.0,
    offset: np.ndarray | None = None,
    z: float | None = None,
) -> Point:
    """A live goal: `point()` raised by `height` and moved by `offset`, or with its z set to `z`."""

    def goal() -> np.ndarray:
        p = np.array(point(), dtype=float)
        if offset is not None:
            p = p + offset
        if z is not None:
            p[2] = z
        elif height:
            p[2] += height
        return p

    return goal
