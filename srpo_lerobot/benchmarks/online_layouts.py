"""srpo-bench online_layouts: online SRPO in the paper's batch setting, measured on held-out layouts.

    python -m srpo_lerobot.scripts.bench online_layouts --seed=0 [--tasks='[put_apple,put_pear]']

Per task: (1) record --demos clean demonstrations, each on its own layout (srpo-record); (2) train
srpo_tokens on them (the one-shot recipe, policies/srpo_tokens_one_shot.yaml: a few-shot policy
that succeeds on some unseen layouts and not on others); (3) fit the world-model encoder on a
small mixed recording, as `srpo-bench online` does; (4) per method and online seed, srpo-online
from that checkpoint: each round M = --groups_per_round layouts of the training pool (the demos'
layouts plus new ones) x G = --group_size rollouts, failures graded against the success clusters
of the whole batch, all-failure groups kept when graded (--keep_failed_groups=auto); the policy
is measured before round 0 and every --eval_every rounds on --heldout_layouts layouts drawn
apart from the training pool (the same for every method and seed), one greedy rollout each.
Methods: `srpo`, `grpo` (binary rewards) and `srpo_fixed_refs` (failures graded against the
demonstrations, a recorded dataset of successes, instead of the batch: the paper's Fig. 9).
rounds_to_X: the first measured round whose held-out success, averaged over the online seeds,
reaches X (null if none). Writes bench/results/online_layouts.json and .png. Stages are reused
only when everything that decides them is unchanged (utils.stages); interrupted runs resume.
"""

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from lerobot.configs import PreTrainedConfig, parser

from sim_xarm7.recording import plan_episode
from srpo_lerobot.benchmarks.online import (
    PHASES,
    Method,
    check_methods_and_seeds,
    run_online_stage,
    world_model,
)
from srpo_lerobot.policies.srpo_tokens.configuration_srpo_tokens import GREEDY_DECODINGS
from srpo_lerobot.rewards.srpo.clusters import ClusterConfig
from srpo_lerobot.rewards.srpo.encoders.world_model import WorldModelConfig
from srpo_lerobot.rl.online.configuration import OnlineConfig
from srpo_lerobot.rl.online.groups import check_keep_failed_groups
from srpo_lerobot.rl.online.grpo import check_loss_mean_flag
from srpo_lerobot.scripts.bench import run_module
from srpo_lerobot.utils.atomic_files import write_json_atomically
from srpo_lerobot.utils.cli import configure_logging, stop_on_sigterm
from srpo_lerobot.utils.machine import device_description
from srpo_lerobot.utils.paths import POLICY_RECIPES, repo_relative
from srpo_lerobot.utils.stages import Stage, StageRunner
from srpo_lerobot.viz.plots import save_figure

FEW_SHOT_RECIPE = POLICY_RECIPES / "srpo_tokens_one_shot.yaml"
DEMO_MIX = '{"clean": 1.0}'


@dataclass(frozen=True)
class LayoutsMethod(Method):
    # Grade failures against the recorded demonstrations instead of the batch's successes.
    fixed_references: bool = False


METHODS = {
    "srpo": LayoutsMethod("srpo"),
    "grpo": LayoutsMethod("binary"),
    "srpo_fixed_refs": LayoutsMethod("srpo", fixed_references=True),
}
THRESHOLDS = (0.8, 0.9)


