"""srpo-bench retrain: learning from experience. Do srpo-retrain rounds on the policy's own
rollouts beat iterated filtered BC?

    srpo-bench retrain --seed=0 [--tasks='[put_apple]'] [--rounds=3] [--rollouts_per_round=100]

Per task: (1) record `--demos` clean demonstrations (srpo-record, `--seed`); (2) per training
seed, train the recipe's state ACT on them by BC for `--start_steps` steps (the starting policy,
shared by every arm) and evaluate it on the held-out layouts (round 0). (3) Per arm (a weighting:
the project's default, filtered_bc, bc) and training seed, `--rounds` rounds, each one: roll the
arm's current policy out on `--rollouts_per_round` fresh layouts (srpo-eval --record_root; the
same layouts for every arm and seed in a round, never the evaluation's), then srpo-retrain's
round (`pipelines.retrain.run_round`): merge the rollouts into the arm's buffer (which starts as
the clean demonstrations), re-score it with srpo-score (arms whose weighting reads progress),
train `--round_steps` steps (`--round_init`: fine-tune the last checkpoint with a fresh schedule,
or retrain from the starting weights) and evaluate on the same `--eval_episodes` held-out layouts.
filtered_bc trains on the buffer's successes (srpo-train's weighting), the others on all of it.
Every stage is reused under the project's rule: the stages of one task form one chain, so a
changed flag redoes exactly the stages that read it, and an interrupted run continues.
Writes bench/results/retrain.{json,md,png}.
"""

import hashlib
import json
import logging
import os
import sys
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import draccus
import numpy as np
from lerobot.configs import parser

from sim_xarm7.recording import plan_episode
from sim_xarm7.tasks import TASKS
from srpo_lerobot.benchmarks.policy import final_stages, mean_steps_to_success
from srpo_lerobot.datasets.recording import RecordConfig, RecordDatasetConfig, record
from srpo_lerobot.eval.evaluate import (
    EVAL_INFO_FILENAME,
    PolicyPathConfig,
    SRPOEvalConfig,
    evaluate,
)
from srpo_lerobot.eval.statistics import wilson_interval
from srpo_lerobot.pipelines.retrain import (
    RetrainEvalConfig,
    RetrainScoreConfig,
    SRPORetrainConfig,
    history_row,
    round_summary,
    run_eval,
    run_round,
    run_train_stage,
    train_stage,
    validate_round,
    write_history,
)
from srpo_lerobot.training.weighting import DEFAULT_WEIGHTING, get_weighting
from srpo_lerobot.utils.atomic_files import write_json_atomically, write_text_atomically
from srpo_lerobot.utils.cli import configure_logging, stop_on_sigterm
from srpo_lerobot.utils.machine import device_description, recipe_torch_device
from srpo_lerobot.utils.paths import POLICY_RECIPES, repo_relative, without_repo_root
from srpo_lerobot.utils.stages import Stage, StageRunner, describe, file_digest
from srpo_lerobot.viz.plots import plot_retrain_rounds

logger = logging.getLogger(__name__)

CLEAN_MIX = {"clean": 1.0}  # the starting policy's demonstrations: the scripted expert, no flaws
START_WEIGHTING = "bc"  # the demonstrations are all successes: bc and filtered_bc agree


