"""srpo-bench policy: AWR with SRPO advantages vs behaviour cloning vs filtered BC, same seeds.

    python -m srpo_lerobot.scripts.bench policy --seed=0 [--tasks='[put_apple,select_card]']

Per task: (1) record a mixed dataset with srpo-record's default mix (7:3 successes including
pauses and regrasps : failures of five kinds); (2) score it with srpo-score (embedded world
model, fitted on the dataset's own frames, no labels); (3) for every arm (awr, awr_state,
awr_trajectory, bc, filtered_bc) and training seed, train the recipe's policy with srpo-train
and (4) evaluate it with srpo-eval on the same evaluation seeds for every arm. Every stage
skips what is on disk and interrupted training resumes, so a stopped benchmark continues. An
arm's success rate pools its seeds' episodes, with a 95 % Wilson interval. Besides the results
the JSON says where the AWR weights went (mean weight per expert mode), which is what decides
whether AWR can beat BC.
Writes bench/results/policy.json and bench/results/policy.md.
"""

import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from lerobot.configs import parser
from lerobot.datasets import LeRobotDatasetMetadata

from sim_xarm7.tasks import TASKS
from srpo_lerobot.datasets.episodes import dataset_fingerprint, read_frame_columns
from srpo_lerobot.datasets.progress_file import PROGRESS_FILENAME, load_progress
from srpo_lerobot.eval.evaluate import EVAL_INFO_FILENAME
from srpo_lerobot.eval.statistics import wilson_interval
from srpo_lerobot.scripts.bench import run_cli
from srpo_lerobot.training.weighting import AWR_WEIGHTINGS, AWRConfig, awr_frame_weights
from srpo_lerobot.utils.atomic_files import write_json_atomically, write_text_atomically
from srpo_lerobot.utils.cli import configure_logging, stop_on_sigterm
from srpo_lerobot.utils.paths import POLICY_RECIPES, REPO_ROOT

ARMS = (*AWR_WEIGHTINGS, "bc", "filtered_bc")


@dataclass
class PolicyBenchConfig:
    tasks: list[str] = field(default_factory=lambda: ["put_apple", "select_card"])
    arms: list[str] = field(default_factory=lambda: list(ARMS))
    # Training seeds per arm; the dataset is recorded with --seed.
    train_seeds: list[int] = field(default_factory=lambda: [0, 1])
    seed: int = 0
    # Episodes per task dataset (srpo-record's default failure mix).
    num_episodes: int = 300
    # Evaluation episodes per trained policy; every arm and seed is evaluated on the same seeds.
    eval_episodes: int = 100
    # srpo-eval's --seed: episode i uses env seed eval_seed + i, away from the recording's seeds
    # and from the validation seeds 100000-100049 the recipe's learning rate, steps and schedule
    # were chosen on.
    eval_seed: int = 200_000
    policy_recipe: Path = POLICY_RECIPES / "act_state_bench.yaml"
    # Extra srpo-score / srpo-train flags (e.g. --encoder.steps=..., --steps=...). The default
    # scores chunk increments R_{t+10} - R_t, matching the recipe's 10-action chunks. Adding
    # --advantage.time_bins=10 evens the weight of successes over the task's stages (put_apple:
    # approach 7.9 -> 3.0, reach and grasp 0.6-0.7 -> 1.1-2.1) but not the success rate: awr
    # put_apple 28.5 vs 30.5 percent, select_card 81.5 vs 86 percent (bench/results/policy_awr_time_bins.json).
    score_args: list[str] = field(default_factory=lambda: ["--advantage.horizon=10"])
    train_args: list[str] = field(default_factory=list)
    work_dir: Path = Path("outputs/bench_policy")
    output: Path = Path("bench/results/policy.json")
    num_workers: int = 2


