"""The library behind srpo-retrain (usage and flags: `srpo_lerobot/scripts/retrain.py`): one
offline retraining round: merge new episodes, re-score, continue training, evaluate."""

from __future__ import annotations

import json
import logging
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from lerobot.common.train_utils import load_training_step
from lerobot.configs.train import TRAIN_CONFIG_NAME
from lerobot.utils.constants import (
    CHECKPOINTS_DIR,
    LAST_CHECKPOINT_LINK,
    PRETRAINED_MODEL_DIR,
    TRAINING_STATE_DIR,
)

from srpo_lerobot.datasets.episodes import DatasetConfig
from srpo_lerobot.datasets.merge import dataset_summary, merge
from srpo_lerobot.datasets.progress_file import PROGRESS_FILENAME
from srpo_lerobot.eval.evaluate import (
    EVAL_INFO_FILENAME,
    PolicyPathConfig,
    SRPOEvalConfig,
    checkpoint_path,
    evaluate,
)
from srpo_lerobot.eval.evaluate import validate as validate_eval
from srpo_lerobot.rewards.srpo.advantages import AdvantageConfig
from srpo_lerobot.rewards.srpo.clusters import ClusterConfig
from srpo_lerobot.rewards.srpo.encoders import EncoderConfig
from srpo_lerobot.rewards.srpo.encoders.world_model import WorldModelConfig
from srpo_lerobot.rewards.srpo.progress_methods import ProgressConfig
from srpo_lerobot.rewards.srpo.scoring import ScoreConfig, score_dataset, write_outputs
from srpo_lerobot.scripts.train import main as train_main
from srpo_lerobot.utils.atomic_files import write_json_atomically
from srpo_lerobot.utils.stages import Stage, StageRunner, describe

logger = logging.getLogger(__name__)

HISTORY_FILENAME = "retrain_history.json"


@dataclass
class RetrainDatasetConfig:
    # First call only: the training set the starting checkpoint was trained on.
    root: Path | None = None


@dataclass
class RetrainScoreConfig:
    """srpo-score settings for every round (its dataset is each round's merged set)."""

    encoder: EncoderConfig = field(default_factory=WorldModelConfig)
    progress: ProgressConfig = field(default_factory=ProgressConfig)
    clusters: ClusterConfig = field(default_factory=ClusterConfig)
    advantage: AdvantageConfig = field(default_factory=AdvantageConfig)
    # Camera whose video is encoded.
    camera: str = "observation.images.front"
    keep_cache: bool = False


@dataclass
class RetrainEvalConfig:
    """srpo-eval of every round's checkpoint (same seeds every round, so rounds are paired)."""

    task: str = "put_apple"
    num_episodes: int = 20
    num_workers: int = 2
    num_videos: int = 2
    # Step limit per episode; None keeps the task's own limit.
    episode_length: int | None = None


@dataclass
class SRPORetrainConfig:
    """One retraining round; the first call on an output_dir also names where training began."""

    # Holds retrain_history.json and one round_XXX/ folder per round.
    output_dir: Path | None = None
    # LeRobotDataset folders to append in this round (same features, fps and robot as the set).
    new_episodes: list[Path] = field(default_factory=list)
    dataset: RetrainDatasetConfig = field(default_factory=RetrainDatasetConfig)
    # First call only: the srpo-train checkpoint to continue (OUT/checkpoints/last/pretrained_model).
    policy: PolicyPathConfig = field(default_factory=PolicyPathConfig)
    # Training steps added per round.
    steps: int = 1000
    # Seeds scoring, training and evaluation.
    seed: int = 0
    # Extra srpo-train flags for every round, e.g. [--batch_size=32,--num_workers=2].
    train_args: list[str] = field(default_factory=list)
    score: RetrainScoreConfig = field(default_factory=RetrainScoreConfig)
    eval: RetrainEvalConfig = field(default_factory=RetrainEvalConfig)


def srpo_train_checkpoint(path: Path | None) -> Path:
    """A pretrained_model folder srpo-train can resume (its train config and training state)."""
    path = checkpoint_path(path)
    missing = [
        str(p)
        for p in (path / TRAIN_CONFIG_NAME, path.parent / TRAINING_STATE_DIR)
        if not p.exists()
    ]
    if missing:
        raise FileNotFoundError(
            f"{path} cannot be resumed: {', '.join(missing)} missing. Pass the "
            f"{CHECKPOINTS_DIR}/{LAST_CHECKPOINT_LINK}/{PRETRAINED_MODEL_DIR} folder of an "
            "srpo-train run (lerobot-train checkpoints of a plain save_pretrained lack the state)"
        )
    return path


