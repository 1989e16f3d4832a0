"""`select_card`: pick up the named playing card among several visually distinct ones.

Cards are stiff 64 x 45 mm tiles (16 mm thick, like a card in a display case, so a parallel
gripper can take it from the table). Each has its own face colour and markings built from thin
visual geoms, distinct at 96 px; the instruction names one card, drawn per episode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim_xarm7.modes import MODES
from sim_xarm7.tasks.base import FreeBody, Task, register_task, sample_layout

WORKSPACE_X = (0.30, 0.56)
WORKSPACE_Y = (-0.26, 0.26)
CARD_HALF_SIZE = (0.032, 0.0225, 0.008)
CARD_FOOTPRINT = 0.06  # layout radius: half diagonal plus room for the open fingers
GRASP_HEIGHT = 0.004  # TCP above the table when grasping (pads cover the card's side)
REACHED_DISTANCE = 0.03
LIFT_HEIGHT = 0.03  # card this far up, grasped: "lifted"
RAISE_HEIGHT = 0.10  # card this far up, grasped: "raised" = success


def _mark(kind: str, size: str, pos: tuple[float, float], rgba: str, yaw: float = 0.0) -> str:
    """A flat visual marking on the card face (no collision, negligible mass)."""
    quat = f"{np.cos(yaw / 2):.6f} 0 0 {np.sin(yaw / 2):.6f}"
    return (
        f'<geom type="{kind}" size="{size}" pos="{pos[0]} {pos[1]} {CARD_HALF_SIZE[2]}" quat="{quat}"'
        f' rgba="{rgba}" contype="0" conaffinity="0" mass="0.0001"/>'
    )


BLACK, RED, GOLD = "0.05 0.05 0.05 1", "0.85 0.05 0.08 1", "0.95 0.75 0.1 1"


@dataclass(frozen=True)
class Card:
    """A card: its name as the instruction says it, face colour and face markings (MJCF)."""

    name: str
    face_rgba: str
    markings: str


CARDS = {
    card.name: card
    for card in (
        Card(
            "Joker",
            "0.55 0.2 0.75 1",
            _mark("box", "0.02 0.004 0.0006", (0, 0), GOLD, np.pi / 4)
            + _mark("box", "0.02 0.004 0.0006", (0, 0), GOLD, -np.pi / 4)
            + _mark("cylinder", "0.006 0.0007", (0.0, 0.0), RED),
        ),
        Card(
            "Jack of Spades",
            "0.55 0.75 0.95 1",
            _mark("box", "0.022 0.003 0.0006", (0.0, 0.008), BLACK)
            + _mark("cylinder", "0.007 0.0006", (0.0, -0.009), BLACK),
        ),
        Card(
            "King of Clubs",
            "0.5 0.85 0.45 1",
            _mark("box", "0.018 0.004 0.0006", (0.0, 0.01), GOLD)
            + "".join(
                _mark("cylinder", "0.005 0.0006", p, BLACK)
                for p in ((-0.008, -0.008), (0.008, -0.008), (0.0, 0.0))
            ),
        ),
        Card(
            "10 of Spades",
            "0.97 0.97 0.95 1",
            "".join(
                _mark("cylinder", "0.0035 0.0006", (x, y), BLACK)
                for x in (-0.02, -0.01, 0.0, 0.01, 0.02)
                for y in (-0.009, 0.009)
            ),
        ),
        Card(
            "Queen of Hearts",
            "1 0.75 0.8 1",
            _mark("cylinder", "0.007 0.0006", (0.0, -0.006), RED)
            + _mark("cylinder", "0.007 0.0006", (0.0, 0.006), RED)
            + _mark("box", "0.007 0.007 0.0006", (0.008, 0.0), RED, np.pi / 4),
        ),
    )
}


@register_task
class SelectCard(Task):
    name = "select_card"
    stages = ("reached", "grasped", "lifted", "raised")
    supported_modes = MODES
    episode_seconds = 15.0

    def scene_xml(self) -> str:
        hx, hy, hz = CARD_HALF_SIZE
        bodies = "".join(
            f'<body name="card{i}" pos="{0.3 + 0.1 * i} 0.6 {hz}">'
            f'<freejoint/><geom type="box" size="{hx} {hy} {hz}" rgba="{card.face_rgba}" mass="0.03"'
            f' contype="1" conaffinity="3" condim="4" friction="1 0.01 0.001"/>{card.markings}</body>'
            for i, card in enumerate(CARDS.values())
        )
        return f"<mujoco><worldbody>{bodies}</worldbody></mujoco>"

    def bind(self, model, data) -> None:
        super().bind(model, data)
        self.card_names = list(CARDS)
        self.cards = [FreeBody(model, data, f"card{i}") for i in range(len(CARDS))]
        self.target_index = 0

    @property
    def target(self) -> FreeBody:
        return self.cards[self.target_index]

    def reset(self, rng: np.random.Generator) -> None:
        xy = sample_layout(
            rng, [CARD_FOOTPRINT] * len(self.cards), WORKSPACE_X, WORKSPACE_Y, gap=0.02
        )
        for card, pos in zip(self.cards, xy, strict=True):
            card.place(np.append(pos, CARD_HALF_SIZE[2]), yaw=rng.uniform(-np.pi / 3, np.pi / 3))
        self.target_index = int(rng.integers(len(self.cards)))
        self.description = f"pick up the {self.card_names[self.target_index]}"
        self._reach_distance0 = max(
            np.linalg.norm(self.tcp_position() - self.grasp_point(self.target)), 1e-6
        )

    @staticmethod
    def grasp_point(card: FreeBody) -> np.ndarray:
        return np.append(card.position[:2], GRASP_HEIGHT)

    @staticmethod
    def grasp_yaw(card: FreeBody) -> float:
        """Close across the card's short side; the yaw folded into [-pi/2, pi/2)."""
        return float((card.yaw + np.pi / 2) % np.pi - np.pi / 2)

    def _height(self) -> float:
        return float(self.target.position[2] - CARD_HALF_SIZE[2])

    def stage(self) -> int:
        grasped = self.is_grasped(self.target.body_id)
        if grasped and self._height() > RAISE_HEIGHT:
            return 4
        if grasped and self._height() > LIFT_HEIGHT:
            return 3
        if grasped:
            return 2
        if np.linalg.norm(self.tcp_position() - self.grasp_point(self.target)) < REACHED_DISTANCE:
            return 1
        return 0

    def stage_fraction(self) -> float:
        stage = self.stage()
        if stage == 0:
            return (
                1.0
                - np.linalg.norm(self.tcp_position() - self.grasp_point(self.target))
                / self._reach_distance0
            )
        if stage == 2:
            return self._height() / LIFT_HEIGHT
        if stage == 3:
            return (self._height() - LIFT_HEIGHT) / (RAISE_HEIGHT - LIFT_HEIGHT)
        return 0.0

    def object_state(self) -> np.ndarray:
        order = [self.target_index] + [i for i in range(len(self.cards)) if i != self.target_index]
        return np.concatenate([self.cards[i].pose for i in order])

    def keypoints(self) -> np.ndarray:
        """The grasp point and a point 3 cm from it along the grasp yaw (the card's orientation)."""
        grasp, yaw = self.grasp_point(self.target), self.grasp_yaw(self.target)
        return np.stack([grasp, grasp + 0.03 * np.array([np.cos(yaw), np.sin(yaw), 0.0])])