@dataclass
class RetrainBenchConfig:
    # Sim tasks (sim_xarm7.tasks.TASKS).
    tasks: list[str] = field(default_factory=lambda: ["put_apple"])
    # Weightings (training.weighting.WEIGHTINGS) compared over the same rounds, each with its own
    # buffer of its own policy's rollouts; the default arm is the project's DEFAULT_WEIGHTING.
    arms: list[str] = field(default_factory=lambda: [DEFAULT_WEIGHTING, "filtered_bc", "bc"])
    # Training seeds per arm; seed s also seeds the scoring of its rounds.
    train_seeds: list[int] = field(default_factory=lambda: [0, 1])
    # srpo-record's --seed for the clean demonstrations.
    seed: int = 0
    # Rounds after the start; 0 measures the starting policy alone (to choose --demos and
    # --start_steps).
    rounds: int = 3
    # Rollouts of the arm's current policy per round (each arm the same budget and layouts):
    # round r's episode i uses env seed rollout_seed + (r - 1) * rollouts_per_round + i.
    rollouts_per_round: int = 100
    # Round 1's first rollout env seed (clear of the evaluation's and the recipe's validation seeds).
    rollout_seed: int = 300_000
    # Exploring rollouts: srpo-eval's --action_noise (rad, smoothed noise on the joint targets)
    # while the rounds' rollouts are recorded; the held-out evaluations stay noise-free. 0: the
    # deterministic policy, which only succeeds again on layouts it already solves. Noisy rounds
    # are kept in their own folders (ARM_noiseSTD_seedS).
    rollout_noise: float = 0.0
    # Tries per layout (srpo-eval's --tries_per_layout): a round's rollouts_per_round episodes
    # cover rollouts_per_round / rollout_tries fresh layouts, each tried that many times with its
    # own noise, so a layout the policy fails can hold a success in the buffer. Needs
    # --rollout_noise; runs with tries are kept in their own folders (ARM_noiseSTD_triesK_seedS).
    rollout_tries: int = 1
    # Held-out evaluation of every round: env seeds eval_seed .. eval_seed + eval_episodes - 1,
    # the same for every round, arm and seed (srpo-bench policy's evaluation seeds); the rollouts'
    # seeds must stay clear of them.
    eval_episodes: int = 100
    # The first held-out env seed.
    eval_seed: int = 200_000
    # Clean demonstrations the starting policy is trained on, and its BC steps: measured on
    # put_apple, 25 demonstrations and 8,000 steps succeed on 35 percent of the held-out layouts
    # (the protocol's 30-50; 20 give 20, 30 give 58: docs/benchmarks/retrain.md).
    demos: int = 25
    # srpo-train --steps of the starting policy (BC on the demonstrations).
    start_steps: int = 8000
    # Training steps per round, and where a round's training starts (pipelines.retrain
    # ROUND_INITS): finetune (the last checkpoint, fresh optimizer and LR schedule), start (the
    # starting policy's weights, fresh schedule), scratch (new weights: the whole buffer trained
    # as the start was) or resume (continue the last run's schedule). Rounds other than the
    # default's are kept in their own folders (ARM_INIT_seedS).
    round_steps: int = 2000
    # finetune, start, scratch or resume (pipelines.retrain.ROUND_INITS).
    round_init: str = "finetune"
    # srpo-train recipe of the starting policy; the rounds keep its settings.
    policy_recipe: Path = POLICY_RECIPES / "act_state_bench.yaml"
    # srpo-score settings of every round, as srpo-retrain's --score.* flags without the prefix
    # (e.g. --encoder.type=random_cnn). The default scores chunk increments R_{t+10} - R_t,
    # matching the recipe's 10-action chunks (as srpo-bench policy).
    score_args: list[str] = field(default_factory=lambda: ["--advantage.horizon=10"])
    # Extra srpo-train flags for the starting policy and every round (not --steps: see above).
    train_args: list[str] = field(default_factory=list)
    # Extra srpo-train flags for the rounds only, after train_args (e.g.
    # --layout_balance.enable=true), so the rounds change and the start is reused; rounds with
    # them are kept in their own folders (ARM_..._rDIGEST, a digest of the flags).
    round_train_args: list[str] = field(default_factory=list)
    # Step limit of rollouts and evaluations; None keeps the task's own.
    episode_length: int | None = None
    # Videos saved per held-out evaluation.
    num_videos: int = 2
    # Stages (demonstrations, checkpoints, buffers, evaluations), one folder per task.
    work_dir: Path = Path("outputs/bench_retrain")
    # The result file; .md and .png beside it.
    output: Path = Path("bench/results/retrain.json")
    # Sim worker processes of the recording, rollouts and evaluations.
    num_workers: int = 2


def eval_seeds(cfg: RetrainBenchConfig) -> range:
    return range(cfg.eval_seed, cfg.eval_seed + cfg.eval_episodes)


def rollout_seeds(cfg: RetrainBenchConfig, round_index: int) -> range:
    """Round `round_index`'s fresh layouts (rounds count from 1), each tried rollout_tries times."""
    layouts = cfg.rollouts_per_round // cfg.rollout_tries
    first = cfg.rollout_seed + (round_index - 1) * layouts
    return range(first, first + layouts)


