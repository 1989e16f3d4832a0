"""srpo-score: per-step SRPO progress, increments and advantages for every frame of a dataset.

    python -m srpo_lerobot.scripts.score --dataset.root=DIR --encoder.type=world_model [--encoder.path=CKPT]

Writes DIR/srpo_progress.parquet (index, episode_index, frame_index, progress, delta, advantage,
centre_distance and centre_cluster (each step's nearest success centre of its task),
progress_sparse, progress_dense; the last two carry the same SRPO progress so LeRobot's RA-BC
`--sample_weighting.progress_path=DIR/srpo_progress.parquet` works with either head_mode) and
DIR/srpo_progress.json. The dataset's own files are never modified. Two streaming passes: (1)
encode every episode once (successes are scored right away; failures' prefix embeddings are
cached on disk, which also makes an interrupted run resume), (2) cluster each task's successes
and score the failures against the centres.
"""

import hashlib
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
    Episode,
    EpisodeReader,
    dataset_fingerprint,
)
from srpo_lerobot.datasets.progress_file import PROGRESS_FILENAME
from srpo_lerobot.rewards.srpo.advantages import AdvantageConfig, BinnedDeltaMoments, progress_delta
from srpo_lerobot.rewards.srpo.clusters import ClusterConfig, SuccessClusters, fit_success_clusters
from srpo_lerobot.rewards.srpo.encoders import Encoder, EncoderConfig, make_encoder
from srpo_lerobot.rewards.srpo.encoders.world_model import WorldModelConfig
from srpo_lerobot.rewards.srpo.progress import (
    AGGREGATIONS,
    FAILURE_REWARDS,
    FailureScale,
    causal_prefix_embeddings,
    distances,
    failure_progress,
    failure_progress_episode_max,
    nearest_reference,
    success_progress,
)
from srpo_lerobot.utils.atomic_files import atomic_path, write_json_atomically

logger = logging.getLogger(__name__)

SUMMARY_FILE = "srpo_progress.json"
WORLD_MODEL_DIR = "srpo_world_model"
CACHE_DIR = ".srpo_cache"
# Failures' prefix embeddings wider than this are recomputed in pass 2 rather than cached
# (the pixel baseline's 27k-wide frames would need GBs of disk).
MAX_CACHED_WIDTH = 4096
MODES = ("causal", "prefix")


@dataclass
class ProgressConfig:
    # causal: every frame/chunk encoded once and aggregated causally, O(T) encoder work.
    # prefix: the paper's re-encoding of every prefix [0..t], O(T^2); to check fidelity on short episodes.
    mode: str = "causal"
    # prefix mode: shortest window encoded (the paper starts from a 10-frame window).
    min_context: int = 10
    # Failures' progress is alpha * sigmoid(z); successes end at 1.
    alpha: float = 0.8
    # Failure normalisation: sigmoid (training reward) or episode_max (paper's benchmark protocol).
    failure_reward: str = "sigmoid"
    # Ablation "fixed external references": take the success references from this dataset instead.
    reference_root: Path | None = None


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


@dataclass
class ScoreResult:
    """Frame table (one row per scored frame) and the summary written to JSON."""

    table: dict[str, np.ndarray]
    summary: dict
    episodes: list[dict]


def prefix_embeddings(encoder: Encoder, frames: np.ndarray, cfg: ProgressConfig) -> np.ndarray:
    """Embedding of the context [0..t] for every step t."""
    if cfg.mode == "causal":
        return causal_prefix_embeddings(encoder.frame_features(frames), encoder.aggregation)
    first = min(cfg.min_context, len(frames))
    return np.stack(
        [encoder.clip_embedding(frames[: max(t + 1, first)]) for t in range(len(frames))]
    ).astype(np.float64)


def failure_curve(to_success: np.ndarray, scale: FailureScale, cfg: ProgressConfig) -> np.ndarray:
    """A failure's progress from its steps' distances to the nearest success centre."""
    if cfg.failure_reward == "episode_max":
        return failure_progress_episode_max(to_success)
    return failure_progress(to_success, scale, cfg.alpha)


def _problem(episode: Episode, embeddings: np.ndarray | None) -> str | None:
    if episode.length == 0 or episode.frames is None or len(episode.frames) == 0:
        return "empty episode"
    if len(episode.frames) != episode.length:
        return f"{len(episode.frames)} decoded frames for {episode.length} rows"
    if embeddings is not None and not np.isfinite(embeddings).all():
        return "non-finite embedding (NaN/inf frames or encoder output)"
    return None


def _atomic_npz(path: Path, **arrays) -> None:
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez(tmp, **arrays)


