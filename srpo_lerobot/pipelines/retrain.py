"""The library behind srpo-retrain (usage and flags: `srpo_lerobot/scripts/retrain.py`): one
offline retraining round: merge new episodes, re-score, train on from the last round, evaluate.
`run_round` is the round alone (srpo-bench retrain chains rounds of its own through it)."""

from __future__ import annotations

import json
import logging
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import draccus
import torch
from lerobot.common.train_utils import load_training_step
from lerobot.configs.train import TRAIN_CONFIG_NAME
from lerobot.datasets import LeRobotDatasetMetadata
from lerobot.optim.schedulers import LRSchedulerConfig
from lerobot.utils.constants import (
    CHECKPOINTS_DIR,
    LAST_CHECKPOINT_LINK,
    PRETRAINED_MODEL_DIR,
    TRAINING_STATE_DIR,
)

from srpo_lerobot.datasets.episodes import DatasetConfig, dataset_fingerprint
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
from srpo_lerobot.training.weighting import get_weighting
from srpo_lerobot.utils.atomic_files import write_json_atomically
from srpo_lerobot.utils.stages import Stage, StageRunner, describe

logger = logging.getLogger(__name__)

HISTORY_FILENAME = "retrain_history.json"
# A resumed round starting below this share of the optimizer's learning rate is warned about.
LOW_LR_FRACTION = 0.5
# Appended to a train stage's command when the runner continues an interrupted run.
RESUME_FLAG = "--resume=true"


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
    # Episode i uses env seed seed + i; None: --seed. Keep the new episodes' layouts away from it.
    seed: int | None = None


def previous_checkpoint(rounds: list[dict[str, Any]]) -> Path:
    return Path(rounds[-1]["checkpoint"])


def start_checkpoint(rounds: list[dict[str, Any]]) -> Path:
    return Path(rounds[0]["checkpoint"])


@dataclass(frozen=True)
class RoundInit:
    """Where a round's srpo-train run starts. `weights` picks the checkpoint a new run loads
    (fresh optimizer, and an LR schedule fitted to the round's --steps); None starts new weights
    with the starting run's settings (a full retraining on the buffer); `resume` continues the
    previous round's run instead (its optimizer state and schedule position)."""

    weights: Callable[[list[dict[str, Any]]], Path] | None
    what: str
    resume: bool = False


# --init: LeRobot refits a resumed run's schedule to its new --steps and keeps only its position
# (a cosine schedule jumps from its floor back to mid-way, or stays at the floor once the run is
# past num_decay_steps), so rounds fine-tune with a fresh schedule by default.
ROUND_INITS: dict[str, RoundInit] = {
    "finetune": RoundInit(previous_checkpoint, "the previous round's weights, fresh schedule"),
    "start": RoundInit(start_checkpoint, "the starting checkpoint's weights, fresh schedule"),
    "scratch": RoundInit(None, "new weights with the starting run's settings, fresh schedule"),
    "resume": RoundInit(None, "the previous round's run continued (optimizer and schedule)", True),
}


@dataclass
class SRPORetrainConfig:
    """One retraining round; the first call on an output_dir also names where training began."""

    # Holds retrain_history.json and one round_XXX/ folder per round.
    output_dir: Path | None = None
    # LeRobotDataset folders to append in this round (same features, fps and robot as the set).
    new_episodes: list[Path] = field(default_factory=list)
    dataset: RetrainDatasetConfig = field(default_factory=RetrainDatasetConfig)
    # First call only: the srpo-train checkpoint to start from (OUT/checkpoints/last/pretrained_model).
    policy: PolicyPathConfig = field(default_factory=PolicyPathConfig)
    # Training steps per round.
    steps: int = 1000
    # Where the round's training starts (ROUND_INITS): finetune (the previous round's weights,
    # fresh optimizer and LR schedule over --steps), start (the starting checkpoint's weights,
    # fresh schedule), scratch (new weights: a full retraining on the buffer with the starting
    # run's settings) or resume (continue the previous run: only for a constant learning rate).
    init: str = "finetune"
    # srpo-train --weighting of the round (training.weighting.WEIGHTINGS); None: the previous
    # round's. A weighting that reads no progress (bc, filtered_bc) skips srpo-score.
    weighting: str | None = None
    # Seeds scoring, training and (unless --eval.seed) evaluation.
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


