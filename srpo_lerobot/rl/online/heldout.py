"""The layouts of srpo-online: the training pool a round's groups start from, and a disjoint
held-out pool the current policy is measured on (generalisation, not the training layouts).

Both pools are drawn from seeded generators in separate domains; the held-out draw skips every
training layout and the two are checked disjoint before any rollout, so a held-out success is
never a layout the policy trained on.
"""

from __future__ import annotations

import time

import numpy as np

from srpo_lerobot.eval.sim_pool import SimPool
from srpo_lerobot.rl.online.configuration import OnlineConfig
from srpo_lerobot.rl.online.rollouts import RolloutPlan, collect_rollouts

TRAINING_DOMAIN = 0x5EED
HELDOUT_DOMAIN = 0x4E1D


def initial_state_pool(seed: int, task_index: int, size: int) -> list[int]:
    """The env seeds (initial layouts) a task's groups start from."""
    rng = np.random.default_rng([seed, task_index, TRAINING_DOMAIN])
    return [int(s) for s in rng.integers(0, 2**31 - 1, size=size)]


def training_pool(cfg: OnlineConfig, task_index: int) -> list[int]:
    """--env_seeds when given, else `initial_states` layouts drawn from --seed."""
    return list(cfg.env_seeds or initial_state_pool(cfg.seed, task_index, cfg.initial_states))


def heldout_pool(seed: int, task_index: int, size: int, exclude: list[int]) -> list[int]:
    """`size` distinct env seeds drawn in their own domain, none of them in `exclude`."""
    rng = np.random.default_rng([seed, task_index, HELDOUT_DOMAIN])
    excluded, pool = set(exclude), []
    while len(pool) < size:
        layout = int(rng.integers(0, 2**31 - 1))
        if layout not in excluded and layout not in pool:
            pool.append(layout)
    return pool


def check_disjoint(training: list[int], heldout: list[int], task: str) -> None:
    """Refuse held-out layouts that the policy trains on."""
    shared = sorted(set(training) & set(heldout))
    if shared:
        raise ValueError(
            f"{task}: held-out layouts {shared[:5]} are also training layouts; the held-out "
            "measurement must use layouts never rolled out in training (change --heldout_seed "
            "or --env_seeds)"
        )


def heldout_pools(cfg: OnlineConfig, tasks: tuple[str, ...]) -> dict[str, list[int]]:
    """Each task's held-out layouts (--heldout_layouts of them, from --heldout_seed or --seed)."""
    seed = cfg.seed if cfg.heldout_seed is None else cfg.heldout_seed
    pools = {}
    for task_index, task in enumerate(tasks):
        training = training_pool(cfg, task_index)
        pools[task] = heldout_pool(seed, task_index, cfg.heldout_layouts, training)
        check_disjoint(training, pools[task], task)
    return pools


def is_evaluated(cfg: OnlineConfig, round_index: int) -> bool:
    """Held-out rounds: round 0 (the starting policy) and every --eval_every rounds after."""
    return cfg.eval_every > 0 and round_index % cfg.eval_every == 0


def heldout_plans(cfg: OnlineConfig, pools: dict[str, list[int]], round_index: int):
    """One rollout per held-out layout, its sampling seed from (--seed, round, layout)."""
    plans = []
    for task, layouts in pools.items():
        for slot, layout in enumerate(layouts):
            sample_seed = int(
                np.random.default_rng([cfg.seed, round_index, HELDOUT_DOMAIN, slot]).integers(2**31)
            )
            plans.append(RolloutPlan(round_index, slot, 0, task, layout, sample_seed))
    return plans


def evaluate_heldout(
    cfg: OnlineConfig,
    pools: dict[str, list[int]],
    round_index: int,
    sim: SimPool,
    policy,
    preprocessor,
    postprocessor,
) -> dict:
    """Success of the current policy on the held-out layouts, overall and per task."""
    began = time.perf_counter()
    plans = heldout_plans(cfg, pools, round_index)
    rollouts = collect_rollouts(
        plans, sim, policy, preprocessor, postprocessor, cfg.heldout_temperature, cfg.video_camera
    )
    by_task = {
        task: float(np.mean([r.success for r in rollouts if r.plan.task == task])) for task in pools
    }
    return {
        "heldout_success": float(np.mean([r.success for r in rollouts])),
        "heldout_success_by_task": by_task,
        "heldout_rollouts": len(rollouts),
        "heldout_s": time.perf_counter() - began,
    }