def _encode_pass(
    reader: EpisodeReader,
    encoder: Encoder,
    cfg: ProgressConfig,
    cache: Path,
    successes_only: bool = False,
) -> tuple[list[dict], list[dict]]:
    """Pass 1: encode each episode once; returns per-episode records and skipped episodes."""
    cache.mkdir(parents=True, exist_ok=True)
    records, skipped = [], []
    indices = reader.indices
    if successes_only:
        labels = [reader.read(i, decode=False) for i in indices]
        indices = [e.episode_index for e in labels if e.success]
    for ep_idx in tqdm(indices, desc=f"encoding ({encoder.cfg.type})", unit="ep"):
        path = cache / f"ep_{ep_idx:06d}.npz"
        if path.is_file():
            with np.load(path, allow_pickle=False) as saved:
                record = {k: saved[k] for k in saved.files}
        else:
            episode = reader.read(ep_idx)
            problem = _problem(episode, None)
            embeddings = None if problem else prefix_embeddings(encoder, episode.frames, cfg)
            problem = problem or _problem(episode, embeddings)
            record = {
                "episode_index": np.int64(ep_idx),
                "task": np.str_(episode.task),
                "success": np.bool_(episode.success),
                "problem": np.str_(problem or ""),
                "index": episode.index,
                "frame_index": episode.frame_index,
            }
            if not problem:
                record["video"] = embeddings[-1]
                if episode.success:
                    record["progress"] = success_progress(
                        distances(embeddings, embeddings[-1:], encoder.metric)
                    )
                if embeddings.shape[1] <= MAX_CACHED_WIDTH:
                    record["prefix"] = embeddings.astype(np.float32)
            _atomic_npz(path, **record)
        # prefix embeddings stay on disk until pass 2: memory holds one episode's at a time
        record = {k: (v.item() if v.ndim == 0 else v) for k, v in record.items() if k != "prefix"}
        record["cache_path"] = path
        if record["problem"]:
            logger.warning("Episode %d not scored: %s", record["episode_index"], record["problem"])
            skipped.append(
                {"episode_index": int(record["episode_index"]), "problem": record["problem"]}
            )
            continue
        records.append(record)
    return records, skipped


def _cache_key(reader: EpisodeReader, encoder: Encoder, cfg: ProgressConfig) -> str:
    parts = [
        dataset_fingerprint(reader.meta),
        encoder.fingerprint(),
        reader.cfg.camera,
        cfg.mode,
        str(cfg.min_context),
    ]
    return hashlib.sha256("|".join(parts).encode()).hexdigest()[:16]


def _task_references(
    records: list[dict], tasks: list[str], metric: str, cfg: ClusterConfig
) -> dict[str, SuccessClusters]:
    by_task: dict[str, list[np.ndarray]] = {t: [] for t in tasks}
    for r in records:
        if r["success"]:
            by_task.setdefault(r["task"], []).append(r["video"])
    return {t: fit_success_clusters(np.stack(v), metric, cfg) for t, v in by_task.items() if v}


def score_dataset(cfg: ScoreConfig) -> ScoreResult:
    """Score every frame of `cfg.dataset`; writes nothing (see `write_outputs`)."""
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
    records, skipped = _encode_pass(reader, encoder, cfg.progress, cache)
    tasks = sorted({r["task"] for r in records})
    if cfg.progress.reference_root is not None:
        ref_reader = EpisodeReader(
            DatasetConfig(
                **{**asdict(cfg.dataset), "root": cfg.progress.reference_root, "episodes": None}
            ),
            image_size=cfg.encoder.image_size,
        )
        ref_cache = out_dir / CACHE_DIR / ("ref_" + _cache_key(ref_reader, encoder, cfg.progress))
        ref_records, _ = _encode_pass(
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

    # pass 2: every step's nearest success centre of its task (what scores the failures; shown by
    # srpo-viz for all episodes). A success whose prefix was too wide to cache is not re-encoded.
    for r in tqdm(records, desc="nearest success centres", unit="ep", disable=not records):
        task, n = r["task"], len(r["index"])
        r["centre_distance"] = np.full(n, np.nan)
        r["centre_cluster"] = np.full(n, -1, dtype=np.int64)
        if task not in references:
            if not r["success"]:
                r["progress"] = np.zeros(n)
            continue
        with np.load(r["cache_path"], allow_pickle=False) as saved:
            prefix = saved["prefix"] if "prefix" in saved.files else None
        if prefix is None and r["success"]:
            continue
        if prefix is None:
            episode = reader.read(int(r["episode_index"]))
            prefix = prefix_embeddings(encoder, episode.frames, cfg.progress)
        to_success, r["centre_cluster"] = nearest_reference(
            prefix, references[task].centres, encoder.metric
        )
        r["centre_distance"] = to_success
        if r["success"]:
            continue
        r["progress"] = failure_curve(to_success, scales[task], cfg.progress)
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
        raise DatasetError(f"No episode of {reader.root} could be scored: {skipped}")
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
            "skipped": len(skipped),
        },
        "skipped_episodes": skipped,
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
        pq.write_table(pa.table(result.table), tmp)
    write_json_atomically(json_path, result.summary, default=str)
    return parquet_path, json_path
