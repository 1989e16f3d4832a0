"""srpo-bench policy: AWR with SRPO advantages vs behaviour cloning vs filtered BC, same seeds.

    python -m srpo_lerobot.scripts.bench policy --seed=0 [--tasks='[put_apple,select_card]']

Per task: (1) record a mixed dataset with srpo-record's default mix (7:3 successes including
pauses and regrasps : failures of five kinds); (2) score it with srpo-score (embedded world
model, fitted on the dataset's own frames, no labels); (3) for every arm (awr, awr_state, awr_prefix, awr_phase,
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
from dataclasses import dataclass, field
from pathlib import Path

import draccus
import numpy as np
import pandas as pd
from lerobot.configs import parser
from lerobot.datasets import LeRobotDatasetMetadata

from sim_xarm7.tasks import TASKS
from srpo_lerobot.datasets.episodes import dataset_fingerprint, read_frame_columns
from srpo_lerobot.datasets.progress_file import PROGRESS_FILENAME, load_progress
from srpo_lerobot.eval.evaluate import EVAL_INFO_FILENAME
from srpo_lerobot.eval.statistics import wilson_interval
from srpo_lerobot.scripts.bench import run_module
from srpo_lerobot.training.weighting import (
    AWR_WEIGHTINGS,
    PACE_WEIGHTINGS,
    VALUE_WEIGHTINGS,
    WEIGHTINGS,
    AWRConfig,
    awr_frame_weights,
)
from srpo_lerobot.training.weights_file import success_pace
from srpo_lerobot.utils.atomic_files import write_json_atomically, write_text_atomically
from srpo_lerobot.utils.cli import configure_logging, stop_on_sigterm
from srpo_lerobot.utils.machine import device_description, recipe_torch_device
from srpo_lerobot.utils.paths import POLICY_RECIPES, repo_relative, without_repo_root
from srpo_lerobot.utils.stages import Stage, StageRunner

ARMS = tuple(WEIGHTINGS)  # every registered weighting
DEFAULT_ARMS = (*AWR_WEIGHTINGS, "bc", "filtered_bc")


@dataclass
class PolicyBenchConfig:
    tasks: list[str] = field(default_factory=lambda: ["put_apple", "select_card"])
    arms: list[str] = field(default_factory=lambda: list(DEFAULT_ARMS))
    # Training seeds per arm; the dataset is recorded with --seed.
    train_seeds: list[int] = field(default_factory=lambda: [0, 1])
    seed: int = 0
    # Episodes per task dataset.
    num_episodes: int = 300
    # srpo-record recipe whose mix, image size, fps and seed the recordings use (--task and
    # --num_episodes from here); None: srpo-record's default (the paper's) failure mix.
    dataset_recipe: Path | None = None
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


def record_and_score(cfg: PolicyBenchConfig, task: str, runner: StageRunner) -> tuple[Path, dict]:
    """The task's recording and its progress file (each reused under the project's rule);
    returns the dataset and each stage's wall time."""
    work = runner.state_dir.parent
    dataset = work / "dataset"
    record = Stage(
        "record",
        [
            "srpo_lerobot.scripts.record",
            *([f"--config_path={cfg.dataset_recipe}"] if cfg.dataset_recipe else []),
            f"--task={task}",
            f"--num_episodes={cfg.num_episodes}",
            f"--dataset.root={dataset}",
            *([] if cfg.dataset_recipe else [f"--seed={cfg.seed}"]),
            f"--num_workers={cfg.num_workers}",
        ],
        dataset / "meta" / "info.json",
        resume_argv=["--resume=true"],
        partial=dataset / "meta" / "info.json",
        clear=dataset,
        runs_sim=True,
    )
    score = Stage(
        "score",
        [
            "srpo_lerobot.scripts.score",
            f"--dataset.root={dataset}",
            f"--seed={cfg.seed}",
            *cfg.score_args,
        ],
        dataset / PROGRESS_FILENAME,
        upstream=["record"],
    )
    seconds = {stage.name: runner.run(stage, run_module).seconds for stage in (record, score)}
    return dataset, seconds