def train_config_of(checkpoint: Path) -> dict[str, Any]:
    return json.loads((checkpoint / TRAIN_CONFIG_NAME).read_text())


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
        seed=cfg.seed if cfg.eval.seed is None else cfg.eval.seed,
        output_dir=output_dir,
        num_workers=cfg.eval.num_workers,
        num_videos=cfg.eval.num_videos,
        episode_length=cfg.eval.episode_length,
    )


def run_eval(
    cfg: SRPORetrainConfig,
    checkpoint: Path,
    output_dir: Path,
    runner: StageRunner,
    upstream: Sequence[str] = (),
    name: str = "eval",
) -> tuple[dict[str, Any], float]:
    """srpo-eval of `checkpoint` into `output_dir` (a stage: reused when nothing it reads
    changed); returns eval_info.json's content and the stage's wall time."""
    eval_cfg = eval_config(cfg, checkpoint, output_dir)
    stage = Stage(
        name,
        describe("srpo-eval", config=eval_cfg),
        output_dir / EVAL_INFO_FILENAME,
        upstream=list(upstream),
        clear=output_dir,
        runs_sim=True,
    )
    seconds = runner.run(stage, lambda _: evaluate(eval_cfg)).seconds
    return json.loads((output_dir / EVAL_INFO_FILENAME).read_text()), seconds


def history_row(
    round_index: int,
    dataset: Path,
    sources: list[str],
    checkpoint: Path,
    eval_dir: Path,
    eval_info: dict[str, Any],
    init: str | None = None,
    seconds: dict[str, float] | None = None,
) -> dict[str, Any]:
    agg = eval_info["aggregated"]
    summary = dataset_summary(dataset)
    added = [dataset_summary(Path(s)) for s in sources]
    return {
        "round": round_index,
        "dataset": summary,
        "episodes_added": sum(s["episodes"] for s in added),
        "successes_added": sum(s["successes"] or 0 for s in added),
        "sources": sources,
        "checkpoint": str(checkpoint),
        "train_step": training_step(checkpoint),
        "weighting": train_config_of(checkpoint).get("weighting"),
        "init": init,  # None: round 0, the starting checkpoint
        "seconds": seconds or {},
        "eval": {
            "task": eval_info["task"],
            "seed": eval_info["config"]["seed"],
            "num_episodes": agg["num_episodes"],
            "successes": agg["successes"],
            "success_rate": agg["success_rate"],
            "success_rate_ci95": agg["success_rate_ci95"],
            "mean_final_progress": agg["mean_final_progress"],
            "eval_info": str(eval_dir / EVAL_INFO_FILENAME),
        },
    }


def round_summary(row: dict[str, Any]) -> str:
    """The one line a finished round (or the start, round 0) is reported by."""
    low, high = row["eval"]["success_rate_ci95"]
    seconds = sum(row.get("seconds", {}).values())
    return (
        f"round {row['round']}: {row['dataset']['episodes']} episodes (+{row['episodes_added']}, "
        f"{row.get('successes_added', '?')} successes), {row.get('weighting', 'trained')} step "
        f"{row['train_step']}, "
        f"success {100 * row['eval']['success_rate']:.1f}% (95% CI {100 * low:.1f}-"
        f"{100 * high:.1f}%) over {row['eval']['num_episodes']} episodes, {seconds / 60:.1f} min"
    )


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


def score(
    cfg: SRPORetrainConfig,
    dataset: Path,
    runner: StageRunner,
    name: str = "score",
    upstream: Sequence[str] = ("merge",),
) -> float:
    """srpo-score of the merged set, references recomputed from all of its successes."""
    score_cfg = score_config(cfg, dataset)
    stage = Stage(
        name,
        describe("srpo-score", config=score_cfg),
        dataset / PROGRESS_FILENAME,
        upstream=list(upstream),
    )
    return runner.run(stage, lambda _: write_outputs(score_dataset(score_cfg), dataset)).seconds


