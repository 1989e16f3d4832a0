"""Do SRPO's failure rewards rank failures? -> bench/results/online_failure_ranking.json.

Rolls the one-shot srpo_tokens checkpoint out at the online benchmark's temperature on the
demonstration's layout (groups of G, own sampling seeds), once per camera (same seeds, same
rollouts), then gives each group's failures srpo-online's reward (0.8 * sigmoid(z) of the
distance to the group's success clusters) under each encoder, and reports the Spearman
correlation of those rewards with the sim's ground-truth progress of the failures (the most
reached, and at the end), per group and on average.

    MUJOCO_GL=egl .venv/bin/python bench/bench_online_failure_ranking.py \
        --policy_path=outputs/bench_online/put_apple/one_shot/checkpoints/last/pretrained_model \
        --encoders='{"world_model_online": ["outputs/bench_online/put_apple/world_model_front", "front"]}'
"""

import shlex
import sys
from dataclasses import dataclass, field
from pathlib import Path

import draccus
import numpy as np
import torch

from srpo_lerobot.benchmarks.online import initial_layouts
from srpo_lerobot.eval.sim_pool import SimPool
from srpo_lerobot.rewards.srpo.encoders import make_encoder
from srpo_lerobot.rewards.srpo.encoders.pixel import PixelEncoderConfig
from srpo_lerobot.rewards.srpo.encoders.random_cnn import RandomCNNConfig
from srpo_lerobot.rewards.srpo.encoders.world_model import WorldModelConfig
from srpo_lerobot.rewards.srpo.metrics import spearman
from srpo_lerobot.rewards.srpo.trajectory_rewards import trajectory_rewards
from srpo_lerobot.rl.online.loop import env_image_size
from srpo_lerobot.rl.online.rollouts import RolloutPlan, collect_rollouts, load_policy
from srpo_lerobot.utils.atomic_files import write_json_atomically

WORK = "outputs/bench_online/put_apple"


@dataclass
class FailureRankingConfig:
    policy_path: Path = Path(f"{WORK}/one_shot/checkpoints/last/pretrained_model")
    task: str = "put_apple"
    seed: int = 0
    temperature: float = 0.4
    groups: int = 4
    group_size: int = 16
    # name -> [world-model checkpoint, camera]; plus an untrained CNN and the pixel baseline.
    encoders: dict[str, list[str]] = field(
        default_factory=lambda: {"world_model_online": [f"{WORK}/world_model_front", "front"]}
    )
    alpha: float = 0.8
    num_workers: int = 2
    output: Path = Path("bench/results/online_failure_ranking.json")


def encoder_configs(cfg: FailureRankingConfig) -> dict[str, tuple[object, str]]:
    configs = {
        name: (WorldModelConfig(path=path), camera) for name, (path, camera) in cfg.encoders.items()
    }
    configs["random_cnn"] = (RandomCNNConfig(), "front")
    configs["pixel"] = (PixelEncoderConfig(), "front")
    return configs


@draccus.wrap()
def main(cfg: FailureRankingConfig) -> None:
    torch.set_num_threads(1)
    layout = initial_layouts(cfg.task, cfg.seed, 1)[0]
    policy, preprocessor, postprocessor = load_policy(cfg.policy_path)
    image_size = env_image_size(policy.config, 96)
    plans = [
        RolloutPlan(0, group, sample, cfg.task, layout, 777 + 100 * group + sample)
        for group in range(cfg.groups)
        for sample in range(cfg.group_size)
    ]
    encoders = encoder_configs(cfg)
    videos = {}
    for camera in sorted({camera for _, camera in encoders.values()}):
        sim = SimPool(cfg.num_workers, image_size, None, camera)
        try:
            rollouts = collect_rollouts(
                plans, sim, policy, preprocessor, postprocessor, cfg.temperature, camera
            )
        finally:
            sim.close()
        videos[camera] = [r.video for r in rollouts]
    success = np.array([r.success for r in rollouts])
    truths = {
        "max_progress": np.array([r.max_progress for r in rollouts]),
        "final_progress": np.array([r.final_progress for r in rollouts]),
    }
    results = {}
    for name, (encoder_cfg, camera) in encoders.items():
        encoder = make_encoder(encoder_cfg, seed=cfg.seed)
        per_group = {truth: [] for truth in truths}
        for group in range(cfg.groups):
            members = np.arange(group * cfg.group_size, (group + 1) * cfg.group_size)
            embeddings = np.stack([encoder.clip_embedding(videos[camera][i]) for i in members])
            rewards = trajectory_rewards(
                embeddings, success[members], "srpo", cfg.alpha, encoder.metric
            ).rewards
            failed = ~success[members]
            for truth, values in truths.items():
                per_group[truth].append(spearman(rewards[failed], values[members][failed]))
        results[name] = {
            "camera": camera,
            **{f"spearman_{t}_by_group": v for t, v in per_group.items()},
            **{f"spearman_{t}_mean": float(np.nanmean(v)) for t, v in per_group.items()},
        }
        print(name, results[name], flush=True)
    failures = ~success
    write_json_atomically(
        cfg.output,
        {
            "task": cfg.task,
            "success_rate": float(success.mean()),
            "failure_max_progress": sorted(truths["max_progress"][failures].round(3).tolist()),
            "failure_final_progress_mean": float(truths["final_progress"][failures].mean()),
            "encoders": results,
            "command": "MUJOCO_GL=egl .venv/bin/python " + shlex.join(sys.argv),
        },
    )
    print(f"wrote {cfg.output}")


if __name__ == "__main__":
    main()
