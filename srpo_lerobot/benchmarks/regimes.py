"""srpo-bench regimes: does SRPO's progress pay where a dense signal should matter?

    srpo-bench regimes --seed=0 [--regimes='[scarce,operator,paper_mix]'] [--tasks='[put_apple]']

Each regime is a recording recipe (`paper_mix`: srpo-record's default 7:3 mix; `scarce`:
datasets/scarce.yaml, 20 % successes and near misses; `operator`: datasets/operator.yaml, 70 %
successes mostly from an imperfect operator). Per regime this runs `srpo-bench policy` with that
recipe (same policy recipe, arms, training seeds and evaluation seeds; every stage under the
project's reuse rule) and collects the arms' success rates, 95 % intervals and mean steps to
success into bench/results/regimes.{json,md,png}.
"""

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs import parser

from srpo_lerobot.scripts.bench import run_cli
from srpo_lerobot.training.weighting import DEFAULT_WEIGHTING
from srpo_lerobot.utils.atomic_files import write_json_atomically, write_text_atomically
from srpo_lerobot.utils.cli import configure_logging, stop_on_sigterm
from srpo_lerobot.utils.machine import device_description, recipe_torch_device
from srpo_lerobot.utils.paths import DATASET_RECIPES, POLICY_RECIPES
from srpo_lerobot.viz.plots import plot_regimes

# regime -> srpo-record recipe (None: srpo-record's default mix, the paper's)
REGIMES: dict[str, Path | None] = {
    "paper_mix": None,
    "scarce": DATASET_RECIPES / "scarce.yaml",
    "operator": DATASET_RECIPES / "operator.yaml",
}
ARM_KEYS = ("success_rate", "ci95", "n_episodes", "seeds", "mean_steps_to_success", "wall_time_s",
            "success_by_seed", "final_stages")  # fmt: skip


@dataclass
class RegimesBenchConfig:
    regimes: list[str] = field(default_factory=lambda: list(REGIMES))
    tasks: list[str] = field(default_factory=lambda: ["put_apple", "select_card"])
    arms: list[str] = field(
        default_factory=lambda: ["bc", "filtered_bc", "awr", DEFAULT_WEIGHTING, "rabc", "recap"]
    )
    train_seeds: list[int] = field(default_factory=lambda: [0, 1])
    seed: int = 0
    # Episodes per task and regime.
    num_episodes: int = 200
    eval_episodes: int = 100
    policy_recipe: Path = POLICY_RECIPES / "act_state_bench.yaml"
    score_args: list[str] = field(default_factory=lambda: ["--advantage.horizon=10"])
    train_args: list[str] = field(default_factory=list)
    work_dir: Path = Path("outputs/bench_regimes")
    output: Path = Path("bench/results/regimes.json")
    num_workers: int = 2


def flag_list(values: list) -> str:
    return "[" + ",".join(map(str, values)) + "]"


def policy_bench_args(cfg: RegimesBenchConfig, regime: str) -> list[str]:
    """`srpo-bench policy`'s flags for one regime (its own work dir and result file)."""
    recipe = REGIMES[regime]
    work = cfg.work_dir / regime
    return [
        "policy",
        f"--tasks={flag_list(cfg.tasks)}",
        f"--arms={flag_list(cfg.arms)}",
        f"--train_seeds={flag_list(cfg.train_seeds)}",
        f"--seed={cfg.seed}",
        f"--num_episodes={cfg.num_episodes}",
        f"--eval_episodes={cfg.eval_episodes}",
        f"--policy_recipe={cfg.policy_recipe}",
        f"--score_args={flag_list(cfg.score_args)}",
        f"--train_args={flag_list(cfg.train_args)}",
        *([f"--dataset_recipe={recipe}"] if recipe else []),
        f"--work_dir={work}",
        f"--output={work / 'policy.json'}",
        f"--num_workers={cfg.num_workers}",
    ]


def collect(policy_results: dict, arms: list[str]) -> dict:
    """{task: {arm: the regimes schema's keys}} from one regime's srpo-bench policy file."""
    return {
        task: {arm: {k: entry[arm].get(k) for k in ARM_KEYS} for arm in arms if arm in entry}
        for task, entry in policy_results.items()
        if task != "_meta"
    }


def merge_with_earlier(
    output: Path, results: dict, command: str, analysis: dict | None = None
) -> tuple[dict, dict, dict]:
    """Keep the regimes an earlier run of this file measured (one regime, task set or arm set at
    a time), each with the command that measured it and its analysis; a regime run again is
    replaced whole. Returns (results, commands, analysis) by regime."""
    earlier = json.loads(output.read_text()) if output.is_file() else {}
    meta = earlier.pop("_meta", {})
    commands = {r: meta.get("commands", {}).get(r, meta.get("command")) for r in earlier}
    merged = {**earlier, **results}
    commands |= dict.fromkeys(results, command)
    analyses = {**meta.get("analysis", {}), **(analysis or {})}
    return merged, commands, {r: analyses.get(r, {}) for r in merged}


