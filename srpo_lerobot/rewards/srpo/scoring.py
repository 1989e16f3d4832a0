"""srpo-score: per-step SRPO progress, increments and advantages for every frame of a dataset.

    python -m srpo_lerobot.scripts.score --dataset.root=DIR --encoder.type=world_model [--encoder.path=CKPT]

Writes DIR/srpo_progress.parquet (index, episode_index, frame_index, progress, delta, advantage,
centre_distance and centre_cluster (each step's nearest success centre of its task),
progress_sparse, progress_dense; the last two carry the same SRPO progress so LeRobot's RA-BC
`--sample_weighting.progress_path=DIR/srpo_progress.parquet` works with either head_mode) and
DIR/srpo_progress.json. The dataset's own files are never modified. Two streaming passes: (1)
encode every episode once (per-step features and prefix embeddings are cached on disk, which also
makes an interrupted run resume), (2) per task, cluster the successes and score every episode with
the `--progress.method` (`PROGRESS_METHODS`):
- `aligned` (default): every episode, success or failure, on one scale set by the task's
  successes (reference-aligned progress, `alignment.py`).
- `paper`: the SRPO paper's construction (successes against their own video, failures against the
  nearest success centre); the paper's benchmark protocol and the online trajectory reward.
"""

import abc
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
    unscorable_episodes_error,
)
from srpo_lerobot.datasets.progress_file import (
    FINGERPRINT_KEY,
    PROGRESS_FILENAME,
    recording_fingerprint,
)
from srpo_lerobot.rewards.srpo.advantages import AdvantageConfig, BinnedDeltaMoments, progress_delta
from srpo_lerobot.rewards.srpo.alignment import (
    AlignedReferences,
    aligned_progress,
    fit_references,
    step_embeddings,
)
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
from srpo_lerobot.utils.locks import exclusive_lock

logger = logging.getLogger(__name__)

SUMMARY_FILE = "srpo_progress.json"
WORLD_MODEL_DIR = "srpo_world_model"
CACHE_DIR = ".srpo_cache"
CACHE_LOCK = "lock"
# Failures' prefix embeddings wider than this are recomputed in pass 2 rather than cached
# (the pixel baseline's 27k-wide frames would need GBs of disk).
MAX_CACHED_WIDTH = 4096
MODES = ("causal", "prefix")
# Version of the per-episode cache's contents (part of its key).
CACHE_FORMAT = "2"


@dataclass
class ProgressConfig:
    # How episodes get their per-step progress (PROGRESS_METHODS): aligned (one scale for successes
    # and failures, set by the task's successes) or paper (the SRPO paper's construction).
    method: str = "aligned"
    # causal: every frame/chunk encoded once and aggregated causally, O(T) encoder work.
    # prefix: the paper's re-encoding of every prefix [0..t], O(T^2); to check fidelity on short episodes.
    mode: str = "causal"
    # prefix mode: shortest window encoded (the paper starts from a 10-frame window).
    min_context: int = 10
    # paper: failures' progress is alpha * sigmoid(z); successes end at 1.
    alpha: float = 0.8
    # paper: failure normalisation, sigmoid (training reward) or episode_max (the paper's benchmark protocol).
    failure_reward: str = "sigmoid"
    # Ablation "fixed external references": take the success references from this dataset instead.
    reference_root: Path | None = None
    # aligned: at most this many successes per task as references (k-medoids of their videos).
    references: int = 16
    # aligned: weight of the running-mean context appended to the per-frame features (0: none).
    context_weight: float = 0.0
    # aligned: probability per step of a jump anywhere along a reference (e.g. an object dropped).
    jump: float = 0.01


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
        PROGRESS_METHODS[self.progress.method].validate(self.progress)


@dataclass
class ScoreResult:
    """Frame table (one row per scored frame) and the summary written to JSON."""

    table: dict[str, np.ndarray]
    summary: dict
    episodes: list[dict]


def prefix_embeddings(
    encoder: Encoder, frames: np.ndarray, cfg: ProgressConfig, steps: np.ndarray | None = None
) -> np.ndarray:
    """Embedding of the context [0..t] for every step t (causal: from `steps`, the per-frame
    features, when given)."""
    if cfg.mode == "causal":
        steps = encoder.frame_features(frames) if steps is None else steps
        return causal_prefix_embeddings(steps, encoder.aggregation)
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
) -> list[dict]:
    """Pass 1: encode each episode once; returns per-episode records. An episode that cannot be
    scored (undecodable video, NaN) is reported with all the others, then the run refuses."""
    cache.mkdir(parents=True, exist_ok=True)
    records, problems = [], []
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
            try:
                episode = reader.read(ep_idx)
            except DatasetError as error:  # e.g. a truncated video
                problems.append((ep_idx, str(error)))
                continue
            problem = _problem(episode, None)
            # causal mode: the per-frame features, encoded once (prefix embeddings aggregate them)
            causal = not problem and cfg.mode == "causal"
            steps = encoder.frame_features(episode.frames) if causal else None
            embeddings = None if problem else prefix_embeddings(encoder, episode.frames, cfg, steps)
            problem = problem or _problem(episode, embeddings)
            if problem:
                problems.append((ep_idx, problem))
                continue
            record = {
                "episode_index": np.int64(ep_idx),
                "task": np.str_(episode.task),
                "success": np.bool_(episode.success),
                "index": episode.index,
                "frame_index": episode.frame_index,
                "video": embeddings[-1],
            }
            if episode.success:
                record["progress"] = success_progress(
                    distances(embeddings, embeddings[-1:], encoder.metric)
                )
            if embeddings.shape[1] <= MAX_CACHED_WIDTH:
                record["prefix"] = embeddings.astype(np.float32)
            if steps is not None and steps.shape[1] <= MAX_CACHED_WIDTH:
                record["steps"] = np.asarray(steps, dtype=np.float32)
            _atomic_npz(path, **record)
        # prefix embeddings and step features stay on disk until pass 2: one episode's at a time
        record = {
            k: (v.item() if v.ndim == 0 else v)
            for k, v in record.items()
            if k not in ("prefix", "steps")
        }
        record["cache_path"] = path
        records.append(record)
    if problems:
        raise unscorable_episodes_error(reader.root, reader.meta.repo_id, problems)
    return records