def timed(work: Path, key: str, run, flags: list[str] | None = None) -> float:
    """Run `run()` once and keep its wall time in WORK/timings/KEY.json; later calls reuse it,
    unless they pass other extra `flags` than the run that did the work (then it refuses).

    One file per stage, so bench processes running different arms of a task never race."""
    path = work / "timings" / f"{key}.json"
    if path.is_file():
        stored = json.loads(path.read_text()).get("flags")
        if stored is not None and flags is not None and stored != flags:
            raise ValueError(
                f"{work} holds a {key} stage run with {stored}, not {flags}; use another "
                f"--work_dir, or delete {work} to redo it"
            )
    else:
        start = time.perf_counter()
        run()
        write_json_atomically(path, {"wall_s": time.perf_counter() - start, "flags": flags})
    return stage_seconds(work, key)


def stage_seconds(work: Path, key: str) -> float:
    return float(json.loads((work / "timings" / f"{key}.json").read_text())["wall_s"])


def record_and_score(cfg: PolicyBenchConfig, task: str, work: Path) -> Path:
    dataset = work / "dataset"

    def record() -> None:
        resume = ["--resume=true"] if (dataset / "meta" / "info.json").is_file() else []
        run_cli(
            "srpo_lerobot.scripts.record",
            [
                f"--task={task}",
                f"--num_episodes={cfg.num_episodes}",
                f"--dataset.root={dataset}",
                f"--seed={cfg.seed}",
                f"--num_workers={cfg.num_workers}",
                *resume,
            ],
        )

    def score() -> None:
        run_cli(
            "srpo_lerobot.scripts.score",
            [f"--dataset.root={dataset}", f"--seed={cfg.seed}", *cfg.score_args],
        )

    timed(work, "record", record)
    timed(work, "score", score, cfg.score_args)
    return dataset


def train_and_eval(
    cfg: PolicyBenchConfig, task: str, dataset: Path, arm: str, seed: int, work: Path
) -> tuple[dict, float]:
    """One arm at one training seed: (eval_info aggregated, train + eval wall time)."""
    run = work / f"{arm}_seed{seed}"
    checkpoint = run / "train" / "checkpoints" / "last" / "pretrained_model"

    def train() -> None:
        resume = ["--resume=true"] if (run / "train" / "checkpoints" / "last").is_dir() else []
        run_cli(
            "srpo_lerobot.scripts.train",
            [
                f"--config_path={cfg.policy_recipe}",
                f"--dataset.root={dataset}",
                f"--weighting={arm}",
                f"--output_dir={run / 'train'}",
                f"--seed={seed}",
                *cfg.train_args,
                *resume,
            ],
        )

    def evaluate() -> None:
        run_cli(
            "srpo_lerobot.scripts.eval",
            [
                f"--policy.path={checkpoint}",
                f"--task={task}",
                f"--num_episodes={cfg.eval_episodes}",
                f"--seed={cfg.eval_seed}",
                f"--num_workers={cfg.num_workers}",
                f"--output_dir={run / 'eval'}",
            ],
        )

    wall = timed(work, f"train_{arm}_seed{seed}", train, cfg.train_args)
    wall += timed(work, f"eval_{arm}_seed{seed}", evaluate)
    info = json.loads((run / "eval" / EVAL_INFO_FILENAME).read_text())
    return info, wall


def final_stages(info: dict) -> dict[str, int]:
    """How the evaluation episodes ended (sim stage), e.g. how many stalled before grasping."""
    stages = pd.Series([e["final_stage"] for e in info["per_episode"]])
    return {str(k): int(v) for k, v in stages.value_counts().sort_index().items()}


def frames_with_weights(dataset: Path, arm: str) -> pd.DataFrame:
    """The progress file's frames with their episode's mode and outcome and the arm's AWR weight."""
    meta = LeRobotDatasetMetadata(f"local/{dataset.name}", root=dataset)
    progress = load_progress(dataset / PROGRESS_FILENAME, meta)
    episodes = meta.episodes.to_pandas()[["episode_index", "expert_mode", "success"]]
    frames = progress.merge(episodes, on="episode_index")
    frames["weight"] = awr_frame_weights(arm, frames, AWRConfig(), meta)
    return frames