def demo_seeds(cfg: RetrainBenchConfig, task: str) -> list[int]:
    """The env seeds srpo-record draws for the demonstrations (from (seed, index) alone)."""
    return [plan_episode(i, (task,), CLEAN_MIX, cfg.seed).env_seed for i in range(cfg.demos)]


def seed_overlaps(cfg: RetrainBenchConfig) -> list[str]:
    """What, among the layouts trained on, is also a held-out evaluation layout."""
    held_out = eval_seeds(cfg)
    first, last = rollout_seeds(cfg, 1), rollout_seeds(cfg, max(1, cfg.rounds))
    problems = []
    if cfg.rounds and max(first.start, held_out.start) < min(last.stop, held_out.stop):
        problems.append(
            f"the rollouts' env seeds {first.start}-{last.stop - 1} (--rollout_seed, "
            f"--rollouts_per_round, --rounds) overlap the evaluation's {held_out.start}-"
            f"{held_out.stop - 1} (--eval_seed, --eval_episodes); move --rollout_seed to "
            f">= {held_out.stop} or <= {held_out.start - (last.stop - first.start)}"
        )
    for task in cfg.tasks:
        shared = sorted(set(demo_seeds(cfg, task)) & set(held_out))
        if shared:
            problems.append(
                f"{task}: demonstrations recorded with --seed={cfg.seed} use evaluation env "
                f"seeds {shared}; choose another --seed or --eval_seed"
            )
    return problems


def validate(cfg: RetrainBenchConfig) -> None:
    """Reject bad settings before any work (every stage would only fail later)."""
    unknown = sorted(set(cfg.tasks) - set(TASKS))
    if unknown:
        raise ValueError(f"--tasks: unknown {unknown}; choose from {', '.join(sorted(TASKS))}")
    for arm in cfg.arms:
        get_weighting(arm)
    lows = {"rounds": 0, "rollouts_per_round": 1, "eval_episodes": 1, "demos": 1,
            "start_steps": 1, "rollout_noise": 0, "rollout_tries": 1}  # fmt: skip
    for name, low in lows.items():
        if not getattr(cfg, name) >= low:  # NaN too (--rollout_noise)
            raise ValueError(f"--{name} must be >= {low}, got {getattr(cfg, name)}")
    if cfg.rollouts_per_round % cfg.rollout_tries:
        raise ValueError(
            f"--rollouts_per_round={cfg.rollouts_per_round} is not a multiple of "
            f"--rollout_tries={cfg.rollout_tries}; each layout gets the same number of tries"
        )
    if cfg.rollout_tries > 1 and not cfg.rollout_noise:
        raise ValueError(
            f"--rollout_tries={cfg.rollout_tries} needs --rollout_noise > 0 (e.g. 0.01): the "
            "deterministic policy would repeat the same rollout on every try"
        )
    if not cfg.train_seeds or not cfg.arms:
        raise ValueError("--train_seeds and --arms need at least one value each")
    if any(a.startswith("--steps=") for a in [*cfg.train_args, *cfg.round_train_args]):
        raise ValueError("--train_args: set the steps with --start_steps and --round_steps")
    validate_round(retrain_config(cfg, cfg.tasks[0], cfg.train_seeds[0], cfg.arms[0], cfg.work_dir))
    problems = seed_overlaps(cfg)
    if problems:
        raise ValueError("; ".join(problems))


def score_config(cfg: RetrainBenchConfig) -> RetrainScoreConfig:
    return draccus.parse(RetrainScoreConfig, args=cfg.score_args)


def retrain_config(
    cfg: RetrainBenchConfig, task: str, seed: int, arm: str | None, output_dir: Path
) -> SRPORetrainConfig:
    """srpo-retrain's settings for one arm and training seed (None: the start, evaluation only)."""
    return SRPORetrainConfig(
        output_dir=output_dir,
        steps=cfg.round_steps,
        init=cfg.round_init,
        weighting=arm,
        seed=seed,
        train_args=[*cfg.train_args, *(cfg.round_train_args if arm is not None else [])],
        score=score_config(cfg),
        eval=RetrainEvalConfig(
            task=task,
            num_episodes=cfg.eval_episodes,
            num_workers=cfg.num_workers,
            num_videos=cfg.num_videos,
            episode_length=cfg.episode_length,
            seed=cfg.eval_seed,
        ),
    )