def training_step(checkpoint: Path) -> int:
    return load_training_step(checkpoint.parent / TRAINING_STATE_DIR)


def read_history(output_dir: Path) -> list[dict[str, Any]]:
    path = output_dir / HISTORY_FILENAME
    return json.loads(path.read_text())["rounds"] if path.is_file() else []


def write_history(output_dir: Path, rounds: list[dict[str, Any]]) -> None:
    write_json_atomically(output_dir / HISTORY_FILENAME, {"rounds": rounds})


def eval_config(
    cfg: SRPORetrainConfig, checkpoint: Path | None, output_dir: Path
) -> SRPOEvalConfig:
    return SRPOEvalConfig(
        policy=PolicyPathConfig(path=checkpoint, device=cfg.policy.device),
        task=cfg.eval.task,
        num_episodes=cfg.eval.num_episodes,
        seed=cfg.seed,
        output_dir=output_dir,
        num_workers=cfg.eval.num_workers,
        num_videos=cfg.eval.num_videos,
        episode_length=cfg.eval.episode_length,
    )


def run_eval(
    cfg: SRPORetrainConfig, checkpoint: Path, output_dir: Path, runner: StageRunner, upstream=()
) -> dict[str, Any]:
    """srpo-eval of `checkpoint` into `output_dir` (a stage: reused when nothing it reads changed)."""
    eval_cfg = eval_config(cfg, checkpoint, output_dir)
    stage = Stage(
        "eval",
        describe("srpo-eval", config=asdict(eval_cfg)),
        output_dir / EVAL_INFO_FILENAME,
        upstream=list(upstream),
        clear=output_dir,
    )
    runner.run(stage, lambda _: evaluate(eval_cfg))
    return json.loads((output_dir / EVAL_INFO_FILENAME).read_text())


def history_row(
    round_index: int,
    dataset: Path,
    sources: list[str],
    checkpoint: Path,
    eval_dir: Path,
    eval_info: dict[str, Any],
) -> dict[str, Any]:
    agg = eval_info["aggregated"]
    summary = dataset_summary(dataset)
    return {
        "round": round_index,
        "dataset": summary,
        "episodes_added": sum(dataset_summary(Path(s))["episodes"] for s in sources),
        "sources": sources,
        "checkpoint": str(checkpoint),
        "train_step": training_step(checkpoint),
        "eval": {
            "task": eval_info["task"],
            "num_episodes": agg["num_episodes"],
            "successes": agg["successes"],
            "success_rate": agg["success_rate"],
            "success_rate_ci95": agg["success_rate_ci95"],
            "mean_final_progress": agg["mean_final_progress"],
            "eval_info": str(eval_dir / EVAL_INFO_FILENAME),
        },
    }


def score_config(cfg: SRPORetrainConfig, dataset: Path | None) -> ScoreConfig:
    return ScoreConfig(
        dataset=DatasetConfig(root=dataset, camera=cfg.score.camera),
        encoder=cfg.score.encoder,
        progress=cfg.score.progress,
        clusters=cfg.score.clusters,
        advantage=cfg.score.advantage,
        seed=cfg.seed,
        keep_cache=cfg.score.keep_cache,
    )


def score(cfg: SRPORetrainConfig, dataset: Path, runner: StageRunner) -> None:
    """srpo-score of the merged set, references recomputed from all of its successes."""
    score_cfg = score_config(cfg, dataset)
    stage = Stage(
        "score",
        describe("srpo-score", config=asdict(score_cfg)),
        dataset / PROGRESS_FILENAME,
        upstream=["merge"],
    )
    runner.run(stage, lambda _: write_outputs(score_dataset(score_cfg), dataset))


