"""Weighting benchmark -> bench/results/train_weightings.json.

Trains one policy recipe per sample weighting (awr, bc, filtered_bc, rabc) on a scored dataset
with srpo-train (same seed, same steps), then measures what each policy learned offline: its
per-sample training loss in eval mode (ACT: masked L1 of the action chunk, normalised units) on
the frames of successful and of failed episodes, plus the weights' effective sample size. A
weighting that follows the advantages should fit successes at least as well as bc and failures
worse. Closed-loop success rates are srpo-eval's job.

    MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python bench/bench_train_weightings.py \
        --dataset_root=DIR --steps=300 --seed=0
"""

import json
import shlex
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import draccus
import numpy as np
import torch
from lerobot.datasets import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.policies import PreTrainedPolicy, get_policy_class, make_pre_post_processors
from lerobot.utils.constants import CHECKPOINTS_DIR, LAST_CHECKPOINT_LINK, PRETRAINED_MODEL_DIR

from srpo_lerobot.datasets.frames import use_policy_frames_reader
from srpo_lerobot.datasets.progress_file import dataset_frames
from srpo_lerobot.training.per_sample_loss import PerSampleLossModel
from srpo_lerobot.training.weighting import (
    AWRConfig,
    RABCConfig,
    WeightingContext,
    effective_sample_size,
    get_weighting,
    success_episodes,
)
from srpo_lerobot.utils.atomic_files import write_json_atomically
from srpo_lerobot.utils.machine import device_description

REPO = Path(__file__).resolve().parents[1]


@dataclass
class BenchTrainConfig:
    dataset_root: Path | None = None
    recipe: Path = REPO / "policies" / "act_state_small.yaml"
    weightings: list[str] = field(default_factory=lambda: ["awr", "bc", "filtered_bc", "rabc"])
    steps: int = 300
    batch_size: int = 16
    seed: int = 0
    work_dir: Path = REPO / "outputs" / "bench_train_weightings"
    output: Path = REPO / "bench" / "results" / "train_weightings.json"


def train(cfg: BenchTrainConfig, weighting: str) -> Path:
    """srpo-train for one weighting; an interrupted run resumes, a finished one is reused."""
    out = cfg.work_dir / weighting
    args = [f"--output_dir={out}", f"--steps={cfg.steps}"]
    if (out / CHECKPOINTS_DIR / LAST_CHECKPOINT_LINK).exists():
        args.append("--resume=true")
    else:
        args += [
            f"--config_path={cfg.recipe}",
            f"--dataset.root={cfg.dataset_root}",
            f"--weighting={weighting}",
            f"--batch_size={cfg.batch_size}",
            f"--seed={cfg.seed}",
            "--log_freq=0",
        ]
    subprocess.run(
        [sys.executable, "-m", "srpo_lerobot.scripts.train", *args], check=True, cwd=REPO
    )
    return out / CHECKPOINTS_DIR / LAST_CHECKPOINT_LINK / PRETRAINED_MODEL_DIR


def load_policy(pretrained: Path) -> PreTrainedPolicy:
    policy_type = json.loads((pretrained / "config.json").read_text())["type"]
    return get_policy_class(policy_type).from_pretrained(pretrained).eval()


@torch.no_grad()
def per_frame_loss(
    policy: PreTrainedPolicy, pretrained: Path, dataset_root: Path, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """The policy's eval-mode per-sample loss on every frame, with each frame's episode."""
    preprocessor, _ = make_pre_post_processors(policy.config, pretrained_path=str(pretrained))
    meta = LeRobotDatasetMetadata("local/bench", root=dataset_root)
    dataset = LeRobotDataset(
        "local/bench",
        root=dataset_root,
        delta_timestamps=resolve_delta_timestamps(policy.config, meta),
        video_backend="pyav",
    )
    use_policy_frames_reader(dataset, policy.config)
    loader = torch.utils.data.DataLoader(dataset, batch_size=64, shuffle=False)
    model = PerSampleLossModel(policy)
    torch.manual_seed(seed)  # diffusion losses draw noise
    losses, episodes = [], []
    for batch in loader:
        episodes.append(batch["episode_index"].numpy())
        loss, _ = model(preprocessor(batch))
        losses.append(loss.numpy())
    return np.concatenate(losses), np.concatenate(episodes)


def weight_ess(cfg: BenchTrainConfig, weighting: str, chunk_size: int) -> float:
    """Effective sample size of the weighting over the frames it trains on, as a fraction."""
    meta = LeRobotDatasetMetadata("local/bench", root=cfg.dataset_root)
    weighter = get_weighting(weighting).make(
        WeightingContext(
            meta=meta,
            progress_path=cfg.dataset_root / "srpo_progress.parquet",
            chunk_size=chunk_size,
            device=torch.device("cpu"),
            awr=AWRConfig(),
            rabc=RABCConfig(),
        )
    )
    index, episode_index = dataset_frames(meta)
    if get_weighting(weighting).successes_only:
        index = index[np.isin(episode_index, success_episodes(meta))]
    weights, _ = weighter.compute_batch_weights({"index": torch.as_tensor(index)})
    return effective_sample_size(weights) / len(weights)


@draccus.wrap()
def main(cfg: BenchTrainConfig) -> None:
    if cfg.dataset_root is None:
        raise ValueError("--dataset_root=DIR is required: a dataset scored by srpo-score")
    meta = LeRobotDatasetMetadata("local/bench", root=cfg.dataset_root)
    success = dict(zip(meta.episodes["episode_index"], meta.episodes["success"], strict=True))
    num_success = sum(success.values())
    results = {}
    for weighting in cfg.weightings:
        pretrained = train(cfg, weighting)
        policy = load_policy(pretrained)
        losses, episodes = per_frame_loss(policy, pretrained, cfg.dataset_root, cfg.seed)
        on_success = np.array([success[e] for e in episodes])
        chunk_size = len(policy.config.action_delta_indices)
        results[weighting] = {
            "loss_on_success_frames": float(losses[on_success].mean()),
            "loss_on_failure_frames": float(losses[~on_success].mean()),
            "weight_ess_fraction": weight_ess(cfg, weighting, chunk_size),
        }
        print(weighting, results[weighting], flush=True)
        # Written after every weighting, so an interrupted benchmark keeps what it measured.
        write_json_atomically(
            cfg.output,
            {
                "command": shlex.join(sys.argv),
                "dataset_root": str(cfg.dataset_root),
                "episodes": {"success": num_success, "failure": len(success) - num_success},
                "frames": meta.total_frames,
                "recipe": str(cfg.recipe.relative_to(REPO)),
                "steps": cfg.steps,
                "batch_size": cfg.batch_size,
                "seed": cfg.seed,
                "machine": device_description("cpu"),
                "results": results,
            },
        )
    print(f"wrote {cfg.output}")


if __name__ == "__main__":
    main()