def record_demos(cfg: RetrainBenchConfig, task: str, runner: StageRunner) -> tuple[Path, float]:
    """The clean demonstrations every arm's buffer starts from; returns (dataset, seconds)."""
    demos = runner.state_dir.parent / "demos"
    record_cfg = RecordConfig(
        task=task,
        num_episodes=cfg.demos,
        mix=dict(CLEAN_MIX),
        dataset=RecordDatasetConfig(root=demos, repo_id=f"local/{task}_demos"),
        seed=cfg.seed,
        num_workers=cfg.num_workers,
    )
    stage = Stage(
        "record",
        describe("srpo-record", config=record_cfg),
        demos / "meta" / "info.json",
        resume_argv=["--resume=true"],
        partial=demos / "meta" / "info.json",
        clear=demos,
        runs_sim=True,
    )

    def work(argv: list[str]) -> None:
        record(replace(record_cfg, resume=len(argv) > len(stage.command)))  # resume: continue

    return demos, runner.run(stage, work).seconds


def start_policy(
    cfg: RetrainBenchConfig, task: str, demos: Path, seed: int, runner: StageRunner
) -> dict[str, Any]:
    """BC on the demonstrations and its held-out evaluation: every arm's round 0."""
    folder = runner.state_dir.parent / f"start_seed{seed}"
    args = [
        f"--config_path={cfg.policy_recipe}",
        f"--dataset.root={demos}",
        f"--weighting={START_WEIGHTING}",
        f"--steps={cfg.start_steps}",
        f"--output_dir={folder / 'train'}",
        f"--seed={seed}",
        *cfg.train_args,
    ]
    train = train_stage(f"start_seed{seed}_train", args, folder / "train", upstream=["record"])
    logger.info(
        "%s seed %d: starting policy, %s %d steps", task, seed, START_WEIGHTING, cfg.start_steps
    )
    train_s = run_train_stage(runner, train)
    checkpoint = train.done_file
    eval_cfg = retrain_config(cfg, task, seed, None, folder)
    info, eval_s = run_eval(
        eval_cfg, checkpoint, folder / "eval", runner, [train.name], f"start_seed{seed}_eval"
    )
    seconds = {"train": train_s, "eval": eval_s}
    return history_row(0, demos, [], checkpoint.resolve(), folder / "eval", info, seconds=seconds)


def rollouts_eval_info(dataset: Path) -> Path:
    """srpo-eval's per-episode file of the rollouts recorded as `dataset` (collect_rollouts)."""
    return dataset.parent / "eval" / EVAL_INFO_FILENAME


def collect_rollouts(
    cfg: RetrainBenchConfig,
    task: str,
    checkpoint: Path,
    round_index: int,
    folder: Path,
    runner: StageRunner,
    name: str,
    upstream: list[str],
) -> tuple[Path, float]:
    """srpo-eval --record_root: the policy's own rollouts on the round's fresh layouts, as a
    LeRobotDataset (folder/dataset); returns it and the stage's seconds."""
    seeds = rollout_seeds(cfg, round_index)
    eval_cfg = SRPOEvalConfig(
        policy=PolicyPathConfig(path=checkpoint),
        task=task,
        num_episodes=cfg.rollouts_per_round,
        seed=seeds.start,
        tries_per_layout=cfg.rollout_tries,
        output_dir=folder / "eval",
        num_workers=cfg.num_workers,
        num_videos=0,
        episode_length=cfg.episode_length,
        record_root=folder / "dataset",
        action_noise=cfg.rollout_noise,
    )
    stage = Stage(
        name,
        describe("srpo-eval", config=eval_cfg),
        rollouts_eval_info(folder / "dataset"),  # written after the recording's last commit
        upstream=upstream,
        clear=folder,
        runs_sim=True,
    )
    logger.info(
        "round %d [%s] %d episodes of %s, env seeds %d-%d (%d tries each), from %s",
        round_index, name, cfg.rollouts_per_round, task, seeds.start, seeds.stop - 1,
        cfg.rollout_tries, checkpoint,
    )  # fmt: skip
    return folder / "dataset", runner.run(stage, lambda _: evaluate(eval_cfg)).seconds