def run_srpo_train(args: list[str]) -> None:
    """srpo-train's CLI in this process (LeRobot's config parser reads sys.argv itself)."""
    saved_argv = sys.argv
    sys.argv = ["srpo-train", *args]
    try:
        train_main()
    except (Exception, SystemExit) as error:  # any failure of the sub-tool ends the round
        raise RuntimeError(
            f"srpo-train {' '.join(args)} failed ({error}); fix the cause and rerun srpo-retrain "
            "with the same arguments to redo the round"
        ) from error
    finally:
        sys.argv = saved_argv


def training_episodes(previous: Path, previous_dataset: Path, dataset: Path) -> str:
    """The --dataset.episodes of the continued run: the episodes the previous run trained on
    (all, or its subset, which keeps its indices in the merged set) plus every appended one."""
    episodes = json.loads((previous / TRAIN_CONFIG_NAME).read_text())["dataset"]["episodes"]
    if episodes is None:
        return "null"
    start, stop = (dataset_summary(d)["episodes"] for d in (previous_dataset, dataset))
    return "[" + ",".join(map(str, [*episodes, *range(start, stop)])) + "]"


def exhausted_schedule(train_config: dict, step: int) -> str | None:
    """Why a continued run would barely learn: its cosine schedule already decayed to the floor
    (LeRobot keeps decay_lr after num_decay_steps, and a resumed run cannot restart it); else
    None."""
    scheduler = train_config.get("scheduler") or {}
    if scheduler.get("type") != "cosine_decay_with_warmup":
        return None
    decay_steps, floor, peak = (
        scheduler.get(k) for k in ("num_decay_steps", "decay_lr", "peak_lr")
    )
    if decay_steps is None or step < decay_steps or not peak:
        return None
    return (
        f"the previous run's cosine schedule ended at step {decay_steps} (it is at step {step}), "
        f"so every step of this round trains at decay_lr={floor:g}, {floor / peak:.1%} of the "
        f"peak {peak:g}: a resumed run cannot restart it (LeRobot fits num_decay_steps into the "
        "run's --steps). Retrain on the round's merged dataset with srpo-train (a fresh "
        "schedule), or start from a recipe with a constant learning rate"
    )


def train(
    cfg: SRPORetrainConfig,
    previous: Path,
    previous_dataset: Path,
    dataset: Path,
    output_dir: Path,
    runner: StageRunner,
) -> Path:
    """Continue the srpo-train run of `previous` on `dataset` for `cfg.steps` more steps."""
    target_step = training_step(previous) + cfg.steps
    train_config = json.loads((previous / TRAIN_CONFIG_NAME).read_text())
    warning = exhausted_schedule(train_config, training_step(previous))
    if warning:
        logger.warning("srpo-retrain: %s", warning)
    checkpoint = output_dir / CHECKPOINTS_DIR / LAST_CHECKPOINT_LINK / PRETRAINED_MODEL_DIR
    args = [
        f"--config_path={previous / TRAIN_CONFIG_NAME}",
        "--resume=true",
        f"--dataset.root={dataset}",
        f"--dataset.repo_id=local/{dataset.parent.name}",
        f"--dataset.episodes={training_episodes(previous, previous_dataset, dataset)}",
        f"--progress_path={dataset / PROGRESS_FILENAME}",
        f"--steps={target_step}",
        f"--output_dir={output_dir}",
        f"--seed={cfg.seed}",
        *cfg.train_args,
    ]
    stage = Stage("train", ["srpo-train", *args], checkpoint, upstream=["score"], clear=output_dir)
    runner.run(stage, lambda argv: run_srpo_train(argv[1:]))
    return checkpoint


def start(cfg: SRPORetrainConfig) -> list[dict[str, Any]]:
    """The history so far; on the first call, round 0 (the starting checkpoint's eval)."""
    rounds = read_history(cfg.output_dir)
    if rounds:
        first = rounds[0]
        given = {"--dataset.root": cfg.dataset.root, "--policy.path": cfg.policy.path}
        stored = {"--dataset.root": first["dataset"]["root"], "--policy.path": first["checkpoint"]}
        for flag, value in given.items():
            if value is not None and Path(value).resolve() != Path(stored[flag]).resolve():
                raise ValueError(
                    f"{cfg.output_dir} started from {flag}={stored[flag]}, not {value}; omit "
                    f"{flag} to continue it, or choose a new --output_dir"
                )
        return rounds
    if cfg.dataset.root is None or cfg.policy.path is None:
        raise ValueError(
            f"{cfg.output_dir} has no {HISTORY_FILENAME} yet: the first call needs --dataset.root "
            "(the training set) and --policy.path (its srpo-train checkpoint)"
        )
    dataset, checkpoint = Path(cfg.dataset.root).resolve(), srpo_train_checkpoint(cfg.policy.path)
    eval_dir = cfg.output_dir / "round_000" / "eval"
    runner = StageRunner(cfg.output_dir / "round_000" / ".stages")
    info = run_eval(cfg, checkpoint, eval_dir, runner)
    rounds = [history_row(0, dataset, [], checkpoint.resolve(), eval_dir, info)]
    write_history(cfg.output_dir, rounds)
    return rounds


