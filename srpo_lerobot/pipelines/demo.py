"""The library behind srpo-demo (usage and flags: `srpo_lerobot/scripts/demo.py`): the demo's
stages (the real commands with the demo recipes) and its report."""

from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import sys
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

from srpo_lerobot.datasets.episodes import DatasetConfig, EpisodeReader
from srpo_lerobot.datasets.progress_file import PROGRESS_FILENAME, load_progress
from srpo_lerobot.rewards.srpo.metrics import metrics_by_task
from srpo_lerobot.training.weighting import DEFAULT_WEIGHTING
from srpo_lerobot.utils.atomic_files import write_json_atomically, write_text_atomically
from srpo_lerobot.utils.paths import DATASET_RECIPES, POLICY_RECIPES
from srpo_lerobot.utils.stages import Stage, StageRunner

logger = logging.getLogger(__name__)


@dataclass
class DemoConfig:
    output_dir: Path = Path("outputs/demo")
    # Dataset recipe for srpo-record and policy recipe for srpo-train (paths relative to the repo).
    dataset_recipe: Path = DATASET_RECIPES / "demo.yaml"
    policy_recipe: Path = POLICY_RECIPES / "act_state_demo.yaml"
    task: str = "put_apple"
    # Weightings trained and compared, in report order: the project's default
    # (training.weighting.DEFAULT_WEIGHTING) against the two baselines it must beat, filtered BC
    # (successes only) and plain BC.
    arms: list[str] = field(default_factory=lambda: [DEFAULT_WEIGHTING, "filtered_bc", "bc"])
    eval_episodes: int = 50
    # Stages run at once when their inputs are ready (the three trainings, then the evaluations),
    # each with one torch thread: a state-only ACT step is too small to keep two cores busy, so
    # three runs side by side finish sooner than two (then one).
    jobs: int = 3
    # Encoder fitted inside srpo-score (the embedded world model by default).
    encoder: str = "world_model"
    # Extra srpo-score options, e.g. "--encoder.steps=300" for a quicker world-model fit. The
    # default scores chunk increments R_{t+10} - R_t, matching the recipe's 10-action chunks.
    score_args: list[str] = field(default_factory=lambda: ["--advantage.horizon=10"])
    seed: int = 0
    # Redo every stage, discarding earlier outputs.
    force: bool = False


def plan(cfg: DemoConfig) -> list[Stage]:
    out = cfg.output_dir.resolve()
    dataset = out / "dataset"
    seed = f"--seed={cfg.seed}"
    stages = [
        Stage(
            "record",
            [
                "srpo-record",
                f"--config_path={cfg.dataset_recipe}",
                f"--dataset.root={dataset}",
                seed,
            ],
            dataset / "meta" / "info.json",
            resume_argv=["--resume=true"],
            partial=dataset / "meta" / "info.json",
            clear=dataset,
            runs_sim=True,
        ),
        Stage(
            "score",
            [
                "srpo-score",
                f"--dataset.root={dataset}",
                f"--encoder.type={cfg.encoder}",
                seed,
                *cfg.score_args,
            ],
            dataset / "srpo_progress.json",
            upstream=["record"],
        ),
    ]
    for arm in cfg.arms:
        train_dir = out / f"train_{arm}"
        checkpoint = train_dir / "checkpoints" / "last" / "pretrained_model"
        stages.append(
            Stage(
                f"train_{arm}",
                [
                    "srpo-train",
                    f"--config_path={cfg.policy_recipe}",
                    f"--dataset.root={dataset}",
                    f"--weighting={arm}",
                    f"--output_dir={train_dir}",
                    seed,
                ],
                checkpoint,
                resume_argv=["--resume=true"],
                partial=train_dir / "checkpoints" / "last",
                clear=train_dir,
                upstream=["score"],
            )
        )
        eval_dir = out / f"eval_{arm}"
        stages.append(
            Stage(
                f"eval_{arm}",
                [
                    "srpo-eval",
                    f"--policy.path={checkpoint}",
                    f"--task={cfg.task}",
                    f"--num_episodes={cfg.eval_episodes}",
                    f"--output_dir={eval_dir}",
                    seed,
                ],
                eval_dir / "eval_info.json",
                clear=eval_dir,
                upstream=[f"train_{arm}"],
                runs_sim=True,
            )
        )
    stages.append(
        Stage(
            "viz",
            [
                "srpo-viz",
                f"--dataset.root={dataset}",
                f"--save={out / 'progress.rrd'}",
                f"--plots_dir={out / 'plots'}",
                seed,
            ],
            out / "progress.rrd",
            upstream=["score"],
        )
    )
    return stages