def arm_folder(cfg: RetrainBenchConfig, arm: str) -> str:
    """The arm's folder (and stage names): rounds that start another way (--round_init),
    explore (--rollout_noise) or train with --round_train_args get their own, so such runs share
    the demonstrations and the start and overwrite no round of each other (another --round_steps
    redoes the rounds in place, as any changed flag)."""
    name = arm if cfg.round_init == RetrainBenchConfig.round_init else f"{arm}_{cfg.round_init}"
    name = f"{name}_noise{cfg.rollout_noise:g}" if cfg.rollout_noise else name
    name = f"{name}_tries{cfg.rollout_tries}" if cfg.rollout_tries > 1 else name
    if cfg.round_train_args:
        digest = hashlib.sha256("\n".join(cfg.round_train_args).encode()).hexdigest()[:8]
        name = f"{name}_r{digest}"
    return name


def arm_rounds(
    cfg: RetrainBenchConfig,
    task: str,
    arm: str,
    seed: int,
    start_row: dict[str, Any],
    runner: StageRunner,
) -> list[dict[str, Any]]:
    """One arm's rounds at one training seed, chained in `runner` (each round's rollouts read
    the previous round's checkpoint); also written as the arm's retrain_history.json (srpo-retrain's
    layout). Returns the history (round 0 = the start)."""
    arm_dir = runner.state_dir.parent / f"{arm_folder(cfg, arm)}_seed{seed}"
    retrain_cfg = retrain_config(cfg, task, seed, arm, arm_dir)
    rounds, previous = [start_row], f"start_seed{seed}_train"
    for r in range(1, cfg.rounds + 1):
        prefix = f"{arm_dir.name}_r{r}_"
        round_dir = arm_dir / f"round_{r:03d}"
        checkpoint = Path(rounds[-1]["checkpoint"])
        rollouts, rollout_s = collect_rollouts(
            cfg,
            task,
            checkpoint,
            r,
            round_dir / "rollouts",
            runner,
            prefix + "rollouts",
            [previous],
        )
        row = run_round(
            retrain_cfg, rounds, [rollouts], round_dir, runner, prefix, [prefix + "rollouts"]
        )
        row["seconds"] = {"rollouts": rollout_s, **row["seconds"]}
        rounds.append(row)
        write_history(arm_dir, rounds)
        previous = prefix + "train"
        logger.info("%s %s seed %d %s", task, arm, seed, round_summary(row))
    return rounds


def read_eval_info(path: Path | str) -> dict:
    return json.loads(Path(path).read_text())


def round_diagnostics(rounds: list[dict], heldout: list[dict]) -> dict[str, list]:
    """Why one seed's rounds rise or fall, from its rounds' histories and held-out eval_info files
    (`heldout`, one per round): where its held-out failures end, how many of the start's solved
    held-out layouts each round still solves, and what each round's rollouts added (layouts
    holding a success, the successes' mean length against the demonstrations')."""
    solved = [{e["seed"] for e in info["per_episode"] if e["success"]} for info in heldout]
    out: dict[str, list] = {
        "heldout_failure_stages_by_round": [
            final_stages({"per_episode": [e for e in info["per_episode"] if not e["success"]]})
            for info in heldout
        ],
        "start_layouts_still_solved_by_round": [len(s & solved[0]) for s in solved],
        "rollout_layouts_with_success_by_round": [None],
        "rollout_success_steps_by_round": [None],
    }
    for row in rounds[1:]:
        rollouts = [
            e
            for src in row["sources"]
            for e in read_eval_info(rollouts_eval_info(Path(src)))["per_episode"]
        ]
        lengths = [e["length"] for e in rollouts if e["success"]]
        out["rollout_layouts_with_success_by_round"].append(
            len({e["seed"] for e in rollouts if e["success"]})
        )
        out["rollout_success_steps_by_round"].append(float(np.mean(lengths)) if lengths else None)
    return out