def per_batch_weighting_args(arm: str) -> list[str]:
    """A weighting whose weights come from each batch (rabc) cannot draw frames by weight, which
    the benchmark's recipe does: it samples uniformly and weighs each batch's losses instead."""
    return [] if WEIGHTINGS[arm].fixed_per_frame else ["--weighted_sampling=false"]


def train_and_eval(
    cfg: PolicyBenchConfig, task: str, dataset: Path, arm: str, seed: int, runner: StageRunner
) -> tuple[dict, float]:
    """One arm at one training seed: (eval_info, train + eval wall time)."""
    run = runner.state_dir.parent / f"{arm}_seed{seed}"
    checkpoint = run / "train" / "checkpoints" / "last" / "pretrained_model"
    train = Stage(
        f"train_{arm}_seed{seed}",
        [
            "srpo_lerobot.scripts.train",
            f"--config_path={cfg.policy_recipe}",
            f"--dataset.root={dataset}",
            f"--weighting={arm}",
            f"--output_dir={run / 'train'}",
            f"--seed={seed}",
            *per_batch_weighting_args(arm),
            *cfg.train_args,
        ],
        checkpoint,
        # an arm that reads no progress (bc, filtered_bc, the pace weightings) keeps its training
        # when only the scoring changes
        upstream=["score" if WEIGHTINGS[arm].reads_progress else "record"],
        resume_argv=["--resume=true"],
        partial=run / "train" / "checkpoints" / "last",
        clear=run / "train",
    )
    evaluate = Stage(
        f"eval_{arm}_seed{seed}",
        [
            "srpo_lerobot.scripts.eval",
            f"--policy.path={checkpoint}",
            f"--task={task}",
            f"--num_episodes={cfg.eval_episodes}",
            f"--seed={cfg.eval_seed}",
            f"--num_workers={cfg.num_workers}",
            f"--output_dir={run / 'eval'}",
        ],
        run / "eval" / EVAL_INFO_FILENAME,
        upstream=[train.name],
        clear=run / "eval",
        runs_sim=True,
    )
    wall = sum(runner.run(stage, run_module).seconds for stage in (train, evaluate))
    info = json.loads((run / "eval" / EVAL_INFO_FILENAME).read_text())
    return info, wall


def final_stages(info: dict) -> dict[str, int]:
    """How the evaluation episodes ended (sim stage), e.g. how many stalled before grasping."""
    stages = pd.Series([e["final_stage"] for e in info["per_episode"]])
    return {str(k): int(v) for k, v in stages.value_counts().sort_index().items()}


def awr_config_of(train_args: list[str]) -> AWRConfig:
    """The AWRConfig srpo-train builds from the benchmark's `--awr.*` train flags (parsed by
    draccus, as srpo-train parses them)."""
    args = ["--" + a.removeprefix("--awr.") for a in train_args if a.startswith("--awr.")]
    return draccus.parse(AWRConfig, args=args)


def frames_with_weights(dataset: Path, arm: str, awr: AWRConfig | None = None) -> pd.DataFrame:
    """The progress file's frames with their episode's mode and outcome and the arm's AWR weight."""
    meta = LeRobotDatasetMetadata(f"local/{dataset.name}", root=dataset)
    progress = load_progress(dataset / PROGRESS_FILENAME, meta)
    episodes = meta.episodes.to_pandas()[["episode_index", "expert_mode", "success"]]
    frames = progress.merge(episodes, on="episode_index")
    frames["weight"] = awr_frame_weights(arm, frames, awr or AWRConfig(), meta)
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


def with_truth(frames: pd.DataFrame, truth: pd.DataFrame) -> pd.DataFrame:
    """`frames` sorted by `index`, with each frame's ground-truth stage progress as a float
    column `truth` (from `sim_progress`'s one-element `sim.progress` rows)."""
    frames = frames.merge(truth, on="index").sort_values("index")
    return frames.assign(truth=np.asarray(frames["sim.progress"].tolist(), float).reshape(-1))


def weights_by_stage(frames: pd.DataFrame, truth: pd.DataFrame, task: str) -> dict[str, float]:
    """Mean AWR weight of successful episodes' frames per ground-truth sim stage: whether the
    progress model rewards the grasp as much as the approach."""
    stages = ("start", *TASKS[task].stages)
    frames = with_truth(frames, truth)
    frames = frames[frames["success"]]
    progress = frames["truth"].to_numpy()
    stage = np.minimum((progress * (len(stages) - 1)).astype(int), len(stages) - 2)
    return {
        stages[k]: float(frames["weight"].to_numpy()[stage == k].mean()) for k in np.unique(stage)
    }


