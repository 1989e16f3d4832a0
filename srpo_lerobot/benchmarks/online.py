"""srpo-bench online: online SRPO vs plain GRPO from the same one-shot policy, same seeds.

    python -m srpo_lerobot.scripts.bench online --seed=0 [--tasks='[put_apple,put_pear]'] [--rounds=80]

Per task: (1) record one clean demonstration (srpo-record); (2) train srpo_tokens on it alone
(srpo-train with policies/srpo_tokens_one_shot.yaml, BC: the paper's one-shot SFT); (3) record a
small mixed dataset and fit the embedded world model on it (labels unused, one per camera the
methods embed) as the progress model's video encoder; (4) run srpo-online from the one-shot
checkpoint once per method (METHODS, default srpo, srpo_sim_progress, grpo: --reward=srpo, the
paper's reward on the front camera; srpo_wrist on the wrist camera; srpo_batch_scale with the
batch's failure scale; --reward=sim_progress, privileged: SRPO with the sim ranking the failures;
--reward=binary, GRPO), with the same seeds (same initial states, the demonstration's layout
first, and the same sampling seeds).
Each method runs once per --online_seeds seed. Every stage skips what is already on disk and
srpo-online resumes, so an interrupted benchmark continues. The success rate of a round is that of
its own G x groups sampled rollouts (before that round's update), averaged over the online seeds;
rounds_to_X is the first round whose trailing mean over --window_rounds rounds reaches X (one
round of 16 rollouts has a 95 % interval some 45 points wide, so a single lucky round would decide
it); round 0 is the one-shot policy itself; null if none did. Each seed's own figures are under
"runs". Writes bench/results/online.json and online.png (success per round and its trailing mean).
"""

import json
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from lerobot.configs import PreTrainedConfig, parser

from sim_xarm7.recording import plan_episode
from srpo_lerobot.datasets.episodes import DatasetConfig, EpisodeReader
from srpo_lerobot.rewards.srpo.encoders.world_model import WorldModelConfig, fit_world_model
from srpo_lerobot.rl.online.configuration import ADDED_SETTINGS, OnlineConfig
from srpo_lerobot.rl.online.grpo import check_loss_mean_flag
from srpo_lerobot.rl.online.loop import CONFIG_FILE, LOG_FILE, run_online
from srpo_lerobot.scripts.bench import run_module
from srpo_lerobot.utils.atomic_files import write_json_atomically
from srpo_lerobot.utils.cli import configure_logging, stop_on_sigterm
from srpo_lerobot.utils.machine import device_description
from srpo_lerobot.utils.paths import POLICY_RECIPES
from srpo_lerobot.utils.stages import Stage, StageRunner, describe
from srpo_lerobot.viz.plots import plot_success_by_round

ONE_SHOT_RECIPE = POLICY_RECIPES / "srpo_tokens_one_shot.yaml"


@dataclass(frozen=True)
class Method:
    """One compared arm: srpo-online's --reward, --failure_scale and --video_camera."""

    reward: str
    failure_scale: str = "failures"
    # The camera SRPO's reward embeds; the world model is fitted on this camera's frames.
    video_camera: str = "front"


# srpo_wrist embeds the wrist camera (where a carried apple fills the view); srpo_batch_scale takes
# z's sigma over the whole batch (trajectory_rewards), not the paper's failures-only sigma;
# srpo_sim_progress ranks failures by the sim's ground truth (privileged: an encoder's upper bound).
METHODS = {
    "srpo": Method("srpo"),
    "srpo_wrist": Method("srpo", video_camera="wrist"),
    "srpo_batch_scale": Method("srpo", "batch"),
    "srpo_sim_progress": Method("sim_progress"),
    "grpo": Method("binary"),
}
THRESHOLDS = (0.8, 0.9)
PHASES = ("rollout", "reward", "update", "checkpoint")  # srpo-online's timings per round