@dataclass
class OnlineLayoutsBenchConfig:
    tasks: list[str] = field(default_factory=lambda: ["put_apple", "put_pear"])
    seed: int = 0
    # Everything the benchmark builds (demonstrations, checkpoints, runs) goes here.
    work_dir: Path = Path("outputs/bench_online_layouts")
    output: Path = Path("bench/results/online_layouts.json")
    image_size: int = 96
    # Clean demonstrations for the few-shot policy, each on its own layout.
    demos: int = 8
    sft_steps: int = 2000
    sft_batch_size: int = 16
    # The few-shot SFT's srpo-train recipe; policies/srpo_tokens_few_shot_keypoints.yaml adds the
    # keypoint state a perception stack reports to the cameras, srpo_tokens_few_shot_state.yaml
    # reads that state and the joints alone (no camera; many times faster on a CPU).
    sft_recipe: Path = FEW_SHOT_RECIPE
    encoder_episodes: int = 10
    world_model_steps: int = 500
    # Rounds; with eval_every=5, 41 rounds measure the policy after 0, 5, ..., 40 updates.
    rounds: int = 41
    # M layouts x G rollouts per round (the paper: 64 x 8). 8 x 4 on 2 cores: 8 layouts make a
    # batch with a success (what grades all-failure groups) likely; 32 rollouts a round took
    # some 100 s there (docs/benchmarks/online.md), 8 x 8 twice that.
    groups_per_round: int = 8
    group_size: int = 4
    # Training pool per task: the demos' layouts plus new ones, initial_states in all.
    initial_states: int = 64
    heldout_layouts: int = 32
    eval_every: int = 5
    # Held-out rollouts' temperature (0: greedy decoding).
    heldout_temperature: float = 0.0
    # How greedy rollouts decode the tokens (srpo_tokens' greedy_decoding, set on the few-shot
    # policy for the online runs; the SFT does not depend on it): "argmax" or "mean" (the
    # expected action over the bins: on put_apple's 100 held-out layouts of the policy benchmark
    # 21 against 14 and 17 against 10 with two state starts, docs/benchmarks/online.md).
    heldout_decoding: str = "argmax"
    temperature: float = 0.4
    epochs: int = 2
    loss_mean: str = "rollout"
    keep_failed_groups: str = "auto"
    clusters: ClusterConfig = field(default_factory=ClusterConfig)
    methods: list[str] = field(default_factory=lambda: ["srpo", "grpo", "srpo_fixed_refs"])
    online_seeds: list[int] = field(default_factory=lambda: [0, 1, 2, 3, 4, 5])
    num_workers: int = 2

    def validate(self) -> None:
        check_methods_and_seeds(self.methods, METHODS, self.online_seeds)
        if not 1 <= self.demos <= self.initial_states:
            raise ValueError(
                f"need 1 <= --demos ({self.demos}) <= --initial_states ({self.initial_states})"
            )
        if self.heldout_layouts < 32:
            raise ValueError(
                f"--heldout_layouts={self.heldout_layouts}: measure on >= 32 held-out layouts"
            )
        if self.eval_every < 1:
            raise ValueError(f"--eval_every={self.eval_every} must be >= 1")
        if not Path(self.sft_recipe).is_file():
            raise ValueError(
                f"--sft_recipe={self.sft_recipe} does not exist; pass a srpo-train recipe such as "
                f"{repo_relative(FEW_SHOT_RECIPE)}"
            )
        check_loss_mean_flag(self.loss_mean)
        check_keep_failed_groups(self.keep_failed_groups)
        if self.heldout_decoding not in GREEDY_DECODINGS:
            raise ValueError(
                f"--heldout_decoding must be one of {GREEDY_DECODINGS}, got {self.heldout_decoding!r}"
            )


def demo_layouts(task: str, seed: int, demos: int) -> list[int]:
    """The env seeds srpo-record gives the demonstrations (episode i's from (seed, i))."""
    return [plan_episode(i, (task,), {"clean": 1.0}, seed).env_seed for i in range(demos)]


def training_layouts(task: str, seed: int, demos: int, count: int) -> list[int]:
    """The training pool: the demonstrations' layouts, then new ones (distinct)."""
    layouts = demo_layouts(task, seed, demos)
    rng = np.random.default_rng([seed, 0x1A7])
    while len(layouts) < count:
        layout = int(rng.integers(0, 2**31 - 1))
        if layout not in layouts:
            layouts.append(layout)
    return layouts