def summarise_arm(histories: dict[int, list[dict]], command: str) -> dict[str, Any]:
    """The schema's entry of one arm: per round, its seeds' held-out episodes pooled."""
    seeds = sorted(histories)
    n_rounds = len(histories[seeds[0]])
    heldout = {s: [read_eval_info(row["eval"]["eval_info"]) for row in histories[s]] for s in seeds}
    entry: dict[str, Any] = {key: [] for key in (
        "success_by_round", "ci95_by_round", "mean_steps_to_success_by_round",
        "buffer_episodes_by_round", "rollout_success_by_round")}  # fmt: skip
    for r in range(n_rounds):
        rows = [histories[s][r] for s in seeds]
        successes = sum(row["eval"]["successes"] for row in rows)
        episodes = sum(row["eval"]["num_episodes"] for row in rows)
        infos = [heldout[s][r] for s in seeds]
        added = sum(row["episodes_added"] for row in rows)
        entry["success_by_round"].append(successes / episodes)
        entry["ci95_by_round"].append(list(wilson_interval(successes, episodes)))
        entry["mean_steps_to_success_by_round"].append(mean_steps_to_success(infos))
        # the same for every seed: demonstrations + r rounds of rollouts
        entry["buffer_episodes_by_round"].append(rows[0]["dataset"]["episodes"])
        entry["rollout_success_by_round"].append(
            sum(row["successes_added"] for row in rows) / added if added else None
        )
    first_round = histories[seeds[0]][0]["eval"]["num_episodes"]
    return {
        **entry,
        "n_episodes": first_round * len(seeds),  # held-out episodes per round, seeds pooled
        "seeds": seeds,
        # the arm's own stages (rollouts, merge, score, train, eval); the shared start is in _meta
        "wall_time_s": sum(sum(row["seconds"].values()) for s in seeds for row in histories[s][1:]),
        "by_seed": {
            str(s): {
                "success_by_round": [row["eval"]["success_rate"] for row in histories[s]],
                "buffer_successes_by_round": [row["dataset"]["successes"] for row in histories[s]],
                "rounds_without_new_success": [
                    row["round"] for row in histories[s][1:] if row["successes_added"] == 0
                ],
                **round_diagnostics(histories[s], heldout[s]),
            }
            for s in seeds
        },
        "command": command,
    }


def protocol(cfg: RetrainBenchConfig) -> dict[str, Any]:
    """Everything that makes arms comparable: arms of one task are merged into one result file
    only when it is the same (the number of rounds may differ: round r means the same)."""
    return {
        "demos": cfg.demos,
        "seed": cfg.seed,
        "start_steps": cfg.start_steps,
        "start_weighting": START_WEIGHTING,
        "round_steps": cfg.round_steps,
        "round_init": cfg.round_init,
        "rollouts_per_round": cfg.rollouts_per_round,
        "rollout_seed": cfg.rollout_seed,
        "rollout_noise": cfg.rollout_noise,
        # only when set, so results measured before tries existed keep their protocol
        **({"rollout_tries": cfg.rollout_tries} if cfg.rollout_tries > 1 else {}),
        "eval_episodes": cfg.eval_episodes,
        "eval_seed": cfg.eval_seed,
        "episode_length": cfg.episode_length,
        "policy_recipe": repo_relative(cfg.policy_recipe),
        "policy_recipe_sha256": file_digest(cfg.policy_recipe),
        "train_args": list(cfg.train_args),
        # only when set, so results measured before round_train_args existed keep their protocol
        **({"round_train_args": list(cfg.round_train_args)} if cfg.round_train_args else {}),
        "score": json.loads(json.dumps(asdict(score_config(cfg)), default=str)),
    }


def earlier_results(output: Path) -> tuple[dict, dict]:
    earlier = json.loads(output.read_text()) if output.is_file() else {}
    return earlier, earlier.pop("_meta", {})


def check_earlier(cfg: RetrainBenchConfig, output: Path) -> None:
    """Refuse, before any work, to write arms beside an earlier run's arms of another protocol."""
    earlier, meta = earlier_results(output)
    now = protocol(cfg)
    for task in cfg.tasks:
        kept = set(earlier.get(task, {})) - set(cfg.arms)
        before = meta.get("protocol", {}).get(task)
        if kept and before is not None and before != now:
            changed = sorted(k for k in now if before.get(k) != now[k])
            raise ValueError(
                f"{output} holds {task} arms {sorted(kept)} of another protocol ({', '.join(changed)} "
                f"differ); re-run every arm of {task} or write to another --output"
            )