def validate(cfg: SRPORetrainConfig) -> list[Path]:
    """Reject bad input before any work; returns the new episodes' roots."""
    if cfg.output_dir is None:
        raise ValueError("--output_dir is required (the folder of the retraining history)")
    if not cfg.new_episodes:
        raise ValueError("--new_episodes is empty; pass the LeRobotDataset folder(s) to append")
    if cfg.steps < 1:
        raise ValueError(f"--steps must be >= 1, got {cfg.steps}")
    score_config(cfg, None).validate()
    validate_eval(eval_config(cfg, None, Path(cfg.output_dir)))
    sources = [Path(s).resolve() for s in cfg.new_episodes]
    for flag, root in [("--dataset.root", cfg.dataset.root)] + [
        ("--new_episodes", s) for s in sources
    ]:
        if root is not None and not (Path(root) / "meta" / "info.json").is_file():
            raise FileNotFoundError(
                f"{flag}: {root} is not a LeRobotDataset (no meta/info.json); pass folders "
                "written by srpo-record or srpo-eval --record_root"
            )
    return sources


def stage_line(round_index: int, number: int, name: str, what: str) -> None:
    logger.info("round %d [%d/4 %s] %s", round_index, number, name, what)


def retrain(cfg: SRPORetrainConfig) -> list[dict[str, Any]]:
    """Run one round on `cfg.new_episodes`; returns the whole history."""
    sources = validate(cfg)
    cfg.output_dir = Path(cfg.output_dir)
    cfg.output_dir.mkdir(parents=True, exist_ok=True)
    rounds = start(cfg)
    for row in rounds:
        again = sorted(set(map(str, sources)) & set(row["sources"]))
        if again:
            raise ValueError(
                f"{again} were already appended in round {row['round']}; pass only new episodes"
            )
    previous = rounds[-1]
    round_index = previous["round"] + 1
    round_dir = cfg.output_dir / f"round_{round_index:03d}"
    previous_dataset, previous_checkpoint = (
        Path(previous["dataset"]["root"]),
        Path(previous["checkpoint"]),
    )
    runner = StageRunner(round_dir / ".stages")
    dataset = round_dir / "dataset"
    inputs = [previous_dataset, *sources]
    merged = Stage(
        "merge", describe("merge", sources=inputs), dataset / "meta" / "info.json", clear=dataset
    )
    stage_line(round_index, 1, "merge", f"{len(inputs)} datasets -> {dataset}")
    runner.run(merged, lambda _: merge(inputs, dataset))
    new_successes = sum(dataset_summary(s)["successes"] or 0 for s in sources)
    if new_successes == 0:
        logger.warning(
            "round %d: the new episodes hold no success; their failures are scored against the "
            "%d successes the buffer already holds",
            round_index,
            dataset_summary(dataset)["successes"],
        )
    stage_line(round_index, 2, "score", str(dataset))
    score(cfg, dataset, runner)
    stage_line(round_index, 3, "train", f"{cfg.steps} more steps from {previous_checkpoint}")
    checkpoint = train(
        cfg, previous_checkpoint, previous_dataset, dataset, round_dir / "train", runner
    )
    eval_dir = round_dir / "eval"
    stage_line(round_index, 4, "eval", f"{cfg.eval.num_episodes} episodes of {cfg.eval.task}")
    eval_info = run_eval(cfg, checkpoint, eval_dir, runner, upstream=["train"])
    added = [str(s) for s in sources]
    rounds.append(
        history_row(round_index, dataset, added, checkpoint.resolve(), eval_dir, eval_info)
    )
    write_history(cfg.output_dir, rounds)
    return rounds