def run_console_script(stage: Stage, argv: list[str], threads: int | None = None) -> None:
    """A stage's command, one of this environment's console scripts (found beside its Python);
    `threads` caps its torch / BLAS threads when stages share the cores."""
    logger.info("[%s] %s", stage.name, " ".join(argv))
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)} if threads else None
    command = [str(Path(sys.executable).parent / argv[0]), *argv[1:]]
    result = subprocess.run(command, check=False, env=env)
    if result.returncode != 0:
        raise SystemExit(
            f"srpo-demo: stage {stage.name!r} failed (exit {result.returncode}); re-run to resume it"
        )


def run_demo(cfg: DemoConfig) -> dict[str, float | None]:
    """Every stage under the project's reuse rule, up to `cfg.jobs` at once (a stage starts when
    the stages it reads have finished); seconds per stage (None: reused)."""
    out = cfg.output_dir.resolve()
    if cfg.force and out.exists():
        shutil.rmtree(out)
    runner = StageRunner(out / ".stages")
    threads = 1 if cfg.jobs > 1 else None
    pending, finished = plan(cfg), set()
    seconds: dict[str, float | None] = {}
    with ThreadPoolExecutor(cfg.jobs) as pool:
        running: dict[Future, Stage] = {}
        while pending or running:
            ready = [s for s in pending if set(s.upstream) <= finished]
            for stage in ready[: cfg.jobs - len(running)]:
                pending.remove(stage)
                work = partial(run_console_script, stage, threads=threads)
                running[pool.submit(runner.run, stage, work)] = stage
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in done:
                stage = running.pop(future)
                result = future.result()  # a failed stage stops the demo (the others finish)
                seconds[stage.name] = None if result.reused else result.seconds
                finished.add(stage.name)
    return {stage.name: seconds[stage.name] for stage in plan(cfg)}


def dataset_progress_metrics(root: Path) -> dict:
    """The Progress Reward Benchmark's metrics (SC, Mono, MMD, JSD, SMD, ground-truth Spearman)
    on the demo's own dataset, per task and averaged."""
    reader = EpisodeReader(DatasetConfig(root=root))
    progress = load_progress(root / PROGRESS_FILENAME, reader.meta)
    curves = {ep: g["progress"].to_numpy() for ep, g in progress.groupby("episode_index")}
    episodes = (reader.read(ep, decode=False) for ep in reader.indices)
    return metrics_by_task(
        (e.task, e.success, curves[e.episode_index], e.ground_truth) for e in episodes
    )


def format_interval(info: dict) -> str:
    lo, hi = info["success_rate_ci95"]
    return f"{info['success_rate']:.1%} [{lo:.1%}, {hi:.1%}]"


def write_report(cfg: DemoConfig, seconds: dict[str, float | None]) -> Path:
    out = cfg.output_dir.resolve()
    evals = {
        arm: json.loads((out / f"eval_{arm}" / "eval_info.json").read_text())["aggregated"]
        for arm in cfg.arms
    }
    metrics = dataset_progress_metrics(out / "dataset")
    summary = json.loads((out / "dataset" / "srpo_progress.json").read_text())
    lines = [
        "# srpo-lerobot demo report",
        "",
        f"Task `{cfg.task}`, seed {cfg.seed}; dataset `{out / 'dataset'}`.",
        "",
        "## Policies (state-based ACT), evaluated on the same seeds",
        "",
        "| weighting | success rate [95 % Wilson] | episodes | mean final progress |",
        "|---|---|---|---|",
    ]
    for arm, agg in evals.items():
        lines.append(
            f"| {arm} | {format_interval(agg)} | {agg['num_episodes']} | {agg['mean_final_progress']:.3f} |"
        )
    lines += [
        "",
        "## Progress Reward Benchmark metrics of this dataset",
        "",
        "| metric | value |",
        "|---|---|",
    ]
    lines += [f"| {k} | {v:.3f} |" for k, v in metrics["average"].items()]
    lines += [
        "",
        f"Scoring summary: `{out / 'dataset' / 'srpo_progress.json'}` (encoder `{summary.get('encoder', {}).get('type', cfg.encoder)}`).",
        "",
    ]
    lines += ["## Plots", ""]
    lines += [f"![{p.stem}](plots/{p.name})" for p in sorted((out / "plots").glob("*.png"))]
    lines += ["", f"Rerun recording: `rerun {out / 'progress.rrd'}`", "", "## Time per stage", ""]
    lines += [
        f"- {name}: " + ("reused" if s is None else f"{s:.0f} s") for name, s in seconds.items()
    ]
    report = out / "report.md"
    write_text_atomically(report, "\n".join(lines) + "\n")
    write_json_atomically(
        out / "report.json", {"eval": evals, "progress_metrics": metrics, "seconds": seconds}
    )
    return report
