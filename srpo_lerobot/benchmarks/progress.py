"""srpo-bench progress: the Progress Reward Benchmark (SRPO paper, appendix A) for every encoder.

    python -m srpo_lerobot.scripts.bench progress --dataset.root=HELDOUT [--fit_root=TRAIN] --seed=0

Per task, successes and failures are subsampled (seeded) to the paper's 7:3 ratio. Every encoder
scores the same episodes through `score_dataset`, with each progress construction of `methods`
(`paper` for every entry, keyed by the entry's name; the others, e.g. `aligned`, for entries
without an aggregation suffix, keyed `NAME@METHOD`: they align per-frame features); metrics are
those of `srpo_lerobot.rewards.srpo.metrics` (start gap included) plus the Spearman correlation
with the sim's ground-truth stage progress. Scoring throughput and peak memory are measured in
fresh subprocesses at two dataset sizes (half and all episodes). Writes
bench/results/progress.json, progress.md and progress_curves.png.
"""

import json
import logging
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from lerobot.configs import parser

from srpo_lerobot.benchmarks.progress_report import (
    PERFECT_FEATURE_AGGREGATIONS,
    entry_name,
    goals,
    markdown_table,
    plot_curves,
)
from srpo_lerobot.datasets.episodes import DatasetConfig, Episode, EpisodeReader
from srpo_lerobot.datasets.progress_file import dataset_frames
from srpo_lerobot.datasets.states import state_features, state_keys
from srpo_lerobot.rewards.srpo.clusters import ClusterConfig, fit_success_clusters
from srpo_lerobot.rewards.srpo.encoders import EncoderConfig, make_encoder
from srpo_lerobot.rewards.srpo.encoders.world_model import WorldModelConfig, fit_world_model
from srpo_lerobot.rewards.srpo.metrics import JSD_BINS, metrics_by_task, stage_retrieval_spearman
from srpo_lerobot.rewards.srpo.progress import (
    FailureScale,
    causal_prefix_embeddings,
    distances,
    success_progress,
)
from srpo_lerobot.rewards.srpo.progress_methods import (
    PROGRESS_METHODS,
    ProgressConfig,
    failure_curve,
)
from srpo_lerobot.rewards.srpo.scoring import ScoreConfig, score_dataset
from srpo_lerobot.utils.atomic_files import write_json_atomically, write_text_atomically
from srpo_lerobot.utils.cli import configure_logging, stop_on_sigterm
from srpo_lerobot.utils.machine import device_description
from srpo_lerobot.utils.paths import without_repo_root

logger = logging.getLogger(__name__)

SUCCESS_SHARE = 0.7  # the paper's 700 successes : 300 failures per task


@dataclass
class ProgressBenchConfig:
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    # Dataset the world model is fitted on (self-supervised, labels unused); default: dataset.root.
    fit_root: Path | None = None
    # A fitted world-model checkpoint to use instead of fitting one.
    world_model_path: str | None = None
    world_model: WorldModelConfig = field(default_factory=WorldModelConfig)
    # Encoder types; TYPE:AGGREGATION scores one with another aggregation (progress.AGGREGATIONS).
    encoders: list[str] = field(
        default_factory=lambda: [
            "world_model",
            "world_model:extremes",
            "world_model:mean_extremes",
            "random_cnn",
            "pixel",
        ]
    )
    # Progress constructions (scoring.PROGRESS_METHODS); `paper` scores every entry, the others the
    # entries without an aggregation suffix (they align per-frame features).
    methods: list[str] = field(default_factory=lambda: ["paper", "aligned"])
    # Local V-JEPA 2 folder; when given, `vjepa2` is benchmarked too.
    vjepa2_path: str | None = None
    # The paper's benchmark normalises failures per episode (appendix B: farthest prefix -> 0, zero
    # distance -> 1); with the training reward (sigmoid of distances standardised over the task's
    # failures) final failure values are spread alike for any encoder, which blinds MMD and SMD.
    # `method` is set per entry from `methods`.
    progress: ProgressConfig = field(
        default_factory=lambda: ProgressConfig(failure_reward="episode_max")
    )
    output_dir: Path = Path("bench/results")
    # Where fitted checkpoints and scratch outputs go.
    work_dir: Path = Path("outputs/bench_progress")
    # Measure throughput and peak memory in subprocesses at two dataset sizes.
    measure_memory: bool = True
    seed: int = 0


