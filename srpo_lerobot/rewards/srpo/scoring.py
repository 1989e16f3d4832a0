"""The library behind srpo-score (usage and flags: `srpo_lerobot/scripts/score.py`): every frame of
a dataset scored: encode once (pass 1), success references per task, progress, increments and
advantages (pass 2)."""

import logging
import shutil
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from srpo_lerobot.datasets.episodes import (
    DatasetConfig,
    DatasetError,
    EpisodeReader,
    dataset_fingerprint,
)
from srpo_lerobot.datasets.progress_file import (
    FINGERPRINT_KEY,
    PROGRESS_FILENAME,
    recording_fingerprint,
)
from srpo_lerobot.rewards.srpo.advantages import AdvantageConfig, BinnedDeltaMoments, progress_delta
from srpo_lerobot.rewards.srpo.clusters import ClusterConfig, SuccessClusters, fit_success_clusters
from srpo_lerobot.rewards.srpo.encoders import EncoderConfig, make_encoder
from srpo_lerobot.rewards.srpo.encoders.world_model import WorldModelConfig
from srpo_lerobot.rewards.srpo.episode_cache import _cache_key, _encode_pass, prefix_embeddings
from srpo_lerobot.rewards.srpo.progress import (
    AGGREGATIONS,
    FAILURE_REWARDS,
    FailureScale,
    distances,
    nearest_reference,
)
from srpo_lerobot.rewards.srpo.progress_methods import (
    MODES,
    PROGRESS_METHODS,
    ProgressConfig,
    StepLoader,
)
from srpo_lerobot.utils.atomic_files import atomic_path, write_json_atomically
from srpo_lerobot.utils.locks import exclusive_lock

logger = logging.getLogger(__name__)

SUMMARY_FILE = "srpo_progress.json"
WORLD_MODEL_DIR = "srpo_world_model"
CACHE_DIR = ".srpo_cache"
CACHE_LOCK = "lock"


@dataclass
class ScoreConfig:
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    encoder: EncoderConfig = field(default_factory=WorldModelConfig)
    progress: ProgressConfig = field(default_factory=ProgressConfig)
    clusters: ClusterConfig = field(default_factory=ClusterConfig)
    advantage: AdvantageConfig = field(default_factory=AdvantageConfig)
    # Where the progress files go (default: the dataset root).
    output_dir: Path | None = None
    seed: int = 0
    # Keep the per-episode cache after a successful run.
    keep_cache: bool = False

    def validate(self) -> None:
        if self.progress.mode not in MODES:
            raise ValueError(f"--progress.mode={self.progress.mode!r} is not one of {MODES}.")
        if self.progress.failure_reward not in FAILURE_REWARDS:
            raise ValueError(
                f"--progress.failure_reward={self.progress.failure_reward!r} is not one of {FAILURE_REWARDS}."
            )
        if self.encoder.aggregation not in (None, *AGGREGATIONS):
            raise ValueError(
                f"--encoder.aggregation={self.encoder.aggregation!r} is not one of {list(AGGREGATIONS)}."
            )
        if not 0 <= self.progress.alpha <= 1:
            raise ValueError(f"--progress.alpha={self.progress.alpha} must be in [0, 1].")
        if self.progress.method not in PROGRESS_METHODS:
            raise ValueError(
                f"--progress.method={self.progress.method!r} is not one of {list(PROGRESS_METHODS)}."
            )
        if self.progress.reads_state and self.progress.method != "aligned":
            raise ValueError(
                "--progress.state_weight / gripper_weight are features of "
                f"--progress.method=aligned (not {self.progress.method!r}); add "
                "--progress.method=aligned or set them to 0."
            )
        PROGRESS_METHODS[self.progress.method].validate(self.progress)


@dataclass
class ScoreResult:
    """Frame table (one row per scored frame) and the summary written to JSON."""

    table: dict[str, np.ndarray]
    summary: dict
    episodes: list[dict]


def _task_references(
    records: list[dict], tasks: list[str], metric: str, cfg: ClusterConfig
) -> dict[str, SuccessClusters]:
    by_task: dict[str, list[np.ndarray]] = {t: [] for t in tasks}
    for r in records:
        if r["success"]:
            by_task.setdefault(r["task"], []).append(r["video"])
    return {t: fit_success_clusters(np.stack(v), metric, cfg) for t, v in by_task.items() if v}