def few_shot_checkpoint(cfg: OnlineLayoutsBenchConfig, task: str, runner: StageRunner):
    """Record the demonstrations and train srpo_tokens on them; (pretrained_model, demos)."""
    work = runner.state_dir.parent
    demo, sft = work / "demos", work / "few_shot"
    checkpoint = sft / "checkpoints" / "last" / "pretrained_model"
    record = Stage(
        "demos",
        [
            "srpo_lerobot.scripts.record",
            f"--task={task}",
            f"--num_episodes={cfg.demos}",
            f"--mix={DEMO_MIX}",
            f"--dataset.root={demo}",
            f"--image_size={cfg.image_size}",
            f"--seed={cfg.seed}",
            f"--num_workers={cfg.num_workers}",
        ],
        demo / "meta" / "info.json",
        clear=demo,
        runs_sim=True,
    )
    train = Stage(
        "few_shot",
        [
            "srpo_lerobot.scripts.train",
            f"--config_path={cfg.sft_recipe}",
            "--policy.discover_packages_path=srpo_lerobot.policies.srpo_tokens",
            f"--dataset.root={demo}",
            f"--steps={cfg.sft_steps}",
            f"--batch_size={cfg.sft_batch_size}",
            f"--save_freq={cfg.sft_steps}",
            f"--output_dir={sft}",
            f"--seed={cfg.seed}",
        ],
        checkpoint,
        upstream=["demos"],
        clear=sft,
    )
    for stage in (record, train):
        runner.run(stage, run_module)
    return checkpoint, demo


def run_layouts_method(
    cfg: OnlineLayoutsBenchConfig,
    task: str,
    checkpoint: Path,
    encoder: Path | None,
    references: Path | None,
    pool: list[int],
    method: LayoutsMethod,
    online_seed: int,
    runner: StageRunner,
    name: str,
) -> list[dict]:
    """One method at one online seed in the batch setting (reused only with equal settings)."""
    out = runner.state_dir.parent / f"{name}_seed{online_seed}"
    policy = PreTrainedConfig.from_pretrained(checkpoint)
    policy.pretrained_path = checkpoint
    policy.greedy_decoding = cfg.heldout_decoding
    online = OnlineConfig(
        task=task,
        policy=policy,
        output_dir=out,
        seed=online_seed,
        rounds=cfg.rounds,
        group_size=cfg.group_size,
        groups_per_round=cfg.groups_per_round,
        env_seeds=pool,
        reward=method.reward,
        failure_scale=method.failure_scale,
        video_camera=method.video_camera,
        temperature=cfg.temperature,
        epochs=cfg.epochs,
        loss_mean=cfg.loss_mean,
        encoder=WorldModelConfig(path=str(encoder) if encoder else None),
        clusters=cfg.clusters,
        keep_failed_groups=cfg.keep_failed_groups,
        reference_root=references,
        eval_every=cfg.eval_every,
        heldout_layouts=cfg.heldout_layouts,
        # the same held-out layouts for every method and online seed
        heldout_seed=cfg.seed,
        heldout_temperature=cfg.heldout_temperature,
        num_workers=cfg.num_workers,
    )
    upstream = ["few_shot", *([f"world_model_{method.video_camera}"] if encoder else [])]
    upstream += ["demos"] if references else []
    return run_online_stage(runner, f"online_{name}_seed{online_seed}", online, upstream)


def plot_heldout_by_round(results: dict, path: Path, levels) -> Path:
    """Held-out success per measured round, mean over the online seeds (line) and each seed
    (faint), one panel per task; `levels` dashed."""
    tasks = sorted(t for t in results if not t.startswith("_"))
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.4), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        for i, (method, run) in enumerate(sorted(results[task].items())):
            for seed_run in run["runs"].values():
                ax.plot(
                    seed_run["rounds"],
                    seed_run["heldout_success_by_round"],
                    color=f"C{i}",
                    alpha=0.2,
                    lw=0.8,
                )
            ax.plot(
                run["rounds"],
                run["heldout_success_by_round"],
                "o-",
                color=f"C{i}",
                label=f"{method} (mean of {len(run['seeds'])} seeds)",
            )
        for level in levels:
            ax.axhline(level, color="grey", lw=0.8, ls="--")
        ax.set_title(task)
        ax.set_xlabel("round (policy before its update)")
        ax.set_ylabel("held-out success")
        ax.set_ylim(-0.02, 1.02)
        ax.legend(fontsize=7, loc="lower right")
    return save_figure(fig, path)


def first_round_reaching(rounds: list[int], success: list[float], threshold: float):
    return next((r for r, s in zip(rounds, success, strict=True) if s >= threshold), None)