def merge_with_earlier(
    output: Path, results: dict, protocols: dict, seconds: dict
) -> tuple[dict, dict, dict]:
    """Keep the tasks and arms an earlier run measured (one arm or task at a time), each with the
    command that measured it (check_earlier made sure they share the protocol)."""
    earlier, meta = earlier_results(output)
    merged = {task: dict(arms) for task, arms in earlier.items()}
    for task, arms in results.items():
        merged.setdefault(task, {}).update(arms)
    return (
        merged,
        {**meta.get("protocol", {}), **protocols},
        {**meta.get("stage_seconds", {}), **seconds},
    )


def goals(arms: dict, default: str = DEFAULT_WEIGHTING) -> dict[str, bool]:
    """Issue 25's goals for one task, where the default arm was run: its last round above its
    round 0, and above each other arm at their last common round, with disjoint 95 % intervals."""
    if default not in arms:
        return {}
    ours = arms[default]["ci95_by_round"]
    verdict = {}
    if len(ours) > 1:
        verdict[f"{default}_last_round_above_round_0_disjoint_ci"] = ours[-1][0] > ours[0][1]
    for other, entry in arms.items():
        if other == default:
            continue
        common = min(len(ours), len(entry["ci95_by_round"])) - 1
        if common < 1:  # round 0 is the same starting policy for every arm
            continue
        theirs = entry["ci95_by_round"][common]
        verdict[f"{default}_above_{other}_at_round_{common}_disjoint_ci"] = (
            ours[common][0] > theirs[1]
        )
    return verdict


def stage_means(start_rows: list[dict], histories: list[list[dict]], record_s: float) -> dict:
    """Mean wall seconds of each kind of stage (reused stages count with the run that made them):
    what a longer run would cost."""
    per_kind: dict[str, list[float]] = {"record": [record_s]}
    for row in start_rows:
        for kind, s in row["seconds"].items():
            per_kind.setdefault(f"start_{kind}", []).append(s)
    for rounds in histories:
        for row in rounds[1:]:
            for kind, s in row["seconds"].items():
                per_kind.setdefault(kind, []).append(s)
    return {kind: float(np.mean(values)) for kind, values in per_kind.items()}


def eval_seed_ranges(protocols: dict) -> dict[str, list[int]]:
    """Per task, the first and last env seed of the held-out evaluation."""
    return {
        task: [p["eval_seed"], p["eval_seed"] + p["eval_episodes"] - 1]
        for task, p in protocols.items()
    }


def duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 60 else f"{seconds / 60:.1f} min"


def percent(rate: float | None) -> str:
    return "-" if rate is None else f"{rate:.1%}"


def steps_text(steps: float | None) -> str:
    return "-" if steps is None else f"{steps:.1f}"