def failure_weight_by_sim_progress(
    frames: pd.DataFrame, truth: pd.DataFrame, horizon: int = 10
) -> dict[str, float]:
    """Mean weight of failed episodes' frames that advance the sim's ground-truth stage within
    `horizon` steps vs those that do not: how well the progress model tells a failure's useful
    motion from the rest (1.0 = not at all), which decides whether failures help or hurt."""
    frames = with_truth(frames, truth)
    by_episode = frames.groupby("episode_index")["truth"]
    ahead = by_episode.shift(-horizon).fillna(by_episode.transform("last"))
    advancing = (ahead - frames["truth"] > 0).to_numpy()
    failed = ~frames["success"].to_numpy().astype(bool)
    weight = frames["weight"].to_numpy()
    moving, still = weight[failed & advancing], weight[failed & ~advancing]
    return {
        "advancing_frames": len(moving),
        "other_frames": len(still),
        "mean_weight_advancing": float(moving.mean()) if len(moving) else None,
        "mean_weight_other": float(still.mean()) if len(still) else None,
        # None where undefined (no such frames, or a weighting that gives failures no weight):
        # JSON has no NaN
        "ratio": float(moving.mean() / still.mean())
        if len(moving) and len(still) and still.mean() > 0
        else None,
    }


def weight_after_failure_peak(frames: pd.DataFrame, truth: pd.DataFrame) -> dict[str, float]:
    """Share of all weight on failed episodes' frames after their ground-truth stage peaks (the
    first frame within 0.02 of the episode's highest), per failure mode and in total: what a
    weighting spends on what follows a mistake, which no success shows."""
    frames = with_truth(frames, truth)
    highest = frames.groupby("episode_index")["truth"].transform("max")
    reached = (frames["truth"] >= highest - 0.02).astype(int)
    episode = frames["episode_index"]
    # strictly after the first frame at the peak
    after = reached.groupby(episode).cummax().groupby(episode).shift(1, fill_value=0).astype(bool)
    after &= ~frames["success"].astype(bool)
    total = frames["weight"].sum()
    shares = frames["weight"].where(after, 0.0).groupby(frames["expert_mode"]).sum() / total
    failed_modes = frames.loc[~frames["success"].astype(bool), "expert_mode"].unique()
    return {
        "total": float(shares.sum()),
        **{str(m): float(shares[m]) for m in sorted(failed_modes)},
    }


def failure_peaks_by_mode(frames: pd.DataFrame, truth: pd.DataFrame) -> dict[str, dict]:
    """Per failure mode, the mean step at which an episode's progress peaks and at which its
    ground-truth stage does: a progress curve that follows a failure peaks where it fails; one
    that creeps up with time peaks near the end whatever happened."""
    frames = with_truth(frames, truth)
    peaks = {}
    for mode, group in frames[~frames["success"].astype(bool)].groupby("expert_mode"):
        by_episode = [e for _, e in group.groupby("episode_index")]
        peaks[str(mode)] = {
            "episodes": len(by_episode),
            "mean_length": float(np.mean([len(e) for e in by_episode])),
            "progress_peak_step": float(np.mean([e["progress"].argmax() for e in by_episode])),
            "truth_peak_step": float(np.mean([e["truth"].argmax() for e in by_episode])),
        }
    return peaks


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
        "mean_steps_to_success": mean_steps_to_success(infos),
        "command": command,
    }


def mean_steps_to_success(infos: list[dict]) -> float | None:
    """Mean episode length of the successful evaluation episodes (None: no success)."""
    lengths = [e["length"] for i in infos for e in i["per_episode"] if e["success"]]
    return float(np.mean(lengths)) if lengths else None


