"""Scripted expert for `put_apple` / `put_pear`: pick the named fruit, put it into the plate.

It reads the task's live grasp and place points (so it follows a mid-episode swap); for
`wrong_object` it carries a distractor drawn from the episode's rng into the plate instead.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sim_xarm7.experts.pick_place import PickPlaceExpert, PickTarget
from sim_xarm7.experts.registry import register_expert

if TYPE_CHECKING:
    from sim_xarm7.env import XArm7Env
    from sim_xarm7.tasks.put_fruit import PutFruit


@register_expert("put_apple", "put_pear")
def make_put_fruit_expert(env: XArm7Env, mode: str, rng: np.random.Generator) -> PickPlaceExpert:
    task: PutFruit = env.task

    def pick(fruit: str) -> PickTarget:
        return PickTarget(grasp=lambda: task.grasp_point(fruit), yaw=lambda: 0.0)

    wrong = str(rng.choice(task.fruit_names[1:]))
    carried = wrong if mode == "wrong_object" else task.target_fruit
    return PickPlaceExpert(
        env,
        mode,
        rng,
        target=pick(task.target_fruit),
        place=lambda: task.place_point(carried),
        wrong_target=pick(wrong),
    )