@dataclass
class OnlineBenchConfig:
    tasks: list[str] = field(default_factory=lambda: ["put_apple", "put_pear"])
    seed: int = 0
    # Everything the benchmark builds (demonstrations, checkpoints, runs) goes here.
    work_dir: Path = Path("outputs/bench_online")
    output: Path = Path("bench/results/online.json")
    image_size: int = 96
    # One-shot SFT (the loss is ~0.1 nat per token by 2,000 steps on the one demonstration).
    sft_steps: int = 2000
    sft_batch_size: int = 16
    # Episodes recorded (paper failure mix) to fit the world-model encoder on.
    encoder_episodes: int = 10
    world_model_steps: int = 500
    # Online rounds; the rest of the online recipe is srpo-online's defaults unless set here.
    rounds: int = 80
    group_size: int = 16
    # Initial states: the demonstration's layout plus (initial_states - 1) new ones. The one-shot
    # policy never succeeds on a layout it has not seen (below), so such groups carry no signal
    # for either method (the success band skips them): by default only the demonstrated layout.
    groups_per_round: int = 1
    initial_states: int = 1
    # Rollout sampling temperature. The paper's 1.6 is for a VLA pre-trained on large data; the
    # one-shot srpo_tokens policy on put_apple's demonstration layout succeeds greedily (1/1) and
    # in 7/16 sampled rollouts at 0.2, 9/16 at 0.4, 3/16 at 0.7, 2/16 at 1.0, 1/16 at 1.6; on 7
    # unseen layouts 0/1 greedy and 0/16 at every temperature <= 0.7 (1/16 on one at 1.0). 0.4
    # starts near the paper's one-shot success (48.9 percent).
    temperature: float = 0.4
    epochs: int = 2
    # srpo-online's --loss_mean for every method (rollout: GRPO's per-rollout mean; token: DAPO's).
    loss_mean: str = "rollout"
    # Which methods to run (e.g. one per process, side by side; a later run with all merges).
    methods: list[str] = field(default_factory=lambda: ["srpo", "srpo_sim_progress", "grpo"])
    # srpo-online seeds (rollout sampling, minibatch order) per method, all from the same one-shot
    # policy: one run of 16 rollouts a round is too noisy to rank two methods by (on put_apple the
    # seed-0 runs of SRPO and GRPO cross each other several times). The methods are compared on
    # the mean success over these seeds; each seed's own curve is kept under "runs".
    online_seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    # rounds_to_X reads the trailing mean success over this many rounds.
    window_rounds: int = 5
    num_workers: int = 2


def one_shot_checkpoint(cfg: OnlineBenchConfig, task: str, runner: StageRunner) -> Path:
    """Record one clean demonstration and train srpo_tokens on it; returns `pretrained_model`."""
    work = runner.state_dir.parent
    demo, sft = work / "demo", work / "one_shot"
    checkpoint = sft / "checkpoints" / "last" / "pretrained_model"
    record = Stage(
        "demo",
        [
            "srpo_lerobot.scripts.record",
            f"--task={task}",
            "--num_episodes=1",
            '--mix={"clean": 1.0}',
            f"--dataset.root={demo}",
            f"--image_size={cfg.image_size}",
            f"--seed={cfg.seed}",
            "--num_workers=0",
        ],
        demo / "meta" / "info.json",
        clear=demo,
        runs_sim=True,
    )
    train = Stage(
        "one_shot",
        [
            "srpo_lerobot.scripts.train",
            f"--config_path={ONE_SHOT_RECIPE}",
            "--policy.discover_packages_path=srpo_lerobot.policies.srpo_tokens",
            f"--dataset.root={demo}",
            f"--steps={cfg.sft_steps}",
            f"--batch_size={cfg.sft_batch_size}",
            f"--save_freq={cfg.sft_steps}",
            f"--output_dir={sft}",
            f"--seed={cfg.seed}",
        ],
        checkpoint,
        upstream=["demo"],
        clear=sft,
    )
    for stage in (record, train):
        runner.run(stage, run_module)
    return checkpoint


def world_model(cfg: OnlineBenchConfig, task: str, runner: StageRunner, camera: str) -> Path:
    """The progress model's encoder for one camera, fitted self-supervised on a small mixed
    recording."""
    work = runner.state_dir.parent
    data, out = work / "encoder_data", work / f"world_model_{camera}"
    record = Stage(
        "encoder_data",
        [
            "srpo_lerobot.scripts.record",
            f"--task={task}",
            f"--num_episodes={cfg.encoder_episodes}",
            f"--dataset.root={data}",
            f"--image_size={cfg.image_size}",
            f"--seed={cfg.seed + 1}",
            f"--num_workers={cfg.num_workers}",
        ],
        data / "meta" / "info.json",
        clear=data,
        runs_sim=True,
    )
    fit_cfg = WorldModelConfig(steps=cfg.world_model_steps)
    fit = Stage(
        f"world_model_{camera}",
        describe("fit_world_model", config=fit_cfg, camera=camera, seed=cfg.seed),
        out / "model.safetensors",
        upstream=["encoder_data"],
        clear=out,
    )

    def fit_encoder(_: list[str]) -> None:
        reader = EpisodeReader(DatasetConfig(root=data, camera=camera), require_labels=False)
        fit_world_model(fit_cfg, reader, out, seed=cfg.seed)

    runner.run(record, run_module)
    runner.run(fit, fit_encoder)
    return out


