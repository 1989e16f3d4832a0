"""One-shot policy success by sampling temperature -> bench/results/online_temperature.json.

Why the online benchmark samples at its temperature: rolls the one-shot srpo_tokens checkpoint
out greedily (once per layout: greedy is deterministic) and at each temperature (R rollouts per
layout, own sampling seeds) on the demonstration's layout and on unseen layouts, the same
layouts as srpo-bench online's pool (`initial_layouts`).

    MUJOCO_GL=egl .venv/bin/python bench/bench_online_temperature.py \
        --policy_path=outputs/bench_online/put_apple/one_shot/checkpoints/last/pretrained_model
"""

import shlex
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import draccus
import numpy as np
import torch

from srpo_lerobot.benchmarks.online import initial_layouts
from srpo_lerobot.eval.sim_pool import SimPool
from srpo_lerobot.rl.online.loop import env_image_size
from srpo_lerobot.rl.online.rollouts import RolloutPlan, collect_rollouts, load_policy
from srpo_lerobot.utils.atomic_files import write_json_atomically


@dataclass
class TemperatureBenchConfig:
    policy_path: Path = Path(
        "outputs/bench_online/put_apple/one_shot/checkpoints/last/pretrained_model"
    )
    task: str = "put_apple"
    # The seed srpo-bench online was run with (it fixes the demonstration's layout).
    seed: int = 0
    temperatures: list[float] = field(default_factory=lambda: [0.0, 0.2, 0.4, 0.7, 1.0, 1.6])
    rollouts_per_layout: int = 16
    # Layouts: the demonstration's, then (layouts - 1) unseen ones.
    layouts: int = 8
    num_workers: int = 2
    output: Path = Path("bench/results/online_temperature.json")


@draccus.wrap()
def main(cfg: TemperatureBenchConfig) -> None:
    layouts = initial_layouts(cfg.task, cfg.seed, cfg.layouts)
    torch.set_num_threads(1)
    policy, preprocessor, postprocessor = load_policy(cfg.policy_path)
    sim = SimPool(cfg.num_workers, env_image_size(policy.config, 96), None, "front")
    results = {}
    try:
        for temperature in cfg.temperatures:
            repeats = 1 if temperature == 0 else cfg.rollouts_per_layout
            plans = [
                RolloutPlan(0, group, sample, cfg.task, layout, 1000 * group + sample)
                for group, layout in enumerate(layouts)
                for sample in range(repeats)
            ]
            began = time.perf_counter()
            rollouts = collect_rollouts(
                plans, sim, policy, preprocessor, postprocessor, temperature
            )
            success = np.array([r.success for r in rollouts]).reshape(len(layouts), repeats)
            results[str(temperature)] = {
                "rollouts_per_layout": repeats,
                "demonstration_layout_success": float(success[0].mean()),
                "unseen_layouts_success": float(success[1:].mean()),
                "success_by_layout": success.mean(axis=1).tolist(),
                "wall_time_s": time.perf_counter() - began,
            }
            print(temperature, results[str(temperature)], flush=True)
    finally:
        sim.close()
    write_json_atomically(
        cfg.output,
        {
            "task": cfg.task,
            "policy_path": str(cfg.policy_path),
            "layouts": layouts,
            "by_temperature": results,
            "command": "MUJOCO_GL=egl .venv/bin/python " + shlex.join(sys.argv),
        },
    )
    print(f"wrote {cfg.output}")


if __name__ == "__main__":
    main()