def balanced_episodes(
    reader: EpisodeReader, seed: int
) -> tuple[list[int], dict[str, dict[str, int]]]:
    """Per task, the largest seeded subsample with successes : failures = 7 : 3."""
    rng = np.random.default_rng(seed)
    by_task: dict[str, dict[bool, list[int]]] = {}
    for ep_idx in reader.indices:
        ep = reader.read(ep_idx, decode=False)
        by_task.setdefault(ep.task, {True: [], False: []})[ep.success].append(ep_idx)
    chosen, counts = [], {}
    for task, groups in sorted(by_task.items()):
        n_s, n_f = len(groups[True]), len(groups[False])
        # largest (s, f) with s <= n_s, f <= n_f, s / (s + f) as close to 0.7 as the counts allow
        f = min(n_f, int(np.floor(n_s * (1 - SUCCESS_SHARE) / SUCCESS_SHARE + 1e-9)))
        s = min(n_s, round(f * SUCCESS_SHARE / (1 - SUCCESS_SHARE))) if f else n_s
        if f == 0 and n_f:
            f, s = n_f, min(n_s, round(n_f * SUCCESS_SHARE / (1 - SUCCESS_SHARE)))
        picked = list(rng.choice(groups[True], s, replace=False)) + list(
            rng.choice(groups[False], f, replace=False)
        )
        chosen += [int(i) for i in picked]
        counts[task] = {
            "successes": s,
            "failures": f,
            "available_successes": n_s,
            "available_failures": n_f,
        }
    return sorted(chosen), counts


def evaluate(result, truths: dict[int, np.ndarray | None]) -> dict:
    """Per-task and averaged benchmark metrics of one scoring result."""
    return metrics_by_task(
        (
            e["task"],
            e["success"],
            result.table["progress"][slice(*e["rows"])],
            truths[e["episode_index"]],
        )
        for e in result.episodes
    )