def weights_by_mode(frames: pd.DataFrame) -> dict[str, dict[str, float]]:
    """Mean AWR weight and share of all weight per expert mode: what AWR imitates."""
    total = frames["weight"].sum()
    return {
        str(mode): {
            "frames": len(group),
            "mean_weight": float(group["weight"].mean()),
            "weight_share": float(group["weight"].sum() / total),
            "frame_share": float(len(group) / len(frames)),
        }
        for mode, group in frames.groupby("expert_mode")
    }


def goals(arms: dict) -> dict[str, bool]:
    """Issue 5's goals for one task, for each AWR arm: above BC with disjoint 95 % intervals,
    not below filtered BC (intervals overlap or higher), and at least 90 %."""
    verdict = {}
    for awr in AWR_WEIGHTINGS:
        if awr not in arms:
            continue
        if "bc" in arms:
            verdict[f"{awr}_above_bc_disjoint_ci"] = arms[awr]["ci95"][0] > arms["bc"]["ci95"][1]
        if "filtered_bc" in arms:
            verdict[f"{awr}_not_below_filtered_bc"] = (
                arms[awr]["ci95"][1] >= arms["filtered_bc"]["ci95"][0]
            )
        verdict[f"{awr}_at_least_90_percent"] = arms[awr]["success_rate"] >= 0.9
    return verdict


def sim_progress(dataset: Path) -> pd.DataFrame:
    """Each frame's ground-truth sim stage progress, by dataset `index`."""
    columns = ["index", "sim.progress"]
    return read_frame_columns(dataset, columns)


def weights_by_stage(frames: pd.DataFrame, truth: pd.DataFrame, task: str) -> dict[str, float]:
    """Mean AWR weight of successful episodes' frames per ground-truth sim stage: whether the
    progress model rewards the grasp as much as the approach."""
    stages = ("start", *TASKS[task].stages)
    frames = frames.merge(truth, on="index")
    frames = frames[frames["success"]]
    progress = np.asarray(frames["sim.progress"].tolist(), dtype=float).reshape(-1)
    stage = np.minimum((progress * (len(stages) - 1)).astype(int), len(stages) - 2)
    return {
        stages[k]: float(frames["weight"].to_numpy()[stage == k].mean()) for k in np.unique(stage)
    }


def markdown(results: dict) -> str:
    commands = sorted({r["command"] for arms in results.values() for r in arms.values()})
    lines = [
        "# Policy benchmark (`srpo-bench policy`)",
        "",
        *[f"`{c}`" for c in commands],
        "",
        "| task | arm | success [95 % Wilson] | episodes | per seed | wall time |",
        "|---|---|---|---|---|---|",
    ]
    for task, arms in results.items():
        for arm in ARMS:
            if arm not in arms:
                continue
            r = arms[arm]
            lo, hi = r["ci95"]
            per_seed = ", ".join(f"{s:.0%}" for s in r["success_by_seed"])
            lines.append(
                f"| {task} | {arm} | {r['success_rate']:.1%} [{lo:.1%}, {hi:.1%}] | "
                f"{r['n_episodes']} | {per_seed} | {r['wall_time_s'] / 60:.1f} min |"
            )
    lines += ["", "Goals (issue 5):", ""]
    for task, arms in results.items():
        met = ", ".join(f"{name}: {'yes' if ok else 'NO'}" for name, ok in goals(arms).items())
        lines.append(f"- {task}: {met}")
    return "\n".join(lines) + "\n"


def summarise_arm(infos: list[dict], seeds: list[int], wall: float, command: str) -> dict:
    successes = sum(i["aggregated"]["successes"] for i in infos)
    episodes = sum(i["aggregated"]["num_episodes"] for i in infos)
    stages: dict[str, int] = {}
    for info in infos:
        for stage, count in final_stages(info).items():
            stages[stage] = stages.get(stage, 0) + count
    return {
        "success_rate": successes / episodes,
        "ci95": list(wilson_interval(successes, episodes)),
        "n_episodes": episodes,
        "seeds": seeds,
        "wall_time_s": wall,
        "success_by_seed": [i["aggregated"]["success_rate"] for i in infos],
        "mean_final_progress": float(
            np.mean([i["aggregated"]["mean_final_progress"] for i in infos])
        ),
        "final_stages": stages,
        "command": command,
    }