def score_dataset(cfg: ScoreConfig) -> ScoreResult:
    """Score every frame of `cfg.dataset`; writes nothing (see `write_outputs`). One run at a
    time per output folder: runs there share its cache (and default world-model folder)."""
    out_dir = Path(cfg.output_dir or cfg.dataset.root or "")
    if not (cfg.output_dir or out_dir.is_dir()):  # no dataset there: _score_dataset says so
        return _score_dataset(cfg)
    busy = f"another srpo-score run is using {out_dir / CACHE_DIR}; wait for it to finish, or score into another --output_dir"
    with exclusive_lock(out_dir / CACHE_DIR / CACHE_LOCK, busy):
        return _score_dataset(cfg)


def _score_dataset(cfg: ScoreConfig) -> ScoreResult:
    cfg.validate()
    began = time.perf_counter()
    reader = EpisodeReader(cfg.dataset, image_size=cfg.encoder.image_size)
    out_dir = Path(cfg.output_dir or reader.root)
    encoder_cfg = cfg.encoder
    if cfg.output_dir is not None and getattr(encoder_cfg, "save_to", "") is None:
        # a world model fitted here goes with the other outputs, not into the dataset folder
        encoder_cfg = replace(encoder_cfg, save_to=str(out_dir / WORLD_MODEL_DIR))
    fit_began = time.perf_counter()
    encoder = make_encoder(encoder_cfg, reader=reader, seed=cfg.seed)
    fit_seconds = time.perf_counter() - fit_began

    encode_began = time.perf_counter()
    cache = out_dir / CACHE_DIR / _cache_key(reader, encoder, cfg.progress)
    records = _encode_pass(reader, encoder, cfg.progress, cache)
    tasks = sorted({r["task"] for r in records})
    if cfg.progress.reference_root is not None:
        ref_reader = EpisodeReader(
            DatasetConfig(
                **{**asdict(cfg.dataset), "root": cfg.progress.reference_root, "episodes": None}
            ),
            image_size=cfg.encoder.image_size,
        )
        ref_cache = out_dir / CACHE_DIR / ("ref_" + _cache_key(ref_reader, encoder, cfg.progress))
        ref_records = _encode_pass(
            ref_reader, encoder, cfg.progress, ref_cache, successes_only=True
        )
        references = _task_references(ref_records, [], encoder.metric, cfg.clusters)
    else:
        references = _task_references(records, tasks, encoder.metric, cfg.clusters)

    scales: dict[str, FailureScale] = {}
    for task in tasks:
        finals = [
            distances(r["video"], references[task].centres, encoder.metric)[0]
            for r in records
            if r["task"] == task and not r["success"] and task in references
        ]
        if finals:
            scales[task] = FailureScale.fit(np.array(finals))
    unshaped = sorted(
        t
        for t in tasks
        if t not in references and any(not r["success"] for r in records if r["task"] == t)
    )
    for task in unshaped:
        logger.warning(
            "Task %r has no success to refer to: its failures are left unshaped (progress 0).", task
        )

    # pass 2, task by task: every step's nearest success centre of its task (shown by srpo-viz;
    # what scores the failures in the paper's construction), and every episode's progress by the
    # progress method. A success whose prefix was too wide to cache gets no centre distance.
    method = PROGRESS_METHODS[cfg.progress.method](cfg.progress)
    load_steps = StepLoader(reader, encoder)
    state_scale_successes = [r for r in records if r["success"]]
    if cfg.progress.reads_state and state_scale_successes:  # none: nothing is aligned
        load_steps.with_state(cfg.progress, state_scale_successes)
    method_references: dict[str, dict] = {}
    reference_successes = ref_records if cfg.progress.reference_root is not None else records
    for task in tqdm(tasks, desc=f"scoring ({cfg.progress.method})", unit="task"):
        task_records = [r for r in records if r["task"] == task]
        if task in references:
            successes = [r for r in reference_successes if r["task"] == task and r["success"]]
            method_references[task] = method.fit(
                successes, load_steps, own_references=cfg.progress.reference_root is None
            )
        for r in task_records:
            n = len(r["index"])
            r["centre_distance"] = np.full(n, np.nan)
            r["centre_cluster"] = np.full(n, -1, dtype=np.int64)
            if task not in references:
                if not r["success"]:
                    r["progress"] = np.zeros(n)
                continue
            with np.load(r["cache_path"], allow_pickle=False) as saved:
                prefix = saved["prefix"] if "prefix" in saved.files else None
            if prefix is None and not r["success"]:
                episode = reader.read(int(r["episode_index"]))
                prefix = prefix_embeddings(encoder, episode.frames, cfg.progress)
            if prefix is not None:
                r["centre_distance"], r["centre_cluster"] = nearest_reference(
                    prefix, references[task].centres, encoder.metric
                )
            to_success = None if prefix is None else r["centre_distance"]
            r["progress"] = method.score(r, load_steps, to_success, scales.get(task))
    encode_seconds = time.perf_counter() - encode_began

    moments = BinnedDeltaMoments(cfg.advantage.time_bins)
    for r in records:
        r["delta"] = progress_delta(r["progress"], cfg.advantage.horizon)
        moments.update(r["delta"])
    columns: dict[str, list[np.ndarray]] = {}
    episodes = []
    row = 0
    for r in sorted(records, key=lambda r: r["episode_index"]):
        n = len(r["index"])
        episode_columns = {
            "index": r["index"],
            "episode_index": np.full(n, r["episode_index"], dtype=np.int64),
            "frame_index": r["frame_index"],
            "progress": r["progress"],
            "delta": r["delta"],
            "advantage": moments.standardise(r["delta"]),
            "centre_distance": r["centre_distance"],
            "centre_cluster": r["centre_cluster"],
        }
        for name, values in episode_columns.items():
            columns.setdefault(name, []).append(values)
        episodes.append(
            {
                "episode_index": int(r["episode_index"]),
                "task": r["task"],
                "success": bool(r["success"]),
                "rows": (row, row + n),
            }
        )
        row += n
    if not episodes:
        raise DatasetError(f"No episode of {reader.root} to score: check --dataset.episodes")
    table = {k: np.concatenate(v) for k, v in columns.items()}
    for k in ("progress", "delta", "advantage", "centre_distance"):
        table[k] = table[k].astype(np.float32)
    table["progress_sparse"] = table["progress"].copy()
    table["progress_dense"] = table["progress"].copy()

    total_frames = len(table["index"])
    total_seconds = time.perf_counter() - began
    summary = {
        "dataset": {
            "root": str(reader.root),
            "fingerprint": dataset_fingerprint(reader.meta),
            "recording_fingerprint": recording_fingerprint(reader.meta),
            "camera": cfg.dataset.camera,
            "image_size": reader.image_size,
            "success_key": cfg.dataset.success_key,
            "labels": reader.episode_labels.summary() if reader.episode_labels else None,
            "scored_episodes": len(episodes),
            "total_episodes": int(reader.meta.total_episodes),
        },
        "encoder": encoder.describe(),
        "progress": {
            **asdict(cfg.progress),
            "reference_root": str(cfg.progress.reference_root)
            if cfg.progress.reference_root
            else None,
        },
        "clusters": {
            **asdict(cfg.clusters),
            "eps_rule": "eps = eps_quantile quantile of each success's distance to its (min_samples-1)-th nearest other success (k-distance rule)",
        },
        "advantage": {
            **asdict(cfg.advantage),
            **moments.summary(),
        },
        "seed": cfg.seed,
        "tasks": {
            t: {
                "n_success": sum(1 for r in records if r["task"] == t and r["success"]),
                "n_failure": sum(1 for r in records if r["task"] == t and not r["success"]),
                "references": references[t].summary() if t in references else None,
                "progress_references": method_references.get(t),
                "failure_scale": asdict(scales[t]) if t in scales else None,
                "unshaped": t in unshaped,
            }
            for t in tasks
        },
        "counts": {
            "episodes": len(episodes),
            "successes": sum(e["success"] for e in episodes),
            "failures": sum(not e["success"] for e in episodes),
            "frames": total_frames,
        },
        "unshaped_tasks": unshaped,
        "timings": {
            "encoder_build_s": fit_seconds,
            "encode_and_score_s": encode_seconds,
            "total_s": total_seconds,
            "frames_per_s_scoring": total_frames / max(encode_seconds, 1e-9),
        },
    }
    if not cfg.keep_cache:
        shutil.rmtree(out_dir / CACHE_DIR, ignore_errors=True)
    return ScoreResult(table=table, summary=summary, episodes=episodes)


def write_outputs(result: ScoreResult, out_dir: Path) -> tuple[Path, Path]:
    """Write the parquet and JSON atomically."""
    parquet_path, json_path = out_dir / PROGRESS_FILENAME, out_dir / SUMMARY_FILE
    with atomic_path(parquet_path) as tmp:
        fingerprint = result.summary["dataset"]["recording_fingerprint"].encode()
        table = pa.table(result.table).replace_schema_metadata({FINGERPRINT_KEY: fingerprint})
        pq.write_table(table, tmp)
    write_json_atomically(json_path, result.summary, default=str)
    return parquet_path, json_path
