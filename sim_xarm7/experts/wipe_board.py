"""Scripted expert for `wipe_board`: pick up the eraser, press it onto the dirt, sweep it clean.

Grasping (approach, descend, close, misses, stalls) is the generic pick expert's; after the
grasp the eraser is turned square to the board and swept back and forth along the board's x
over the dirt rectangle, in as many lanes as the pad's width needs, pressed half its spring's
travel onto the board. `near_miss` sweeps the same lanes hovering just above the board (nothing
is erased); `detour` carries the eraser to the board on a sideways curve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sim_xarm7.experts.pick_place import (
    PickPlaceConfig,
    PickPlaceExpert,
    PickTarget,
    Point,
    shifted,
)
from sim_xarm7.experts.registry import register_expert
from sim_xarm7.experts.waypoints import FOREVER, Segment

if TYPE_CHECKING:
    from sim_xarm7.env import XArm7Env
    from sim_xarm7.tasks.wipe_board import WipeBoard


@dataclass
class WipeBoardExpertConfig(PickPlaceConfig):
    """Wiping motion on top of the pick parameters (metres, m/s, control steps)."""

    carry_height: float = 0.10  # TCP z while carrying the eraser to the board
    press_depth: float = 0.006  # TCP below the pad's touching height: half the spring travel
    wipe_speed: float = 0.12  # along a lane: 1.2 cm per control step, the pad is 6 cm long
    lane_margin: float = 0.012  # of the pad's half width left as slack for tracking error
    overshoot: float = 0.012  # past the first/last dirty row at each end of a lane
    drop_travel: float = 0.03  # how far toward the board the eraser slips out (drop mode)
    near_miss_hover: float = 0.012  # near_miss: TCP this far above the pad touching the board


@register_expert("wipe_board")
class WipeBoardExpert(PickPlaceExpert):
    """One plan per expert mode for `WipeBoard`; reads the board, dirt and eraser from the task."""

    def __init__(
        self,
        env: XArm7Env,
        mode: str,
        rng: np.random.Generator,
        config: WipeBoardExpertConfig | None = None,
    ):
        task: WipeBoard = env.task
        self.task = task
        grasp_yaw = float((task.eraser.yaw + np.pi / 2) % np.pi - np.pi / 2)
        # Wipe with the eraser square to the board: the board yaw plus the half turn nearest the
        # grasp yaw (the pad is symmetric), so the wrist turns little.
        self.wipe_yaw = task.board_yaw + np.pi * round((grasp_yaw - task.board_yaw) / np.pi)
        # wrong_object wipes the mirror image of the dirt, at the other (clean) end of the board.
        self.area = task.dirt[:, ::-1] if mode == "wrong_object" else task.dirt
        target = PickTarget(grasp=task.grasp_point, yaw=lambda: grasp_yaw)
        super().__init__(
            env,
            mode,
            rng,
            target,
            place=None,
            wrong_target=target,
            config=config or WipeBoardExpertConfig(),
        )

    def _lanes(self, hover: float = 0.0) -> list[tuple[np.ndarray, np.ndarray]]:
        """Start and end TCP positions of the wiping lanes (boustrophedon), at the pressed
        height, or `hover` above the pad's touching height (wipes nothing)."""
        cfg, task = self.cfg, self.task
        marks = task.mark_local_xy()[self.area]
        (x0, y0), (x1, y1) = marks.min(axis=0), marks.max(axis=0)
        pad_half = task.pad_half_size()
        reach = pad_half[1] - cfg.lane_margin  # lateral cover of one lane, each side
        lanes = max(1, math.ceil((y1 - y0) / (2 * reach)))
        ys = [(y0 + y1) / 2] if lanes == 1 else np.linspace(y0 + reach, y1 - reach, lanes)
        # TCP height with the pad flat on the board: the grasp site's height above the pad bottom.
        grasp_above_bottom = task.grasp_point()[2] - task.pad_bottom()
        z = task.board_top() + grasp_above_bottom + (hover if hover else -cfg.press_depth)
        ends = (x0 - cfg.overshoot, x1 + cfg.overshoot)
        lane_points = []
        for k, y in enumerate(ys):
            start, end = ends if k % 2 == 0 else ends[::-1]
            a, b = task.board_to_world([[start, y], [end, y]])
            lane_points.append((np.append(a, z), np.append(b, z)))
        return lane_points

    def _after_grasp(
        self, mode: str, target: PickTarget, place: Point | None, speed: float
    ) -> list[Segment]:
        cfg = self.cfg
        lanes = self._lanes(cfg.near_miss_hover if mode == "near_miss" else 0.0)
        first = lanes[0][0]
        lifted = shifted(target.grasp, height=None, z=cfg.carry_height)
        above_board = first + np.array([0.0, 0.0, cfg.carry_height - first[2]])
        plan = [Segment(lifted, 1.0, speed=cfg.slow_speed * 2 * speed, name="lift")]
        if mode == "timeout":
            return [
                *plan,
                Segment(above_board, 1.0, self.wipe_yaw, cfg.speed * speed, name="carry"),
                self._hold("hesitate", FOREVER, 1.0, jitter=0.003),
            ]
        gripper = 1.0
        if mode == "drop":
            lift_point = lifted()
            toward = above_board - lift_point
            toward[2] = 0.0
            drop_at = lift_point + cfg.drop_travel * toward / np.linalg.norm(toward)
            plan += [
                Segment(drop_at, 1.0, speed=cfg.speed, name="carry"),
                Segment(drop_at, 0.0, min_steps=1, hold_steps=cfg.open_steps, name="drop"),
            ]
            gripper = 0.0
        plan += [
            Segment(
                above_board,
                gripper,
                self.wipe_yaw,
                cfg.speed,
                min_steps=8,
                name="carry",
                via=self._detour_via(lifted(), above_board) if mode == "detour" else None,
            ),
            Segment(first, gripper, speed=cfg.slow_speed, name="press"),
        ]
        if mode == "pause":
            plan.append(self._pause(gripper))
        for k, (start, end) in enumerate(lanes):
            if k > 0:
                plan.append(Segment(start, gripper, speed=cfg.wipe_speed, name="next_lane"))
            plan.append(Segment(end, gripper, speed=cfg.wipe_speed, name="wipe"))
        last = lanes[-1][1]
        return [
            *plan,
            Segment(
                last + np.array([0.0, 0.0, 0.06]), gripper, speed=cfg.slow_speed * 2, name="raise"
            ),
            self._hold("done", FOREVER, gripper),
        ]
