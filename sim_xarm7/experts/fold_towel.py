"""Scripted expert for `fold_towel`: pinch a side corner, swing it over the fold line, lay it down.

Built on the generic pick expert (approach, descend, close, misses, stalls); what differs is the
carry: the corner travels on a half circle around the fold line (slightly inside the cloth's own
radius so the cloth never pulls taut), which a straight lift-and-carry would not do without
dragging the whole towel. The gripper closes along the diagonal, so a miss shifted outward along it closes on
air beside the corner. `near_miss` lays the corner down `near_miss_offset` short of the other one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sim_xarm7.experts.pick_place import (
    PickPlaceConfig,
    PickPlaceExpert,
    PickTarget,
    Point,
    beside,
    shifted,
)
from sim_xarm7.experts.registry import register_expert
from sim_xarm7.experts.waypoints import FOREVER, Segment

if TYPE_CHECKING:
    from sim_xarm7.env import XArm7Env
    from sim_xarm7.tasks.fold_towel import FoldTowel


@dataclass
class FoldTowelExpertConfig(PickPlaceConfig):
    """Fold motion on top of the pick parameters (metres, m/s, control steps)."""

    approach_height: float = 0.06
    grasp_height: float = 0.0005  # TCP above the corner vertex when closing
    miss_offset: float = 0.05  # outward along the closing axis: beyond the pads' reach of the cloth
    arc_radius: float = 0.9  # fraction of the corner's distance to the fold line
    arc_clearance: float = 0.01  # extra height along the arc
    arc_segments: int = 8
    arc_speed: float = 0.25
    release_height: float = 0.012  # TCP above the target corner when opening
    retreat_height: float = 0.10
    drop_fraction: float = 0.5  # where along the arc the corner is let go (drop mode)
    near_miss_offset: float = 0.07  # near_miss: lay the corner this far short of the other one


@register_expert("fold_towel")
class FoldTowelExpert(PickPlaceExpert):
    """One plan per expert mode for `FoldTowel`; reads the towel's corners from the task."""

    def __init__(
        self,
        env: XArm7Env,
        mode: str,
        rng: np.random.Generator,
        config: FoldTowelExpertConfig | None = None,
    ):
        task: FoldTowel = env.task
        self.task = task
        config = config or FoldTowelExpertConfig()
        moved, onto = task.moved_corner, task.target_corner
        # wrong_object folds the other side corner onto the instructed one.
        place = self._corner_point(moved if mode == "wrong_object" else onto)
        if mode == "near_miss":  # the whole fold, laid down short of the other corner
            place = beside(place, task.initial_vertices[moved], config.near_miss_offset)
        super().__init__(
            env,
            mode,
            rng,
            target=self._corner_target(moved, onto, config.grasp_height),
            place=place,
            wrong_target=self._corner_target(onto, moved, config.grasp_height),
            config=config,
        )

    def _corner_point(self, corner: int) -> Point:
        start = self.task.initial_vertices[corner].copy()
        return lambda: start

    def _corner_target(self, corner: int, onto: int, height: float) -> PickTarget:
        """Grasp `corner` with the fingers closing along the diagonal toward `onto`."""
        vertices = self.task.initial_vertices
        direction = vertices[corner, :2] - vertices[onto, :2]
        # top_down_rotation(yaw) closes along (-sin yaw, cos yaw); fingers are symmetric, so wrap
        # the yaw into [-pi/2, pi/2) to keep the wrist near home.
        yaw = float((np.arctan2(-direction[0], direction[1]) + np.pi / 2) % np.pi - np.pi / 2)
        grasp = vertices[corner] + np.array([0.0, 0.0, height])
        return PickTarget(grasp=lambda: grasp, yaw=lambda: yaw)

    def _miss_offset(self, target: PickTarget) -> np.ndarray:
        """Outward along the closing axis: the corner ends up beyond the open pads."""
        yaw = target.yaw()
        closing = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
        outward = np.sign(
            np.dot(closing[:2], target.grasp()[:2] - self.task.initial_vertices.mean(0)[:2])
        )
        return outward * self.cfg.miss_offset * closing

    def _arc(self, target: PickTarget, place: Point) -> list[np.ndarray]:
        """TCP waypoints of the corner's half circle around the fold line, ending over `place`."""
        cfg = self.cfg
        start, end = target.grasp(), place()
        middle = (start + end) / 2
        half = np.linalg.norm(end[:2] - start[:2]) / 2
        toward = np.append((end[:2] - start[:2]) / (2 * half), 0.0)
        radius = cfg.arc_radius * half
        angles = np.linspace(0.0, np.pi, cfg.arc_segments + 1)[1:]
        return [
            middle
            - radius * np.cos(a) * toward
            + np.array([0.0, 0.0, radius * np.sin(a) + cfg.arc_clearance])
            for a in angles
        ]

    def _after_grasp(
        self, mode: str, target: PickTarget, place: Point | None, speed: float
    ) -> list[Segment]:
        cfg = self.cfg
        plan: list[Segment] = []
        arc = self._arc(target, place)
        drop_at = round(cfg.drop_fraction * len(arc)) if mode == "drop" else len(arc)
        for k, point in enumerate(arc):
            gripper = 0.0 if k >= drop_at else 1.0
            plan.append(
                Segment(point, gripper, speed=cfg.arc_speed * speed, min_steps=2, name="fold")
            )
            if mode == "pause" and k == len(arc) // 2:
                plan.append(self._pause(1.0))
        release = shifted(place, cfg.release_height)
        carried = 0.0 if mode == "drop" else 1.0
        plan.append(
            Segment(
                release,
                carried,
                speed=cfg.slow_speed * speed,
                hold_steps=FOREVER if mode == "timeout" else 0,
                name="lower",
            )
        )
        above = shifted(place, cfg.retreat_height)
        plan += [
            Segment(release, 0.0, min_steps=1, hold_steps=cfg.open_steps, name="release"),
            Segment(above, 0.0, speed=cfg.speed, name="retreat"),
            self._hold("done", FOREVER, 0.0),
        ]
        return plan