def markdown(results: dict, protocols: dict, seconds: dict, goals_by_task: dict, plot: str) -> str:
    commands = sorted({r["command"] for arms in results.values() for r in arms.values()})
    lines = ["# Retrain benchmark (`srpo-bench retrain`)", "", *[f"`{c}`" for c in commands], ""]
    for task in results:
        p = protocols.get(task, {})
        lines.append(
            f"- {task}: round 0 = {p.get('start_weighting')} on {p.get('demos')} clean "
            f"demonstrations, {p.get('start_steps')} steps; each round {p.get('rollouts_per_round')} "
            f"rollouts of the arm's own policy, {p.get('round_steps')} steps "
            f"(--round_init={p.get('round_init')}); {p.get('eval_episodes')} held-out episodes per "
            f"seed and round (env seeds from {p.get('eval_seed')})"
        )
    lines += [
        "",
        f"![held-out success by round]({plot})",
        "",
        "| task | arm | round | success [95 % Wilson] | mean steps to success | buffer episodes | "
        "rollout success |",
        "|---|---|---|---|---|---|---|",
    ]
    for task, arms in results.items():
        for arm, r in arms.items():
            for k, rate in enumerate(r["success_by_round"]):
                lo, hi = r["ci95_by_round"][k]
                steps = r["mean_steps_to_success_by_round"][k]
                lines.append(
                    f"| {task} | {arm} | {k} | {rate:.1%} [{lo:.1%}, {hi:.1%}] | "
                    f"{steps_text(steps)} | "
                    f"{r['buffer_episodes_by_round'][k]} | "
                    f"{percent(r['rollout_success_by_round'][k])} |"
                )
    lines += [
        "",
        "Per seed, why the rounds move: held-out layouts of round 0's solved ones still solved; "
        "where held-out failures end; rollout layouts holding a success and their successes' "
        "mean steps:",
        "",
        "| task | arm | seed | round | start's layouts solved | failures end at | "
        "rollout layouts with a success | rollout success steps |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for task, arms in results.items():
        for arm, r in arms.items():
            for seed, d in r["by_seed"].items():
                for k, kept in enumerate(d.get("start_layouts_still_solved_by_round", [])):
                    ends = ", ".join(
                        f"{stage} {n}"
                        for stage, n in d["heldout_failure_stages_by_round"][k].items()
                    )
                    layouts = d["rollout_layouts_with_success_by_round"][k]
                    steps = d["rollout_success_steps_by_round"][k]
                    lines.append(
                        f"| {task} | {arm} | {seed} | {k} | {kept} | {ends or '-'} | "
                        f"{'-' if layouts is None else layouts} | {steps_text(steps)} |"
                    )
    lines += ["", "Goals (issue 25):", ""]
    for task, verdict in goals_by_task.items():
        met = ", ".join(f"{name}: {'yes' if ok else 'NO'}" for name, ok in verdict.items())
        lines.append(f"- {task}: {met or 'the default arm was not run'}")
    lines += ["", "Mean time per stage:", ""]
    for task, kinds in seconds.items():
        spent = ", ".join(f"{kind} {duration(s)}" for kind, s in kinds.items())
        lines.append(f"- {task}: {spent}")
    return "\n".join(lines) + "\n"


@parser.wrap()
def main(cfg: RetrainBenchConfig) -> None:
    configure_logging()
    stop_on_sigterm()
    validate(cfg)
    check_earlier(cfg, cfg.output)
    # results name recipes from the clone's root, whichever clone or machine ran them
    command = "srpo-bench retrain " + without_repo_root(" ".join(sys.argv[1:]))
    results: dict = {}
    protocols: dict = {}
    seconds: dict = {}
    for task in cfg.tasks:
        runner = StageRunner(cfg.work_dir / task / ".stages")
        demos, record_s = record_demos(cfg, task, runner)
        starts = {seed: start_policy(cfg, task, demos, seed, runner) for seed in cfg.train_seeds}
        for seed, row in starts.items():
            logger.info("%s start seed %d %s", task, seed, round_summary(row))
        results[task], histories = {}, []
        for arm in cfg.arms:
            by_seed = {
                seed: arm_rounds(cfg, task, arm, seed, starts[seed], runner)
                for seed in cfg.train_seeds
            }
            histories += by_seed.values()
            results[task][arm] = summarise_arm(by_seed, command)
            r = results[task][arm]
            print(f"{task} {arm}: success by round {[f'{s:.1%}' for s in r['success_by_round']]}")
        protocols[task] = protocol(cfg)
        seconds[task] = stage_means(list(starts.values()), histories, record_s)
    results, protocols, seconds = merge_with_earlier(cfg.output, results, protocols, seconds)
    goals_by_task = {task: goals(arms) for task, arms in results.items()}
    payload = {
        **results,
        "_meta": {
            "command": command,
            "default_weighting": DEFAULT_WEIGHTING,
            "protocol": protocols,
            "eval_seeds": eval_seed_ranges(protocols),
            "stage_seconds": seconds,
            "goals": goals_by_task,
            "device": device_description(recipe_torch_device(cfg.policy_recipe, cfg.train_args)),
            "cpu_count": os.cpu_count(),
        },
    }
    write_json_atomically(cfg.output, payload)
    write_text_atomically(
        cfg.output.with_suffix(".md"),
        markdown(results, protocols, seconds, goals_by_task, cfg.output.with_suffix(".png").name),
    )
    plot_retrain_rounds(results, cfg.output.with_suffix(".png"))
    print(f"wrote {cfg.output} (+ .md, .png)")


if __name__ == "__main__":
    main()