def goals(results: dict, default: str = DEFAULT_WEIGHTING) -> dict:
    """The issue's goals per regime and task for the default weighting, and for every other
    weighting that was run besides BC and filtered BC (candidates for the default), each against
    filtered BC: scarce, above filtered BC with disjoint 95 % intervals; operator, mean steps to
    success at most 0.8x filtered BC's with success not below filtered BC's lower bound."""
    verdict: dict = {}
    for regime, tasks in results.items():
        for task, arms in tasks.items():
            if "filtered_bc" not in arms:
                continue
            fbc = arms["filtered_bc"]
            others = sorted(a for a in arms if a not in (default, "bc", "filtered_bc"))
            for weighting in (w for w in (default, *others) if w in arms):
                ours = arms[weighting]
                if regime == "scarce":
                    ok = ours["ci95"][0] > fbc["ci95"][1]
                    name = f"{weighting}_above_filtered_bc_disjoint_ci"
                elif regime == "operator":
                    steps, fbc_steps = ours["mean_steps_to_success"], fbc["mean_steps_to_success"]
                    ok = (
                        steps is not None
                        and fbc_steps is not None
                        and steps <= 0.8 * fbc_steps
                        and ours["success_rate"] >= fbc["ci95"][0]
                    )
                    name = f"{weighting}_steps_at_most_0.8x_filtered_bc_and_success_not_below"
                else:
                    continue
                verdict.setdefault(regime, {}).setdefault(task, {})[name] = bool(ok)
    return verdict


def markdown(results: dict) -> str:
    lines = [
        "| regime | task | arm | success [95 % Wilson] | episodes | mean steps to success |",
        "|---|---|---|---|---|---|",
    ]
    for regime, tasks in results.items():
        for task, arms in tasks.items():
            for arm, r in arms.items():
                lo, hi = r["ci95"]
                steps = r["mean_steps_to_success"]
                lines.append(
                    f"| {regime} | {task} | {arm} | {r['success_rate']:.1%} [{lo:.1%}, {hi:.1%}] "
                    f"| {r['n_episodes']} | {'-' if steps is None else f'{steps:.1f}'} |"
                )
    return "\n".join(lines) + "\n"


@parser.wrap()
def main(cfg: RegimesBenchConfig) -> None:
    configure_logging()
    stop_on_sigterm()
    unknown = sorted(set(cfg.regimes) - set(REGIMES))
    if unknown:
        raise ValueError(f"--regimes: unknown {unknown}; choose from {list(REGIMES)}")
    command = "srpo-bench regimes " + " ".join(sys.argv[1:])
    results, analysis = {}, {}
    for regime in cfg.regimes:
        run_cli("srpo_lerobot.scripts.bench", policy_bench_args(cfg, regime))
        policy_file = json.loads((cfg.work_dir / regime / "policy.json").read_text())
        results[regime] = collect(policy_file, cfg.arms)
        # where each AWR arm's weight went (per expert mode, per sim stage, on failures)
        analysis[regime] = policy_file["_meta"].get("analysis", {})
    results, commands, analysis = merge_with_earlier(cfg.output, results, command, analysis)
    payload = {
        **results,
        "_meta": {
            "command": command,
            "commands": commands,
            "default_weighting": DEFAULT_WEIGHTING,
            "goals": goals(results),
            "recipes": {r: None if REGIMES[r] is None else REGIMES[r].name for r in results},
            "policy_recipe": cfg.policy_recipe.name,
            "score_args": cfg.score_args,
            "device": device_description(recipe_torch_device(cfg.policy_recipe, cfg.train_args)),
            "analysis": analysis,
        },
    }
    write_json_atomically(cfg.output, payload)
    verdicts = [
        f"- {regime} {task}: {name}: {'yes' if ok else 'NO'}"
        for regime, tasks in payload["_meta"]["goals"].items()
        for task, checks in tasks.items()
        for name, ok in checks.items()
    ]
    table = markdown(results) + ("\nGoals:\n\n" + "\n".join(verdicts) + "\n" if verdicts else "")
    write_text_atomically(cfg.output.with_suffix(".md"), table)
    plot_regimes(results, cfg.output.with_suffix(".png"))
    print(f"wrote {cfg.output} (+ .md, .png)")


if __name__ == "__main__":
    main()