def run_srpo_train(args: list[str]) -> None:
    """srpo-train's CLI in this process (LeRobot's config parser reads sys.argv itself)."""
    saved_argv = sys.argv
    sys.argv = ["srpo-train", *args]
    try:
        train_main()
    except (Exception, SystemExit) as error:  # any failure of the sub-tool ends the round
        raise RuntimeError(
            f"srpo-train {' '.join(args)} failed ({error}); fix the cause and rerun the same "
            "command to redo the round (finished stages are kept)"
        ) from error
    finally:
        sys.argv = saved_argv


def continued(args: list[str]) -> list[str]:
    """The srpo-train flags that continue an interrupted run from its own last checkpoint: the
    flags naming what it started from dropped (srpo-train then resumes its --output_dir)."""
    started_from = ("--config_path=", "--policy.path=", "--resume=")
    return [*(a for a in args if not a.startswith(started_from)), RESUME_FLAG]


def train_stage(
    name: str, args: list[str], output_dir: Path, upstream: Sequence[str] = ()
) -> Stage:
    """A stage running srpo-train with `args` into `output_dir` (done: its last checkpoint); an
    interrupted run of the same key continues from the last checkpoint it saved."""
    last = output_dir / CHECKPOINTS_DIR / LAST_CHECKPOINT_LINK
    return Stage(
        name,
        ["srpo-train", *args],
        last / PRETRAINED_MODEL_DIR,
        upstream=list(upstream),
        resume_argv=[RESUME_FLAG],
        partial=last,
        clear=output_dir,
    )


def run_train_stage(runner: StageRunner, stage: Stage) -> float:
    """Run a `train_stage` (continued() when the runner resumes it); returns its wall time."""

    def work(argv: list[str]) -> None:
        resumed = len(argv) > len(stage.command) and argv[-1] == RESUME_FLAG
        run_srpo_train(continued(argv[1:]) if resumed else argv[1:])

    return runner.run(stage, work).seconds


def training_episodes(previous: Path, previous_dataset: Path, dataset: Path) -> str:
    """The --dataset.episodes of the round's run: the episodes the previous run trained on
    (all, or its subset, which keeps its indices in the merged set) plus every appended one."""
    episodes = train_config_of(previous)["dataset"]["episodes"]
    if episodes is None:
        return "null"
    start, stop = (dataset_summary(d)["episodes"] for d in (previous_dataset, dataset))
    return "[" + ",".join(map(str, [*episodes, *range(start, stop)])) + "]"


def resumed_learning_rate(
    train_config: dict, step: int, target_step: int
) -> tuple[float, float] | None:
    """The share of the optimizer's learning rate a resumed run trains at, at its first and last
    step, from LeRobot's own scheduler: a resumed run rebuilds the schedule for the new --steps
    and restores only its position. None: no scheduler (a constant rate)."""
    scheduler = train_config.get("scheduler")
    if not scheduler:
        return None
    optimizer = torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=1.0)
    schedule = draccus.decode(LRSchedulerConfig, scheduler).build(optimizer, target_step)
    lr_at = schedule.lr_lambdas[0]
    return float(lr_at(step)), float(lr_at(target_step - 1))


def decayed_schedule(train_config: dict, step: int, target_step: int) -> str | None:
    """Why a resumed round would barely learn (its schedule starts it below LOW_LR_FRACTION of
    the learning rate, e.g. a cosine past its decay); else None."""
    shares = resumed_learning_rate(train_config, step, target_step)
    if shares is None or shares[0] >= LOW_LR_FRACTION:
        return None
    lr = (train_config.get("optimizer") or {}).get("lr")
    return (
        f"resuming at step {step} for --steps={target_step}, the run's "
        f"{train_config['scheduler']['type']} schedule trains from {shares[0]:.1%} to "
        f"{shares[1]:.1%} of its learning rate {lr:g} (LeRobot refits a resumed schedule to "
        "the new --steps and keeps only its position). --init=finetune (the default) starts "
        "each round with a fresh schedule"
    )