def trailing_mean(success_by_round: list[float], window: int) -> list[float]:
    """Mean success over each round and the (window - 1) rounds before it (fewer at the start)."""
    return [
        float(np.mean(success_by_round[max(0, i - window + 1) : i + 1]))
        for i in range(len(success_by_round))
    ]


def rounds_to(success_by_round: list[float], threshold: float, window: int = 1) -> int | None:
    """First round (>= window - 1) whose trailing mean over `window` rounds reaches `threshold`."""
    smoothed = trailing_mean(success_by_round, window)
    return next((i for i, s in enumerate(smoothed) if i >= window - 1 and s >= threshold), None)


def summarise_seeds(logs: dict[int, list[dict]], window: int) -> dict:
    """One method over several online seeds: rounds_to_X on the mean success per round (over
    the rounds every seed completed), plus each seed's own summary."""
    runs = {seed: summarise(log, window) for seed, log in logs.items()}
    rounds = min(len(run["success_by_round"]) for run in runs.values())
    success = [
        float(np.mean([run["success_by_round"][i] for run in runs.values()])) for i in range(rounds)
    ]
    return {
        "success_by_round": success,
        **{f"rounds_to_{round(100 * t)}": rounds_to(success, t, window) for t in THRESHOLDS},
        "window_rounds": window,
        "success_trailing_mean": trailing_mean(success, window),
        "wall_time_s": float(sum(run["wall_time_s"] for run in runs.values())),
        "seconds_per_round_by_phase": {
            p: float(np.mean([run["seconds_per_round_by_phase"][p] for run in runs.values()]))
            for p in PHASES
        },
        "seeds": list(runs),
        **{
            f"rounds_to_{round(100 * t)}_by_seed": [
                run[f"rounds_to_{round(100 * t)}"] for run in runs.values()
            ]
            for t in THRESHOLDS
        },
        "runs": {str(seed): run for seed, run in runs.items()},
    }


def summarise(log: list[dict], window: int) -> dict:
    success = [entry["success_rate"] for entry in log]
    per_phase = {p: float(np.mean([e["timings_s"][p] for e in log])) for p in PHASES}
    return {
        "success_by_round": success,
        **{f"rounds_to_{round(100 * t)}": rounds_to(success, t, window) for t in THRESHOLDS},
        "window_rounds": window,
        "success_trailing_mean": trailing_mean(success, window),
        "wall_time_s": float(sum(sum(e["timings_s"].values()) for e in log)),
        "seconds_per_round_by_phase": per_phase,
        "clusters_by_round": [e["clusters"] for e in log],
        "reward_std_by_round": [e["reward_std"] for e in log],
        "groups_kept_by_round": [e["groups_kept"] for e in log],
        # How well the reward ranks a round's failures by the sim's final / maximum progress.
        **{
            f"{key}_by_round": [e.get(key) for e in log]
            for key in ("failure_reward_progress_spearman", "failure_reward_max_progress_spearman")
        },
    }


def initial_layouts(task: str, seed: int, count: int) -> list[int]:
    """Env seeds of the online pool: the one-shot demonstration's layout, then new ones."""
    demo_layout = plan_episode(0, (task,), {"clean": 1.0}, seed).env_seed
    drawn = np.random.default_rng([seed, 0x0B]).integers(0, 2**31 - 1, count - 1)
    return [demo_layout, *(int(s) for s in drawn)]


# srpo-online settings that change how a run executes, not what it computes.
EXECUTION_SETTINGS = ("num_workers", "num_threads", "resume", "keep_rounds")


def run_settings(online: OnlineConfig) -> dict:
    """What decides a run's results (its stage key); settings added later are left out at the
    value the earlier runs had, so those runs are still reused."""
    return {
        k: v
        for k, v in online.recipe().items()
        if k not in EXECUTION_SETTINGS and not (k in ADDED_SETTINGS and v == ADDED_SETTINGS[k])
    }


