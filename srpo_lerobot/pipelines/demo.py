"""srpo-demo: the whole offline SRPO pipeline on the embedded default, as a newcomer's first run.

Each stage is one of the real commands (srpo-record, srpo-score, srpo-train, srpo-eval,
srpo-viz) run with the demo recipes (`datasets/demo.yaml`, `policies/act_state_bench.yaml`);
this module only sequences them and writes `report.md`. A stage whose command line and recipe
files are unchanged and whose outputs exist is reused, so a re-run after an interruption
continues where it stopped.

    srpo-demo --output_dir=outputs/demo --seed=0        # make demo
    srpo-demo --force=true                               # make demo FORCE=1
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from srpo_lerobot.datasets.episodes import DatasetConfig, EpisodeReader
from srpo_lerobot.datasets.progress_file import PROGRESS_FILENAME, load_progress
from srpo_lerobot.rewards.srpo.metrics import metrics_by_task
from srpo_lerobot.utils.atomic_files import write_json_atomically, write_text_atomically
from srpo_lerobot.utils.paths import DATASET_RECIPES, POLICY_RECIPES

logger = logging.getLogger(__name__)


@dataclass
class DemoConfig:
    output_dir: Path = Path("outputs/demo")
    # Dataset recipe for srpo-record and policy recipe for srpo-train (paths relative to the repo).
    dataset_recipe: Path = DATASET_RECIPES / "demo.yaml"
    policy_recipe: Path = POLICY_RECIPES / "act_state_bench.yaml"
    task: str = "put_apple"
    # Weightings trained and compared, in report order (bc is the baseline AWR must beat):
    # AWR on the per-step progress increments with each state's partition Z(s), the same without
    # it (the paper's formula), plain BC.
    arms: list[str] = field(default_factory=lambda: ["awr_state", "awr", "bc"])
    eval_episodes: int = 50
    # Encoder fitted inside srpo-score (the embedded world model by default).
    encoder: str = "world_model"
    # Extra srpo-score options, e.g. "--encoder.steps=300" for a quicker world-model fit. The
    # default scores chunk increments R_{t+10} - R_t, matching the recipe's 10-action chunks.
    score_args: list[str] = field(default_factory=lambda: ["--advantage.horizon=10"])
    seed: int = 0
    # Redo every stage, discarding earlier outputs.
    force: bool = False


@dataclass
class Stage:
    """One command of the pipeline and a file its output always has (checked with the stamp)."""

    name: str
    argv: list[str]
    done_file: Path
    # Extra arguments to continue an earlier, interrupted run of the same command, and the path
    # whose existence says that run left something to continue from.
    resume_argv: list[str] = field(default_factory=list)
    partial: Path | None = None
    # Output folder to clear before a fresh (non-resumed) run.
    clear: Path | None = None
    # Stages whose outputs this one reads: when one of them re-ran, this one re-runs too.
    inputs: list[str] = field(default_factory=list)

    def recipe_digests(self) -> dict[str, str]:
        """SHA-256 of each `--config_path=` recipe: an edited recipe is a changed command."""
        prefix = "--config_path="
        recipes = [arg.removeprefix(prefix) for arg in self.argv if arg.startswith(prefix)]
        return {path: hashlib.sha256(Path(path).read_bytes()).hexdigest() for path in recipes}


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
            inputs=["record"],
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
                inputs=["score"],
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
                inputs=[f"train_{arm}"],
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
            inputs=["score"],
        )
    )
    return stages


def run_stage(stage: Stage, state_dir: Path, inputs_changed: bool) -> float | None:
    """Run a stage unless it finished before with the same command and recipes on unchanged inputs.

    Returns the seconds it ran, or None when its earlier output was reused.
    """
    stamp = state_dir / f"{stage.name}.json"
    recorded = json.loads(stamp.read_text()) if stamp.is_file() else None
    command = {"argv": stage.argv, "recipes": stage.recipe_digests()}
    same_command = (
        recorded is not None
        and {key: recorded.get(key) for key in command} == command
        and not inputs_changed
    )
    if same_command and recorded["finished"] and stage.done_file.exists():
        logger.info("[%s] reused (same command, output exists)", stage.name)
        return None
    argv = list(stage.argv)
    if same_command and stage.partial is not None and stage.partial.exists():
        argv += stage.resume_argv  # interrupted earlier: continue instead of starting over
    elif stage.clear is not None and stage.clear.exists():
        shutil.rmtree(stage.clear)
    write_json_atomically(stamp, {**command, "finished": False})
    logger.info("[%s] %s", stage.name, " ".join(argv))
    start = time.perf_counter()
    # The commands are this environment's console scripts, found beside its Python.
    result = subprocess.run([str(Path(sys.executable).parent / argv[0]), *argv[1:]], check=False)
    seconds = time.perf_counter() - start
    if result.returncode != 0:
        raise SystemExit(
            f"srpo-demo: stage {stage.name!r} failed (exit {result.returncode}); re-run to resume it"
        )
    write_json_atomically(stamp, {**command, "finished": True, "seconds": seconds})
    return seconds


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


def _fmt_interval(info: dict) -> str:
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
            f"| {arm} | {_fmt_interval(agg)} | {agg['num_episodes']} | {agg['mean_final_progress']:.3f} |"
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