def merge_with_earlier(output: Path, results: dict, analysis: dict) -> tuple[dict, dict]:
    """Keep the tasks and arms an earlier run benchmarked (one task or arm at a time), each arm
    with the command that produced it; refuse arms trained on a different recording or progress
    file of a task."""
    earlier = json.loads(output.read_text()) if output.is_file() else {}
    meta = earlier.pop("_meta", {})
    earlier_analysis = meta.get("analysis", {})
    for task in results:
        kept_arms = set(earlier.get(task, {})) - set(results[task])
        # arms that read no progress stay valid under another progress file of the recording
        kept_on_progress = {
            a for a in kept_arms if a not in WEIGHTINGS or WEIGHTINGS[a].reads_progress
        }
        for key, what, kept in (
            ("dataset_fingerprint", "recording", kept_arms),
            ("score_args", "progress file", kept_on_progress),
        ):
            before = earlier_analysis.get(task, {}).get(key)
            now = analysis[task].get(key)
            if None not in (before, now) and before != now and kept:
                raise ValueError(
                    f"{output} holds {task} arms trained on another {what} ({key} {before}, now "
                    f"{now}); re-run every arm of {task} or write to another --output"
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
    # srpo-bench regimes passes absolute recipe paths; results name them from the clone's root
    command = "srpo-bench policy " + without_repo_root(" ".join(sys.argv[1:]))
    results: dict = {}
    analysis: dict = {}
    for task in cfg.tasks:
        runner = StageRunner(cfg.work_dir / task / ".stages")
        dataset, stage_seconds = record_and_score(cfg, task, runner)
        results[task] = {}
        for arm in cfg.arms:
            infos, wall = [], 0.0
            for seed in cfg.train_seeds:
                info, seconds = train_and_eval(cfg, task, dataset, arm, seed, runner)
                infos.append(info)
                wall += seconds
            results[task][arm] = summarise_arm(infos, list(cfg.train_seeds), wall, command)
            r = results[task][arm]
            print(f"{task} {arm}: {r['success_rate']:.1%} {r['ci95']} over {r['n_episodes']}")
        analysis[task] = {"command": command}
        truth = sim_progress(dataset)
        analysed_when_run = {*PACE_WEIGHTINGS, *VALUE_WEIGHTINGS}
        for arm in (*AWR_WEIGHTINGS, *(a for a in cfg.arms if a in analysed_when_run)):
            frames = frames_with_weights(dataset, arm, awr_config_of(cfg.train_args))
            analysis[task][f"{arm}_weights_by_expert_mode"] = weights_by_mode(frames)
            analysis[task][f"{arm}_weight_share_of_failed_episodes"] = float(
                frames.loc[~frames["success"], "weight"].sum() / frames["weight"].sum()
            )
            analysis[task][f"{arm}_weight_of_successes_by_sim_stage"] = weights_by_stage(
                frames, truth, task
            )
            analysis[task][f"{arm}_failure_weight_by_sim_progress"] = (
                failure_weight_by_sim_progress(frames, truth)
            )
            analysis[task][f"{arm}_weight_after_failure_peak"] = weight_after_failure_peak(
                frames, truth
            )
            analysis[task][f"{arm}_success_pace"] = success_pace(
                frames, frames["success"].to_numpy(dtype=bool)
            )
        # progress peaks do not depend on the arm: the last arm's frames serve
        analysis[task]["failure_peaks_by_mode"] = failure_peaks_by_mode(frames, truth)
        analysis[task] |= {
            "dataset_fingerprint": dataset_fingerprint(
                LeRobotDatasetMetadata(f"local/{dataset.name}", root=dataset)
            ),
            "score_args": cfg.score_args,
            "record_s": stage_seconds["record"],
            "score_s": stage_seconds["score"],
        }
    results, analysis = merge_with_earlier(cfg.output, results, analysis)
    payload = {
        **results,
        "_meta": {
            "command": command,
            "policy_recipe": repo_relative(cfg.policy_recipe),
            "train_args": cfg.train_args,
            "eval_seed": cfg.eval_seed,
            "num_episodes": cfg.num_episodes,
            "device": device_description(recipe_torch_device(cfg.policy_recipe, cfg.train_args)),
            "cpu_count": os.cpu_count(),
            "analysis": analysis,
            "goals": {task: goals(arms) for task, arms in results.items()},
        },
    }
    write_json_atomically(cfg.output, payload)
    write_text_atomically(cfg.output.with_suffix(".md"), markdown(results))
    print(f"wrote {cfg.output} and {cfg.output.with_suffix('.md')}")