def resume_args(rounds: list[dict[str, Any]], steps: int) -> list[str]:
    """--init=resume: continue the previous run for `steps` more steps."""
    previous = previous_checkpoint(rounds)
    step = training_step(previous)
    warning = decayed_schedule(train_config_of(previous), step, step + steps)
    if warning:
        logger.warning("srpo-retrain: %s", warning)
    return [
        f"--config_path={previous / TRAIN_CONFIG_NAME}",
        "--resume=true",
        f"--steps={step + steps}",
    ]


def fresh_run_args(rounds: list[dict[str, Any]], weights: Path, steps: int) -> list[str]:
    """A new run with the previous run's settings, loading `weights`; a fresh optimizer and LR
    schedule over `steps` (normalisation from the merged set's stats, as lerobot-train)."""
    previous = previous_checkpoint(rounds)
    return [
        f"--config_path={previous / TRAIN_CONFIG_NAME}",
        f"--policy.path={weights}",
        "--resume=false",
        f"--steps={steps}",
    ]


def scratch_run_args(rounds: list[dict[str, Any]], steps: int) -> list[str]:
    """A new run with the starting run's settings and new weights (the starting checkpoint was
    trained from the recipe, so its config loads no weights), over `steps`."""
    start = start_checkpoint(rounds)
    loaded = train_config_of(start)["policy"].get("pretrained_path")
    if loaded:
        raise ValueError(
            f"--init=scratch retrains with the starting run's settings from new weights, but the "
            f"starting checkpoint {start} was itself trained from {loaded}; start the history from "
            "a checkpoint trained from a recipe, or use --init=start"
        )
    return [
        f"--config_path={start / TRAIN_CONFIG_NAME}",
        "--resume=false",
        f"--steps={steps}",
    ]


def round_weighting(cfg: SRPORetrainConfig, rounds: list[dict[str, Any]]) -> str:
    return cfg.weighting or train_config_of(previous_checkpoint(rounds))["weighting"]


def train(
    cfg: SRPORetrainConfig,
    rounds: list[dict[str, Any]],
    dataset: Path,
    output_dir: Path,
    runner: StageRunner,
    name: str = "train",
    upstream: Sequence[str] = ("score",),
) -> tuple[Path, float]:
    """The round's srpo-train run on `dataset` (where it starts: `cfg.init`); returns its
    checkpoint and wall time."""
    init = ROUND_INITS[cfg.init]
    previous = previous_checkpoint(rounds)
    if init.resume:
        start_args = resume_args(rounds, cfg.steps)
    elif init.weights is None:
        start_args = scratch_run_args(rounds, cfg.steps)
    else:
        start_args = fresh_run_args(rounds, init.weights(rounds), cfg.steps)
    args = [
        *start_args,
        f"--dataset.root={dataset}",
        f"--dataset.repo_id=local/{dataset.parent.name}",
        f"--dataset.episodes={training_episodes(previous, Path(rounds[-1]['dataset']['root']), dataset)}",
        f"--progress_path={dataset / PROGRESS_FILENAME}",
        f"--output_dir={output_dir}",
        f"--seed={cfg.seed}",
        *([f"--weighting={cfg.weighting}"] if cfg.weighting else []),
        *cfg.train_args,
    ]
    stage = train_stage(name, args, output_dir, upstream)
    return stage.done_file, run_train_stage(runner, stage)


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
    info, seconds = run_eval(cfg, checkpoint, eval_dir, runner)
    row = history_row(
        0, dataset, [], checkpoint.resolve(), eval_dir, info, seconds={"eval": seconds}
    )
    write_history(cfg.output_dir, [row])
    return [row]


def validate_round(cfg: SRPORetrainConfig) -> None:
    """The round settings srpo-retrain and srpo-bench retrain share, checked before any work."""
    if cfg.steps < 1:
        raise ValueError(f"--steps must be >= 1, got {cfg.steps}")
    if cfg.init not in ROUND_INITS:
        raise ValueError(f"--init={cfg.init!r} is unknown; choose from {', '.join(ROUND_INITS)}")
    if cfg.weighting is not None:
        get_weighting(cfg.weighting)
    score_config(cfg, None).validate()
    validate_eval(eval_config(cfg, None, Path(cfg.output_dir or ".")))