def heldout_curve(log: list[dict]) -> tuple[list[int], list[float]]:
    measured = [e for e in log if "heldout_success" in e]
    return [e["round"] for e in measured], [e["heldout_success"] for e in measured]


def summarise_layouts(logs: dict[int, list[dict]]) -> dict:
    """One method over its online seeds: mean held-out success per measured round (over the
    rounds every seed measured), rounds to 80 / 90 percent, each seed's own figures."""
    curves = {seed: heldout_curve(log) for seed, log in logs.items()}
    count = min(len(rounds) for rounds, _ in curves.values())
    rounds = next(iter(curves.values()))[0][:count]
    success = [float(np.mean([s[i] for _, s in curves.values()])) for i in range(count)]
    phases = [*PHASES, "heldout"]
    per_phase = {
        p: float(
            np.mean(
                [e["timings_s"][p] for log in logs.values() for e in log if p in e["timings_s"]]
            )
        )
        for p in phases
    }
    return {
        "heldout_success_by_round": success,
        "rounds": rounds,
        **{
            f"rounds_to_{round(100 * t)}": first_round_reaching(rounds, success, t)
            for t in THRESHOLDS
        },
        **{
            f"by_seed_rounds_to_{round(100 * t)}": [
                first_round_reaching(r, s, t) for r, s in curves.values()
            ]
            for t in THRESHOLDS
        },
        "wall_time_s": float(
            sum(sum(e["timings_s"].values()) for log in logs.values() for e in log)
        ),
        # mean seconds per round of each phase; `heldout` per measurement
        "seconds_per_round": per_phase,
        "seeds": list(logs),
        "runs": {
            str(seed): {
                "heldout_success_by_round": curves[seed][1],
                "rounds": curves[seed][0],
                "train_success_by_round": [e["success_rate"] for e in log],
                "groups_kept_by_round": [e["groups_kept"] for e in log],
                "groups_kept_without_success_by_round": [
                    e.get("groups_kept_without_success") for e in log
                ],
                "clusters_by_round": [e["clusters"] for e in log],
            }
            for seed, log in logs.items()
        },
    }


@parser.wrap()
def main(cfg: OnlineLayoutsBenchConfig) -> None:
    configure_logging()
    stop_on_sigterm()
    cfg.validate()
    results: dict = {}
    began = time.perf_counter()
    for task in cfg.tasks:
        runner = StageRunner(cfg.work_dir / task / ".stages")
        checkpoint, demos = few_shot_checkpoint(cfg, task, runner)
        pool = training_layouts(task, cfg.seed, cfg.demos, cfg.initial_states)
        results[task] = {}
        for name in cfg.methods:
            method = METHODS[name]
            srpo = method.reward == "srpo"
            encoder = world_model(cfg, task, runner, method.video_camera) if srpo else None
            references = demos if method.fixed_references else None
            logs = {
                seed: run_layouts_method(
                    cfg, task, checkpoint, encoder, references, pool, method, seed, runner, name
                )
                for seed in cfg.online_seeds
            }
            results[task][name] = summarise_layouts(logs)
            start = [log[0]["heldout_success"] for log in logs.values()]
            print(
                f"{task} {name}: held-out success at round 0 {start}, rounds to 80 percent "
                f"by seed {results[task][name]['by_seed_rounds_to_80']}"
            )
    results["_meta"] = {
        "command": "srpo-bench online_layouts " + " ".join(sys.argv[1:]),
        "device": device_description("cpu"),
        "settings": {
            k: (repo_relative(v) if isinstance(v, Path) else v)
            for k, v in vars(cfg).items()
            if k != "clusters"
        }
        | {"clusters": vars(cfg.clusters)},
        "heldout": "one greedy rollout per held-out layout"
        if cfg.heldout_temperature == 0
        else f"one rollout per held-out layout at temperature {cfg.heldout_temperature}",
        "wall_time_s": time.perf_counter() - began,
    }
    write_json_atomically(cfg.output, results)
    plot_heldout_by_round(results, cfg.output.with_suffix(".png"), THRESHOLDS)
    print(f"wrote {cfg.output} (+ .png) in {time.perf_counter() - began:.0f} s")


if __name__ == "__main__":
    main()
