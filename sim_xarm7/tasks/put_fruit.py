"""`put_apple` / `put_pear`: put the named fruit into the plate, among distractor fruits.

With `swap_targets`, the target fruit and one distractor trade places once early in the episode
(before the grasp), the paper's robustness test; the expert follows the fruit, a policy must too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from sim_xarm7.modes import MODES
from sim_xarm7.tasks.base import FreeBody, Task, register_task, sample_layout

WORKSPACE_X = (0.30, 0.58)
WORKSPACE_Y = (-0.26, 0.26)
PLATE_RADIUS = 0.09
PLATE_HALF_HEIGHT = 0.006
GRASP_BELOW_CENTRE = 0.022  # TCP below the fruit centre so the pads close on its equator
REACHED_DISTANCE = 0.04  # TCP within this of the grasp point counts as "reached"
LIFT_HEIGHT = 0.03  # fruit this far above its resting height counts as "lifted"
SWAP_STEPS = (3, 10)  # the swap happens at a control step drawn from this range (inclusive)


@dataclass(frozen=True)
class Fruit:
    """A fruit model: its MJCF geoms (body frame at the main sphere centre) and resting height."""

    name: str
    geoms: str
    rest_height: float  # body z when resting on a flat surface
    radius: float  # footprint radius for the layout


FRUITS = {
    fruit.name: fruit
    for fruit in (
        Fruit(
            "apple",
            '<geom type="sphere" size="0.036" rgba="0.78 0.08 0.07 1" mass="0.15"/>'
            '<geom type="cylinder" size="0.004 0.008" pos="0 0 0.038" rgba="0.35 0.2 0.08 1"'
            ' contype="0" conaffinity="0" mass="0.001"/>'
            '<geom type="box" size="0.009 0.004 0.001" pos="0.008 0 0.036" rgba="0.2 0.6 0.15 1"'
            ' contype="0" conaffinity="0" mass="0.001"/>',
            0.036,
            0.04,
        ),
        Fruit(
            "pear",
            '<geom type="sphere" size="0.034" rgba="0.72 0.8 0.18 1" mass="0.12"/>'
            '<geom type="sphere" size="0.023" pos="0 0 0.035" rgba="0.72 0.8 0.18 1" mass="0.04"/>'
            '<geom type="cylinder" size="0.003 0.008" pos="0 0 0.062" rgba="0.35 0.2 0.08 1"'
            ' contype="0" conaffinity="0" mass="0.001"/>',
            0.034,
            0.04,
        ),
        Fruit(
            "orange",
            '<geom type="sphere" size="0.037" rgba="1 0.5 0.04 1" mass="0.15"/>',
            0.037,
            0.041,
        ),
        Fruit(
            "lemon",
            '<geom type="capsule" size="0.028 0.014" quat="0.7071068 0 0.7071068 0"'
            ' rgba="0.98 0.9 0.16 1" mass="0.1"/>',
            0.028,
            0.045,
        ),
    )
}


class PutFruit(Task):
    """Shared logic; subclasses name the target fruit."""

    target_fruit: ClassVar[str]
    stages = ("reached", "grasped", "lifted", "over_plate", "placed")
    supported_modes = MODES
    episode_seconds = 20.0
    supports_swap = True

    def __init__(self, swap_targets: bool = False):
        super().__init__(swap_targets)
        self.fruit_names = [self.target_fruit] + [n for n in FRUITS if n != self.target_fruit]
        self._swap_step = -1

    def scene_xml(self) -> str:
        bodies = "".join(
            f'<body name="{name}" pos="{0.4 + 0.1 * i} 0.5 {FRUITS[name].rest_height}"'
            ' childclass="fruit">'
            f"<freejoint/>{FRUITS[name].geoms}</body>"
            for i, name in enumerate(self.fruit_names)
        )
        return f"""<mujoco>
          <default>
            <default class="fruit">
              <geom contype="1" conaffinity="3" condim="6" friction="1 0.01 0.002"/>
            </default>
          </default>
          <worldbody>
            <body name="plate" pos="0.4 -0.5 {PLATE_HALF_HEIGHT}" childclass="fruit">
              <freejoint/>
              <geom type="cylinder" size="{PLATE_RADIUS} {PLATE_HALF_HEIGHT}" rgba="0.95 0.95 0.92 1"
                mass="0.4" condim="3"/>
              <geom type="cylinder" size="{PLATE_RADIUS * 0.55} 0.0005" pos="0 0 {PLATE_HALF_HEIGHT}"
                rgba="0.55 0.7 0.9 1" contype="0" conaffinity="0" mass="0.001"/>
            </body>
            {bodies}
          </worldbody>
        </mujoco>"""

    def bind(self, model, data) -> None:
        super().bind(model, data)
        self.fruits = {name: FreeBody(model, data, name) for name in self.fruit_names}
        self.plate = FreeBody(model, data, "plate")
        self.target = self.fruits[self.target_fruit]

    def reset(self, rng: np.random.Generator) -> None:
        radii = [PLATE_RADIUS] + [FRUITS[name].radius for name in self.fruit_names]
        xy = sample_layout(rng, radii, WORKSPACE_X, WORKSPACE_Y, gap=0.03)
        self.plate.place(np.append(xy[0], PLATE_HALF_HEIGHT), yaw=0.0)
        for name, pos in zip(self.fruit_names, xy[1:], strict=True):
            self.fruits[name].place(
                np.append(pos, FRUITS[name].rest_height), yaw=rng.uniform(-np.pi, np.pi)
            )
        self.description = f"put the {self.target_fruit} into the plate"
        self._swap_step = (
            int(rng.integers(SWAP_STEPS[0], SWAP_STEPS[1] + 1)) if self.swap_targets else -1
        )
        self._swap_partner = str(rng.choice(self.fruit_names[1:]))
        self._reach_distance0 = max(np.linalg.norm(self.tcp_position() - self.grasp_point()), 1e-6)
        self._carry_distance0 = max(
            np.linalg.norm(self.target.position[:2] - self.plate.position[:2]), 1e-6
        )

    def before_step(self, step: int) -> None:
        if step == self._swap_step and not self.is_grasped(self.target.body_id):
            partner = self.fruits[self._swap_partner]
            target_xy, partner_xy = self.target.position[:2], partner.position[:2]
            self.target.place(np.append(partner_xy, FRUITS[self.target_fruit].rest_height))
            partner.place(np.append(target_xy, FRUITS[self._swap_partner].rest_height))

    def grasp_point(self, fruit: str | None = None) -> np.ndarray:
        """TCP position that grasps `fruit` (default: the target) where it is now."""
        body = self.target if fruit is None else self.fruits[fruit]
        return body.position - np.array([0.0, 0.0, GRASP_BELOW_CENTRE])

    def place_point(self, fruit: str) -> np.ndarray:
        """TCP position that sets `fruit` down resting in the middle of the plate."""
        rest = 2 * PLATE_HALF_HEIGHT + FRUITS[fruit].rest_height - GRASP_BELOW_CENTRE
        return np.append(self.plate.position[:2], rest)

    def _fruit_in_plate_xy(self) -> float:
        return float(np.linalg.norm(self.target.position[:2] - self.plate.position[:2]))

    def stage(self) -> int:
        rest = FRUITS[self.target_fruit].rest_height
        z = self.target.position[2]
        in_plate = self._fruit_in_plate_xy() < PLATE_RADIUS
        grasped = self.is_grasped(self.target.body_id)
        if in_plate and not grasped and z < 2 * PLATE_HALF_HEIGHT + rest + 0.01:
            return 5
        if in_plate and z > rest + LIFT_HEIGHT:
            return 4
        if grasped and z > rest + LIFT_HEIGHT:
            return 3
        if grasped:
            return 2
        if np.linalg.norm(self.tcp_position() - self.grasp_point()) < REACHED_DISTANCE:
            return 1
        return 0

    def stage_fraction(self) -> float:
        stage, rest = self.stage(), FRUITS[self.target_fruit].rest_height
        z = self.target.position[2]
        if stage == 0:
            return (
                1.0
                - np.linalg.norm(self.tcp_position() - self.grasp_point()) / self._reach_distance0
            )
        if stage == 2:
            return (z - rest) / LIFT_HEIGHT
        if stage == 3:
            return 1.0 - self._fruit_in_plate_xy() / self._carry_distance0
        if stage == 4:
            return 1.0 - (z - rest - 2 * PLATE_HALF_HEIGHT) / 0.15
        return 0.0

    def object_state(self) -> np.ndarray:
        return np.concatenate([self.fruits[n].pose for n in self.fruit_names] + [self.plate.pose])

    def keypoints(self) -> np.ndarray:
        return np.stack([self.grasp_point(), self.place_point(self.target_fruit)])


@register_task
class PutApple(PutFruit):
    name = "put_apple"
    target_fruit = "apple"


@register_task
class PutPear(PutFruit):
    name = "put_pear"
    target_fruit = "pear"