def measure_scoring(cfg: ScoreConfig, episodes: list[int], work: Path) -> dict:
    """Score `episodes` in a fresh interpreter; returns its frames/s and peak RSS."""
    spec = {"dataset": {**asdict(cfg.dataset), "root": str(cfg.dataset.root), "episodes": episodes},
            "encoder": cfg.encoder.type, "encoder_kwargs": asdict(cfg.encoder), "out": str(work),
            "seed": cfg.seed, "progress": {**asdict(cfg.progress), "reference_root": None
            if cfg.progress.reference_root is None else str(cfg.progress.reference_root)}}  # fmt: skip
    code = (
        "import json, resource, sys, time\n"
        "from srpo_lerobot.rewards.srpo.encoders import EncoderConfig\n"
        "from srpo_lerobot.datasets.episodes import DatasetConfig\n"
        "from srpo_lerobot.rewards.srpo.scoring import ProgressConfig, ScoreConfig, score_dataset\n"
        "spec = json.loads(sys.argv[1])\n"
        "enc = EncoderConfig.get_choice_class(spec['encoder'])(**spec['encoder_kwargs'])\n"
        "cfg = ScoreConfig(dataset=DatasetConfig(**spec['dataset']), encoder=enc,"
        " progress=ProgressConfig(**spec['progress']), output_dir=spec['out'], seed=spec['seed'])\n"
        "r = score_dataset(cfg)\n"
        "print(json.dumps({'frames': r.summary['counts']['frames'], 'episodes': r.summary['counts']['episodes'],"
        " 'frames_per_s': r.summary['timings']['frames_per_s_scoring'],"
        " 'peak_rss_mb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))\n"
    )
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    out = subprocess.run(
        [sys.executable, "-c", code, json.dumps(spec)],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def perfect_feature_references(
    reader: EpisodeReader,
    episodes: list[int],
    cfg: ProgressConfig,
    methods: tuple[str, ...] = ("paper",),
) -> dict[str, dict]:
    """The benchmark's metrics when the per-step features are perfect rather than encoded: the
    sim's privileged state (robot + objects), and the ground-truth stage progress itself (1-D).

    Each is scored by the same constructions as the encoders: the paper's (causal prefix
    embedding, per aggregation; successes vs their own video, failures vs the nearest
    success-cluster centre of their task, normalised as `cfg.failure_reward`) and, per method in
    `methods` other than paper, that method (key = method name, e.g. `aligned`, through the same
    `PROGRESS_METHODS` class srpo-score uses), averaged over tasks like their rows. Not
    encoders (they read the sim, not pixels) and not upper bounds (other features can score
    higher): they show how far the construction itself goes when the features are right.
    """
    loaded = [reader.read(ep_idx, decode=False) for ep_idx in episodes]
    state = state_features(reader.meta)
    _, episode_of_row = dataset_frames(reader.meta)  # state's rows, in `index` order
    feature_sets = {"state": lambda e: state[episode_of_row == e.episode_index]}
    if all(e.ground_truth is not None for e in loaded):
        feature_sets["ground_truth"] = lambda e: e.ground_truth[:, None]
    references: dict[str, dict] = {}
    for name, features in feature_sets.items():
        references[name] = {
            "features": state_keys(reader.meta) if name == "state" else ["sim.progress"]
        }
        per_step = [(episode, features(episode)) for episode in loaded]
        references[name]["stage_retrieval"] = stage_retrieval_spearman(
            (e.task, e.success, f, e.ground_truth) for e, f in per_step
        )
        for aggregation in PERFECT_FEATURE_AGGREGATIONS:
            by_task: dict[str, list[tuple[Episode, np.ndarray]]] = {}
            for episode, steps in per_step:
                prefix = causal_prefix_embeddings(steps, aggregation)
                by_task.setdefault(episode.task, []).append((episode, prefix))
            curves = []
            for eps in by_task.values():
                videos = [prefix[-1] for episode, prefix in eps if episode.success]
                if not videos:
                    continue
                centres = fit_success_clusters(np.stack(videos), "l2", ClusterConfig()).centres
                finals = [distances(p[-1], centres)[0] for e, p in eps if not e.success]
                scale = FailureScale.fit(np.array(finals)) if finals else None
                for episode, prefix in eps:
                    if episode.success:
                        curve = success_progress(distances(prefix, prefix[-1:]))
                    else:
                        curve = failure_curve(distances(prefix, centres), scale, cfg)
                    curves.append((episode.task, episode.success, curve, episode.ground_truth))
            references[name][aggregation] = metrics_by_task(curves)["average"]
        for method in methods:
            if method != "paper":
                curves = method_curves(per_step, replace(cfg, method=method))
                references[name][method] = metrics_by_task(curves)["average"]
    return references


def method_curves(
    per_step: list[tuple[Episode, np.ndarray]], cfg: ProgressConfig
) -> list[tuple[str, bool, np.ndarray, np.ndarray | None]]:
    """(task, success, progress, truth) of episodes with given per-step features, scored by
    `cfg.method` exactly as srpo-score does (its `PROGRESS_METHODS` class, leave-one-out)."""
    steps = {episode.episode_index: features for episode, features in per_step}

    def load(record: dict) -> np.ndarray:
        return steps[record["episode_index"]]

    records = [
        {
            "episode_index": e.episode_index,
            "task": e.task,
            "success": e.success,
            "video": causal_prefix_embeddings(f, "mean")[-1],
        }
        for e, f in per_step
    ]
    curves = []
    for task in sorted({r["task"] for r in records}):
        task_records = [r for r in records if r["task"] == task]
        successes = [r for r in task_records if r["success"]]
        if not successes:
            continue
        method = PROGRESS_METHODS[cfg.method](cfg)
        method.fit(successes, load, own_references=True)
        truths = {e.episode_index: e.ground_truth for e, _ in per_step}
        for r in task_records:
            curve = method.score(r, load, None, None)
            curves.append((task, r["success"], curve, truths[r["episode_index"]]))
    return curves


def stage_retrieval_by_encoder(
    reader: EpisodeReader, episodes: list[int], encoders: dict[str, EncoderConfig], seed: int
) -> dict[str, dict[str, float]]:
    """`metrics.stage_retrieval_spearman` of each encoder's per-frame features: how well they
    alone place a frame along its task (each episode decoded once for all encoders)."""
    built = {name: make_encoder(c, reader=reader, seed=seed) for name, c in encoders.items()}
    per_encoder: dict[str, list] = {name: [] for name in built}
    for ep_idx in episodes:
        episode = reader.read(ep_idx)
        for name, encoder in built.items():
            features = encoder.frame_features(episode.frames)
            per_encoder[name].append(
                (episode.task, episode.success, features, episode.ground_truth)
            )
    return {name: stage_retrieval_spearman(v) for name, v in per_encoder.items()}


def encoder_config(
    name: str, cfg: ProgressBenchConfig, world_model_path: str | None
) -> EncoderConfig:
    """The config of benchmark entry `name`: an encoder type, optionally `:AGGREGATION`."""
    kind, _, aggregation = name.partition(":")
    if kind == "world_model":
        encoder = WorldModelConfig(**{**asdict(cfg.world_model), "path": world_model_path})
    elif kind == "vjepa2":
        encoder = EncoderConfig.get_choice_class("vjepa2")(path=cfg.vjepa2_path)
    else:
        encoder = EncoderConfig.get_choice_class(kind)()
    encoder.aggregation = aggregation or None
    return encoder


def run_benchmark(cfg: ProgressBenchConfig) -> dict:
    began = time.perf_counter()
    reader = EpisodeReader(cfg.dataset)
    episodes, counts = balanced_episodes(reader, cfg.seed)
    truths = {i: reader.read(i, decode=False).ground_truth for i in episodes}
    names = list(cfg.encoders) + (
        ["vjepa2"] if cfg.vjepa2_path and "vjepa2" not in cfg.encoders else []
    )
    work = Path(cfg.work_dir)
    world_model_path, fit_seconds = cfg.world_model_path, None
    fit_root = str(cfg.fit_root or cfg.dataset.root)
    if world_model_path is not None:
        record = json.loads((Path(world_model_path) / "config.json").read_text())
        fit_seconds, fit_root = record["fit_seconds"], record["dataset_root"]
    if any(n.partition(":")[0] == "world_model" for n in names) and world_model_path is None:
        fit_reader = EpisodeReader(
            DatasetConfig(
                **{
                    **asdict(cfg.dataset),
                    "root": cfg.fit_root or cfg.dataset.root,
                    "episodes": None,
                }
            ),
            require_labels=False,
        )
        t0 = time.perf_counter()
        world_model_path = str(
            fit_world_model(cfg.world_model, fit_reader, work / "world_model", seed=cfg.seed)
        )
        fit_seconds = time.perf_counter() - t0
    report = {
        "benchmark": "progress",
        # results name paths from the clone's root, whichever clone or machine ran them
        "command": "srpo-bench progress " + without_repo_root(" ".join(sys.argv[1:])),
        "dataset": {"root": str(reader.root), "episodes": len(episodes), "per_task": counts},
        "world_model": {
            "checkpoint": world_model_path,
            "fit_root": fit_root,
            "fit_seconds": fit_seconds,
        },
        "metric_definitions": {
            "SC": "mean per-success Spearman(frame index, progress)",
            "Mono": "mean per-success share of steps with strictly increasing progress",
            "MMD": "biased squared MMD of final progress, successes vs failures, RBF kernel, median-heuristic bandwidth",
            "JSD": f"Jensen-Shannon divergence (nats) of all per-step progress values, successes vs failures, {JSD_BINS} equal bins on [0, 1]",
            "SMD": "(mean_s - mean_f) / pooled std of final progress",
            "start_gap": "|mean first-step progress of failures - that of successes|",
            "GT_spearman_*": "mean per-episode Spearman(predicted progress, sim ground-truth stage progress)",
            "GT_mae_*": "mean per-episode mean |predicted progress - sim ground-truth stage progress|",
            "stage_retrieval": "per encoder (and perfect feature): mean per-episode Spearman(ground truth, normalised time of each frame's nearest frame among the task's other successes), successes and failures; what the features alone tell of where a frame is",
        },
        "methods": list(cfg.methods),
        "seed": cfg.seed,
        "machine": {
            "cpus": os.cpu_count(),
            "torch_threads": torch.get_num_threads(),
            "load_average_1min_at_start": os.getloadavg()[0],
            "device": device_description("cpu"),
        },
        "encoders": {},
    }
    for method in cfg.methods:
        if method not in PROGRESS_METHODS:
            raise ValueError(f"--methods: {method!r} is not one of {list(PROGRESS_METHODS)}")
    report["perfect_features"] = perfect_feature_references(
        reader, episodes, cfg.progress, tuple(cfg.methods)
    )
    results = {}
    runs = [(n, m) for m in cfg.methods for n in names if m == "paper" or ":" not in n]
    for encoder_name, method in runs:
        name = entry_name(encoder_name, method)
        score_cfg = ScoreConfig(
            dataset=DatasetConfig(**{**asdict(cfg.dataset), "episodes": episodes}),
            encoder=encoder_config(encoder_name, cfg, world_model_path),
            progress=replace(cfg.progress, method=method),
            output_dir=work / f"score_{name.replace(':', '_').replace('@', '_')}",
            seed=cfg.seed,
        )
        result = score_dataset(score_cfg)
        results[name] = result
        entry = {
            "metrics": evaluate(result, truths),
            "frames_per_s": result.summary["timings"]["frames_per_s_scoring"],
            "clusters": {t: v["references"] for t, v in result.summary["tasks"].items()},
            "progress_references": {
                t: v["progress_references"] for t, v in result.summary["tasks"].items()
            },
        }
        if cfg.measure_memory and encoder_name == "world_model":
            half = episodes[: max(1, len(episodes) // 2)]
            entry["memory"] = {
                "half": measure_scoring(score_cfg, half, work / "mem_half"),
                "all": measure_scoring(score_cfg, episodes, work / "mem_all"),
            }
        report["encoders"][name] = entry
        logger.info(
            "%s: %s", name, {k: round(v, 3) for k, v in entry["metrics"]["average"].items()}
        )
    if reader.has_ground_truth:
        report["stage_retrieval"] = stage_retrieval_by_encoder(
            reader,
            episodes,
            {n: encoder_config(n, cfg, world_model_path) for n in names if ":" not in n},
            cfg.seed,
        )
    report["goals_met"] = {
        entry_name("world_model", m): goals(report, m)
        for m in cfg.methods
        if entry_name("world_model", m) in report["encoders"]
    }
    report["total_seconds"] = time.perf_counter() - began
    out = Path(cfg.output_dir)
    write_json_atomically(out / "progress.json", report, default=str)
    write_text_atomically(
        out / "progress.md",
        f"# Progress Reward Benchmark\n\n`{report['command']}`\n\n" + markdown_table(report),
    )
    plot_curves(results, truths, out / "progress_curves.png", list(cfg.methods))
    return report


@parser.wrap()
def main(cfg: ProgressBenchConfig) -> None:
    configure_logging()
    stop_on_sigterm()
    report = run_benchmark(cfg)
    print(markdown_table(report))
    print(json.dumps(report.get("goals_met", {}), indent=2))


if __name__ == "__main__":
    main()
