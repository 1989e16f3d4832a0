"""Scripted expert for `select_card`: pick the named card up and hold it raised (no place goal);
`wrong_object` picks another card, drawn from the episode's rng."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sim_xarm7.experts.pick_place import PickPlaceExpert, PickTarget
from sim_xarm7.experts.registry import register_expert

if TYPE_CHECKING:
    from sim_xarm7.env import XArm7Env
    from sim_xarm7.tasks.base import FreeBody
    from sim_xarm7.tasks.select_card import SelectCard


@register_expert("select_card")
def make_select_card_expert(env: XArm7Env, mode: str, rng: np.random.Generator) -> PickPlaceExpert:
    task: SelectCard = env.task

    def pick(card: FreeBody) -> PickTarget:
        return PickTarget(grasp=lambda: task.grasp_point(card), yaw=lambda: task.grasp_yaw(card))

    others = [card for i, card in enumerate(task.cards) if i != task.target_index]
    wrong = others[int(rng.integers(len(others)))]
    return PickPlaceExpert(
        env, mode, rng, target=pick(task.target), place=None, wrong_target=pick(wrong)
    )