def run_method(
    cfg: OnlineBenchConfig,
    task: str,
    checkpoint: Path,
    encoder: Path | None,
    method: Method,
    online_seed: int,
    runner: StageRunner,
    name: str,
) -> list[dict]:
    """One method at one online seed: srpo-online's run, reused only when every setting that
    decides its results is the one asked for (an interrupted run with those settings resumes)."""
    out = runner.state_dir.parent / f"{name}_seed{online_seed}"
    policy = PreTrainedConfig.from_pretrained(checkpoint)
    policy.pretrained_path = checkpoint
    online = OnlineConfig(
        task=task,
        policy=policy,
        output_dir=out,
        seed=online_seed,
        rounds=cfg.rounds,
        group_size=cfg.group_size,
        groups_per_round=cfg.groups_per_round,
        env_seeds=initial_layouts(task, cfg.seed, cfg.initial_states),
        reward=method.reward,
        failure_scale=method.failure_scale,
        video_camera=method.video_camera,
        temperature=cfg.temperature,
        epochs=cfg.epochs,
        loss_mean=cfg.loss_mean,
        encoder=WorldModelConfig(path=str(encoder) if encoder else None),
        num_workers=cfg.num_workers,
        # the one-group setting: the success band alone (see online_layouts for the batch one)
        keep_failed_groups="never",
    )
    upstream = ["one_shot", *([f"world_model_{method.video_camera}"] if encoder else [])]
    return run_online_stage(runner, f"online_{name}_seed{online_seed}", online, upstream)


def run_online_stage(
    runner: StageRunner, name: str, online: OnlineConfig, upstream: list[str]
) -> list[dict]:
    """srpo-online as a stage: reused only when every result-deciding setting is the one asked
    for, resumed when an interrupted run had them; returns the log's first `rounds` rounds."""
    out = Path(online.output_dir)
    stage = Stage(
        name,
        describe("srpo-online", **run_settings(online)),
        out / LOG_FILE,
        upstream=upstream,
        resume_argv=["--resume=true"],
        partial=out / CONFIG_FILE,
        clear=out,
        runs_sim=True,
    )
    runner.run(stage, lambda argv: run_online(replace(online, resume="--resume=true" in argv)))
    return json.loads((out / LOG_FILE).read_text())[: online.rounds]


def check_methods_and_seeds(methods: list[str], known: dict, online_seeds: list[int]) -> None:
    """The benchmark's --methods are registered and its --online_seeds distinct and non-empty."""
    unknown = sorted(set(methods) - set(known))
    if unknown:
        raise ValueError(f"--methods: unknown {unknown}; choose from {list(known)}")
    if not online_seeds or len(set(online_seeds)) != len(online_seeds):
        raise ValueError(
            f"--online_seeds={online_seeds} needs one or more distinct seeds, e.g. '[0,1,2]'"
        )


@parser.wrap()
def main(cfg: OnlineBenchConfig) -> None:
    configure_logging()
    stop_on_sigterm()
    check_methods_and_seeds(cfg.methods, METHODS, cfg.online_seeds)
    check_loss_mean_flag(cfg.loss_mean)
    if cfg.window_rounds < 1:
        raise ValueError(f"--window_rounds={cfg.window_rounds} must be >= 1")
    results: dict = {}
    began = time.perf_counter()
    for task in cfg.tasks:
        runner = StageRunner(cfg.work_dir / task / ".stages")
        checkpoint = one_shot_checkpoint(cfg, task, runner)
        results[task] = {}
        for name in cfg.methods:
            method = METHODS[name]
            # only SRPO's reward embeds videos
            srpo = method.reward == "srpo"
            encoder = world_model(cfg, task, runner, method.video_camera) if srpo else None
            logs = {
                seed: run_method(cfg, task, checkpoint, encoder, method, seed, runner, name)
                for seed in cfg.online_seeds
            }
            results[task][name] = {
                **summarise_seeds(logs, cfg.window_rounds),
                "command": "srpo-bench online " + " ".join(sys.argv[1:]),
                "device": device_description("cpu"),
            }
            by_seed = results[task][name]["rounds_to_90_by_seed"]
            print(f"{task} {name}: rounds to 90 % by seed {by_seed}")
    write_json_atomically(cfg.output, results)
    plot_success_by_round(results, cfg.output.with_suffix(".png"), THRESHOLDS)
    print(f"wrote {cfg.output} (+ .png) in {time.perf_counter() - began:.0f} s")


if __name__ == "__main__":
    main()