def merge_with_earlier(output: Path, results: dict, analysis: dict) -> tuple[dict, dict]:
    """Keep the tasks and arms an earlier run benchmarked (one task or arm at a time), each arm
    with the command that produced it; refuse arms trained on a different recording of a task."""
    earlier = json.loads(output.read_text()) if output.is_file() else {}
    meta = earlier.pop("_meta", {})
    earlier_analysis = meta.get("analysis", {})
    for task in results:
        before = earlier_analysis.get(task, {}).get("dataset_fingerprint")
        now = analysis[task]["dataset_fingerprint"]
        if before not in (None, now) and set(earlier.get(task, {})) - set(results[task]):
            raise ValueError(
                f"{output} holds {task} arms trained on another recording (dataset fingerprint "
                f"{before}, now {now}); re-run every arm of {task} or write to another --output"
            )
    merged = {task: dict(arms) for task, arms in earlier.items()}
    for arms in merged.values():
        for r in arms.values():
            r.setdefault("command", meta.get("command"))
    for task, arms in results.items():
        merged.setdefault(task, {}).update(arms)
    merged_analysis = {**earlier_analysis}
    for task, entry in analysis.items():
        merged_analysis[task] = {**earlier_analysis.get(task, {}), **entry}
    return merged, merged_analysis


@parser.wrap()
def main(cfg: PolicyBenchConfig) -> None:
    configure_logging()
    stop_on_sigterm()
    unknown = sorted(set(cfg.arms) - set(ARMS))
    if unknown:
        raise ValueError(f"unknown arm(s) {unknown}; choose from {', '.join(ARMS)}")
    command = "python -m srpo_lerobot.scripts.bench policy " + " ".join(sys.argv[1:])
    results: dict = {}
    analysis: dict = {}
    for task in cfg.tasks:
        work = cfg.work_dir / task
        dataset = record_and_score(cfg, task, work)
        results[task] = {}
        for arm in cfg.arms:
            infos, wall = [], 0.0
            for seed in cfg.train_seeds:
                info, seconds = train_and_eval(cfg, task, dataset, arm, seed, work)
                infos.append(info)
                wall += seconds
            results[task][arm] = summarise_arm(infos, list(cfg.train_seeds), wall, command)
            r = results[task][arm]
            print(f"{task} {arm}: {r['success_rate']:.1%} {r['ci95']} over {r['n_episodes']}")
        analysis[task] = {"command": command}
        truth = sim_progress(dataset)
        for arm in AWR_WEIGHTINGS:
            frames = frames_with_weights(dataset, arm)
            analysis[task][f"{arm}_weights_by_expert_mode"] = weights_by_mode(frames)
            analysis[task][f"{arm}_weight_share_of_failed_episodes"] = float(
                frames.loc[~frames["success"], "weight"].sum() / frames["weight"].sum()
            )
            analysis[task][f"{arm}_weight_of_successes_by_sim_stage"] = weights_by_stage(
                frames, truth, task
            )
        analysis[task] |= {
            "dataset_fingerprint": dataset_fingerprint(
                LeRobotDatasetMetadata(f"local/{dataset.name}", root=dataset)
            ),
            "score_args": cfg.score_args,
            "record_s": stage_seconds(work, "record"),
            "score_s": stage_seconds(work, "score"),
        }
    results, analysis = merge_with_earlier(cfg.output, results, analysis)
    payload = {
        **results,
        "_meta": {
            "command": command,
            "policy_recipe": str(cfg.policy_recipe.relative_to(REPO_ROOT)),
            "train_args": cfg.train_args,
            "eval_seed": cfg.eval_seed,
            "num_episodes": cfg.num_episodes,
            "device": "cpu",
            "cpu_count": os.cpu_count(),
            "analysis": analysis,
            "goals": {task: goals(arms) for task, arms in results.items()},
        },
    }
    write_json_atomically(cfg.output, payload)
    write_text_atomically(cfg.output.with_suffix(".md"), markdown(results))
    print(f"wrote {cfg.output} and {cfg.output.with_suffix('.md')}")