def validate(cfg: SRPORetrainConfig) -> list[Path]:
    """Reject bad input before any work; returns the new episodes' roots."""
    if cfg.output_dir is None:
        raise ValueError("--output_dir is required (the folder of the retraining history)")
    if not cfg.new_episodes:
        raise ValueError("--new_episodes is empty; pass the LeRobotDataset folder(s) to append")
    validate_round(cfg)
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


def fingerprint(root: Path) -> str:
    return dataset_fingerprint(LeRobotDatasetMetadata(f"local/{root.name}", root=root))


def run_round(
    cfg: SRPORetrainConfig,
    rounds: list[dict[str, Any]],
    sources: list[Path],
    round_dir: Path,
    runner: StageRunner,
    prefix: str = "",
    upstream: Sequence[str] = (),
) -> dict[str, Any]:
    """The round after `rounds` (the history so far) on the datasets `sources`: merge, score
    (when the round's weighting reads progress), train, evaluate. Its stages are named `prefix`
    + merge / score / train / eval in `runner`, the merge also keyed on the `upstream` stages
    (what made the sources and the previous round), so a chain of rounds in one runner is
    redone from the first changed input. Returns the round's history row."""
    previous = rounds[-1]
    round_index = previous["round"] + 1
    dataset = round_dir / "dataset"
    inputs = [Path(previous["dataset"]["root"]), *sources]
    seconds: dict[str, float] = {}
    merged = Stage(
        prefix + "merge",
        describe("merge", sources=inputs, fingerprints=[fingerprint(s) for s in inputs]),
        dataset / "meta" / "info.json",
        upstream=list(upstream),
        clear=dataset,
    )
    stage_line(round_index, 1, "merge", f"{len(inputs)} datasets -> {dataset}")
    seconds["merge"] = runner.run(merged, lambda _: merge(inputs, dataset)).seconds
    new_successes = sum(dataset_summary(s)["successes"] or 0 for s in sources)
    if new_successes == 0:
        logger.warning(
            "round %d: the new episodes hold no success; the round trains on anyway, its "
            "failures scored against the %d successes the buffer already holds",
            round_index,
            dataset_summary(dataset)["successes"] or 0,
        )
    weighting = round_weighting(cfg, rounds)
    trained_on = merged.name
    if get_weighting(weighting).reads_progress:
        stage_line(round_index, 2, "score", str(dataset))
        seconds["score"] = score(cfg, dataset, runner, prefix + "score", [merged.name])
        trained_on = prefix + "score"
    else:
        stage_line(round_index, 2, "score", f"skipped: --weighting={weighting} reads no progress")
    init = ROUND_INITS[cfg.init]
    stage_line(round_index, 3, "train", f"{weighting}, {cfg.steps} steps from {init.what}")
    checkpoint, seconds["train"] = train(
        cfg, rounds, dataset, round_dir / "train", runner, prefix + "train", [trained_on]
    )
    eval_dir = round_dir / "eval"
    stage_line(round_index, 4, "eval", f"{cfg.eval.num_episodes} episodes of {cfg.eval.task}")
    eval_info, seconds["eval"] = run_eval(
        cfg, checkpoint, eval_dir, runner, [prefix + "train"], prefix + "eval"
    )
    row = history_row(
        round_index,
        dataset,
        [str(s) for s in sources],
        checkpoint.resolve(),
        eval_dir,
        eval_info,
        init=cfg.init,
        seconds=seconds,
    )
    return row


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
    round_dir = cfg.output_dir / f"round_{rounds[-1]['round'] + 1:03d}"
    row = run_round(cfg, rounds, sources, round_dir, StageRunner(round_dir / ".stages"))
    rounds.append(row)
    write_history(cfg.output_dir, rounds)
    return rounds