def _cache_key(reader: EpisodeReader, encoder: Encoder, cfg: ProgressConfig) -> str:
    parts = [
        dataset_fingerprint(reader.meta),
        encoder.fingerprint(),
        reader.cfg.camera,
        cfg.mode,
        str(cfg.min_context),
        CACHE_FORMAT,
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


class StepLoader:
    """An episode's cached per-frame features (re-encoded when too wide to cache)."""

    def __init__(self, reader: EpisodeReader, encoder: Encoder):
        self.reader, self.encoder = reader, encoder

    def __call__(self, record: dict) -> np.ndarray:
        with np.load(record["cache_path"], allow_pickle=False) as saved:
            if "steps" in saved.files:
                return saved["steps"]
        episode = self.reader.read(int(record["episode_index"]))
        return self.encoder.frame_features(episode.frames)


class ProgressMethod(abc.ABC):
    """How one task's episodes get their per-step progress from the task's successes."""

    def __init__(self, cfg: ProgressConfig):
        self.cfg = cfg

    @classmethod
    def validate(cls, cfg: ProgressConfig) -> None:
        """Raise ValueError for settings the method cannot use (none by default)."""
        return None

    def fit(self, successes: list[dict], load_steps: StepLoader, own_references: bool) -> dict:
        """Prepare the task from its reference successes (records); returns a summary."""
        return {}

    @abc.abstractmethod
    def score(
        self,
        record: dict,
        load_steps: StepLoader,
        to_success: np.ndarray | None,
        scale: FailureScale | None,
    ) -> np.ndarray:
        """Progress (T,) of one episode; `to_success`: its steps' distances to the nearest
        success centre, `scale`: the task's failure scale (paper construction)."""


PROGRESS_METHODS: dict[str, type[ProgressMethod]] = {}


def register_progress_method(name: str):
    def wrap(cls: type[ProgressMethod]) -> type[ProgressMethod]:
        PROGRESS_METHODS[name] = cls
        return cls

    return wrap


@register_progress_method("paper")
class PaperProgress(ProgressMethod):
    """SRPO paper (appendix B): a success's prefix against its own full video (min-max, ends at
    1, computed in pass 1), a failure's against the nearest success-cluster centre
    (`failure_reward`: alpha * sigmoid of the distance standardised over the task's failures, or
    the benchmark's 1 - d / max d)."""

    def score(self, record, load_steps, to_success, scale):
        if record["success"]:
            return record["progress"]
        return failure_curve(to_success, scale, self.cfg)


@register_progress_method("aligned")
class AlignedProgress(ProgressMethod):
    """Every episode along the task's reference successes (`alignment.aligned_progress`): the
    expected normalised reference time of where it is, one scale for successes and failures; a
    success is never aligned to itself."""

    @classmethod
    def validate(cls, cfg: ProgressConfig) -> None:
        if cfg.mode != "causal":
            raise ValueError(
                "--progress.method=aligned needs per-frame features: --progress.mode=causal."
            )
        if cfg.references < 1:
            raise ValueError(f"--progress.references={cfg.references} must be >= 1.")
        if cfg.context_weight < 0:
            raise ValueError(f"--progress.context_weight={cfg.context_weight} must be >= 0.")
        if not 0 <= cfg.jump < 1:
            raise ValueError(f"--progress.jump={cfg.jump} must be in [0, 1).")

    def fit(self, successes, load_steps, own_references):
        videos = np.stack([r["video"] for r in successes])
        indices = [int(r["episode_index"]) for r in successes]
        # only the chosen references' features are loaded: memory is K episodes per task
        chosen = fit_references(
            _LazyList(successes, lambda r: step_embeddings(load_steps(r), self.cfg.context_weight)),
            videos,
            indices,
            self.cfg.references,
        )
        self.references: AlignedReferences = chosen
        self.own_references = own_references
        return chosen.summary()

    def score(self, record, load_steps, to_success, scale):
        refs = self.references
        own = int(record["episode_index"]) if self.own_references else None
        others = [e for e, i in zip(refs.embeddings, refs.episode_indices, strict=True) if i != own]
        # a task's only success has no other success to refer to: it is aligned to itself
        others = others or refs.embeddings
        query = step_embeddings(load_steps(record), self.cfg.context_weight)
        return aligned_progress(query, others, refs.bandwidth, self.cfg.jump)


class _LazyList:
    """A read-only sequence whose items are computed on access (so unchosen ones never load)."""

    def __init__(self, items: list, load):
        self.items, self.load = items, load

    def __getitem__(self, i: int):
        return self.load(self.items[i])

    def __len__(self) -> int:
        return len(self.items)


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
