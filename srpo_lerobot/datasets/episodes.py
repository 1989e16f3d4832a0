"""Stream a LeRobotDataset v3 one episode at a time: frame columns, outcome label and decoded video.

Progress scoring touches every frame of every episode once; reading through LeRobot's own
metadata and PyAV decoder, one episode in memory at a time, keeps memory flat in the dataset size.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

from srpo_lerobot.datasets.checkpointed_dataset import check_committed
from srpo_lerobot.datasets.labels import LABELS_FILENAME, EpisodeLabels, resolve_labels
from srpo_lerobot.datasets.video_decode import decode_frames

logger = logging.getLogger(__name__)

CAMERA_PREFIX = "observation.images."  # LeRobot's image feature namespace
DEFAULT_CAMERA = "observation.images.front"
FRAME_COLUMNS = ("index", "episode_index", "frame_index", "timestamp", "task_index")


class DatasetError(ValueError):
    """A dataset that cannot be scored as asked; the message names the problem and the fix."""


V21_CONVERT = (
    "python -m lerobot.scripts.convert_dataset_v21_to_v30 --repo-id=local/{name} --root={root}"
    " --push-to-hub=false"
)


def resolve_camera(name: str, video_keys: list[str], root: Path) -> str:
    """A video feature of exactly this name, else `observation.images.<name>` for a bare name;
    the default name on a dataset with a single camera means that camera."""
    if name in video_keys:
        return name
    if "." not in name and f"{CAMERA_PREFIX}{name}" in video_keys:
        return f"{CAMERA_PREFIX}{name}"
    if name == DEFAULT_CAMERA and len(video_keys) == 1:
        logger.info(
            "Using the dataset's only camera %r (--dataset.camera to choose)", video_keys[0]
        )
        return video_keys[0]
    raise DatasetError(
        f"Camera {name!r} is not a video feature of {root}; "
        f"choose from {video_keys} with --dataset.camera=... (comma-separated for several)"
    )


@dataclass
class DatasetConfig:
    """Where the episodes are and which labels to read from them."""

    # Local dataset root (the folder holding meta/, data/, videos/).
    root: Path | None = None
    # Repo id recorded in the dataset; only used as a name, nothing is downloaded.
    repo_id: str = "local/dataset"
    # Camera whose video is encoded; several, comma-separated, are stacked on the channel axis
    # (frames (T, H, W, 3 * cameras)), e.g. "observation.images.front,observation.images.wrist".
    # A video feature of exactly this name wins ("image"); else a bare name ("wrist") means
    # LeRobot's "observation.images.wrist". Left at the default on a one-camera dataset: that camera.
    camera: str = DEFAULT_CAMERA
    # Per-episode success label: a meta/episodes column, or a bool frame feature (its last frame).
    # Used when there is no labels file (see --dataset.labels).
    success_key: str = "success"
    # Labels file written by srpo-label (default: <root>/srpo_labels.json when it exists); it
    # takes precedence over --dataset.success_key.
    labels: Path | None = None
    # Episodes the labels file leaves unlabelled: "exclude" (not scored, not references) or
    # "failure" (scored as failures).
    unlabelled: str = "exclude"
    # Optional ground-truth progress frame feature (benchmarks only; missing is fine).
    ground_truth_key: str = "sim.progress"
    # Restrict to these episode indices (None = all).
    episodes: list[int] | None = None

    def __post_init__(self) -> None:
        self.camera = ",".join(c for c in (c.strip() for c in self.camera.split(",")) if c)
        if self.unlabelled not in ("exclude", "failure"):
            raise DatasetError(
                f"--dataset.unlabelled={self.unlabelled!r} is not one of ['exclude', 'failure']."
            )

    @property
    def cameras(self) -> list[str]:
        return self.camera.split(",") if self.camera else []


@dataclass
class Episode:
    """One episode's frames and labels, as read from the dataset."""

    episode_index: int
    task: str
    success: bool  # False for every episode of a reader opened with require_labels=False
    index: np.ndarray  # global frame index (int64, T)
    frame_index: np.ndarray  # frame index within the episode (int64, T)
    frames: np.ndarray | None = None  # uint8 (T, H, W, 3), None when not decoded
    ground_truth: np.ndarray | None = None  # float32 (T,) sim progress, when the dataset has it
    extra: dict = field(default_factory=dict)

    @property
    def length(self) -> int:
        return len(self.index)


def load_metadata(cfg: DatasetConfig) -> LeRobotDatasetMetadata:
    """Open a local dataset's metadata, with errors that say what is missing."""
    if cfg.root is None:
        raise DatasetError(
            "No dataset given: pass --dataset.root=DIR (a LeRobotDataset v3 folder)."
        )
    root = Path(cfg.root)
    if not (root / "meta" / "info.json").is_file():
        raise DatasetError(
            f"{root} is not a LeRobotDataset v3 folder (no meta/info.json); "
            "pass --dataset.root pointing at the folder that holds meta/, data/ and videos/."
        )
    check_codebase_version(root)
    check_committed(root)  # a recording killed mid-way: name the repair, not a parquet error
    meta = LeRobotDatasetMetadata(cfg.repo_id, root=root)
    # one spelling downstream (cache keys, checkpoints): full feature keys
    cfg.camera = ",".join(resolve_camera(c, meta.video_keys, root) for c in cfg.cameras or [""])
    shapes = {tuple(meta.features[c]["shape"]) for c in cfg.cameras}
    if len(shapes) > 1:
        raise DatasetError(
            f"Cameras {cfg.cameras} have different image shapes {shapes}; stack only equal sizes."
        )
    return meta


def check_codebase_version(root: Path) -> None:
    """A LeRobot v3 folder, or an error naming the fix (v2.1: LeRobot's offline converter)."""
    info = root / "meta" / "info.json"
    if not info.is_file():
        raise DatasetError(
            f"{root} is not a LeRobotDataset v3 folder (no meta/info.json); "
            "pass --dataset.root pointing at the folder that holds meta/, data/ and videos/."
        )
    version = str(json.loads(info.read_text()).get("codebase_version", "unknown"))
    if version.startswith("v2"):
        command = V21_CONVERT.format(name=root.name, root=root)
        raise DatasetError(
            f"{root} is a LeRobot {version} dataset; srpo-lerobot reads v3.0. Convert it with "
            f"LeRobot's converter (offline, in place; the original is kept as {root}_old): {command}"
        )


def dataset_fingerprint(meta: LeRobotDatasetMetadata) -> str:
    """Hash of what identifies the data (info.json and the episode table), for checkpoint checks."""
    digest = hashlib.sha256()
    digest.update(json.dumps(meta.info.to_dict(), sort_keys=True, default=str).encode())
    for name in ("episode_index", "length", "dataset_from_index", "dataset_to_index"):
        digest.update(np.asarray(meta.episodes[name]).tobytes())
    return digest.hexdigest()[:16]


def unscorable_episodes_error(
    root: Path, repo_id: str, problems: list[tuple[int, str]]
) -> DatasetError:
    """One rule for episodes that cannot be read or scored: refuse, naming each and the fix (a
    dataset without them), rather than score the rest into a file that fits no dataset."""
    bad = sorted(ep for ep, _ in problems)
    details = "; ".join(f"episode {ep}: {problem}" for ep, problem in sorted(problems))
    name = Path(root).name
    return DatasetError(
        f"{len(bad)} episode(s) of {root} cannot be scored ({details}). Nothing was written. "
        "Re-record them, or score and train on a copy without them: `lerobot-edit-dataset "
        f"--repo_id {repo_id} --root {root} --new_repo_id local/{name}_clean --new_root "
        f"{root}_clean --operation.type delete_episodes --operation.episode_indices '{bad}'`"
    )


def _success_labels(meta: LeRobotDatasetMetadata, cfg: DatasetConfig) -> np.ndarray | None:
    """Per-episode success from meta/episodes, or None when the key is a frame feature instead."""
    if cfg.success_key in meta.episodes.column_names:
        return np.asarray(meta.episodes[cfg.success_key], dtype=bool).reshape(-1)
    if cfg.success_key in meta.features:
        return None
    candidates = [k for k in meta.features if "success" in k]
    candidates += [k for k in meta.episodes.column_names if "success" in k]
    raise DatasetError(
        f"No success labels for {meta.root}: no {LABELS_FILENAME} beside it, and "
        f"{cfg.success_key!r} is neither a meta/episodes column nor a frame feature. Label the "
        f"episodes with `srpo-label --dataset.root={meta.root} --success=[...] --failure=[...]` "
        f"(or --csv, --from_feature, --review=true), or point --dataset.success_key at a label "
        f"column (candidates found: {candidates or 'none'})."
    )


def episode_indices(meta: LeRobotDatasetMetadata, cfg: DatasetConfig) -> list[int]:
    all_indices = [int(i) for i in meta.episodes["episode_index"]]
    if cfg.episodes is None:
        return all_indices
    unknown = sorted(set(cfg.episodes) - set(all_indices))
    if unknown:
        raise DatasetError(
            f"Episodes {unknown} are not in {meta.root} (it has 0..{len(all_indices) - 1})."
        )
    return list(cfg.episodes)


class EpisodeReader:
    """Iterates episodes, holding one data parquet file and one episode's video in memory."""

    def __init__(
        self,
        cfg: DatasetConfig,
        require_labels: bool = True,
        image_size: int | None = None,
    ):
        self.cfg = cfg
        self.meta = load_metadata(cfg)
        self.root = Path(self.meta.root)
        # meta/episodes row of each episode_index: rows need not be in episode order
        self._rows = {int(e): r for r, e in enumerate(self.meta.episodes["episode_index"])}
        # frames larger than image_size are resized to image_size x image_size while decoding
        # (smaller ones are kept: upscaling adds cost, not information); None / 0: native size
        height, width = self.meta.features[cfg.cameras[0]]["shape"][:2]
        self.image_size = image_size if image_size and max(height, width) > image_size else None
        self.labelled = True
        self.episode_labels: EpisodeLabels | None = None
        try:
            self.episode_labels = resolve_labels(self.meta, cfg)
            if self.episode_labels is not None:
                self.success = self.episode_labels.success
            else:
                self.success = _success_labels(self.meta, cfg)
        except (DatasetError, ValueError):
            if require_labels:
                raise
            self.labelled, self.success = False, np.zeros(self.meta.total_episodes, dtype=bool)
        self.tasks = {
            int(i): str(t)
            for t, i in zip(self.meta.tasks.index, self.meta.tasks["task_index"], strict=True)
        }
        self._table_path: Path | None = None
        self._table = None
        self._columns = list(FRAME_COLUMNS)
        if self.success is None:
            self._columns.append(cfg.success_key)
        self.has_ground_truth = cfg.ground_truth_key in self.meta.features
        if self.has_ground_truth:
            self._columns.append(cfg.ground_truth_key)

    @property
    def indices(self) -> list[int]:
        """The episodes asked for; with a labels file, less those it leaves out (unlabelled)."""
        indices = episode_indices(self.meta, self.cfg)
        if self.labelled and self.episode_labels is not None:
            indices = self.episode_labels.keep(indices)
        return indices

    def _episode_row(self, ep_idx: int) -> dict:
        return self.meta.episodes[self._rows[ep_idx]]

    def _episode_table(self, ep_idx: int) -> dict[str, np.ndarray]:
        ep = self._episode_row(ep_idx)
        path = self.root / self.meta.data_path.format(
            chunk_index=ep["data/chunk_index"], file_index=ep["data/file_index"]
        )
        if path != self._table_path:
            self._table = pq.read_table(path, columns=self._columns)
            self._table_path = path
            self._episode_column = self._table.column("episode_index").to_numpy()
        rows = np.flatnonzero(self._episode_column == ep_idx)
        part = self._table.take(rows)
        return {
            name: np.stack(part.column(name).to_numpy(zero_copy_only=False))
            for name in self._columns
        }

    def read(self, ep_idx: int, decode: bool = True) -> Episode:
        cols = self._episode_table(ep_idx)
        length = len(cols["index"])
        if length == 0:
            raise DatasetError(f"Episode {ep_idx} has no frames in {self._table_path}.")
        order = np.argsort(cols["frame_index"], kind="stable")
        cols = {k: v[order] for k, v in cols.items()}
        if self.success is not None:
            success = bool(self.success[self._rows[ep_idx]])
        else:
            success = bool(np.asarray(cols[self.cfg.success_key]).reshape(length, -1)[-1, 0])
        task = self.tasks[int(cols["task_index"][0])]
        ground_truth = None
        if self.has_ground_truth:
            ground_truth = np.asarray(cols[self.cfg.ground_truth_key], dtype=np.float32).reshape(
                length, -1
            )[:, 0]
        frames = self._decode(ep_idx, cols["timestamp"]) if decode else None
        return Episode(
            episode_index=ep_idx,
            task=task,
            success=success,
            index=cols["index"].astype(np.int64),
            frame_index=cols["frame_index"].astype(np.int64),
            frames=frames,
            ground_truth=ground_truth,
        )

    @property
    def frame_shape(self) -> tuple[int, int, int]:
        """Shape of one decoded frame: (H, W, 3 * number of cameras), after any resize."""
        height, width, channels = self.meta.features[self.cfg.cameras[0]]["shape"]
        if self.image_size:
            height = width = self.image_size
        return int(height), int(width), int(channels) * len(self.cfg.cameras)

    def _decode(self, ep_idx: int, timestamps: np.ndarray) -> np.ndarray:
        frames = [self.decode_camera(ep_idx, camera, timestamps) for camera in self.cfg.cameras]
        return frames[0] if len(frames) == 1 else np.concatenate(frames, axis=-1)

    def decode_camera(self, ep_idx: int, key: str, timestamps: np.ndarray) -> np.ndarray:
        """uint8 (T, H, W, 3) frames of camera `key` at the episode's `timestamps` (seconds)."""
        ep = self._episode_row(ep_idx)
        path = self.root / self.meta.video_path.format(
            video_key=key,
            chunk_index=ep[f"videos/{key}/chunk_index"],
            file_index=ep[f"videos/{key}/file_index"],
        )
        if not path.is_file():
            raise DatasetError(f"Episode {ep_idx}: video {path} for {key} is missing.")
        start = float(ep[f"videos/{key}/from_timestamp"])
        query = start + np.asarray(timestamps, dtype=np.float64)
        size = (self.image_size, self.image_size) if self.image_size else None
        try:
            return decode_frames(path, query, tolerance_s=0.5 / self.meta.fps, size=size)
        except Exception as err:  # PyAV raises several types for corrupt files
            raise DatasetError(f"Episode {ep_idx}: cannot decode {path} ({key}): {err}") from err

    def __iter__(self) -> Iterator[Episode]:
        for ep_idx in self.indices:
            yield self.read(ep_idx)


def read_frame_columns(root: Path, columns: list[str]) -> pd.DataFrame:
    """Per-frame columns of a dataset's data files (plus `index`), sorted by the global `index`:
    the one way the project reads raw frame data without decoding videos."""
    files = sorted(Path(root).glob("data/*/*.parquet"))
    if not files:
        raise DatasetError(f"{root} has no data/*/*.parquet files: not a LeRobotDataset v3 folder")
    wanted = ["index", *[c for c in columns if c != "index"]]
    table = pd.concat(pd.read_parquet(f, columns=wanted) for f in files)
    return table.sort_values("index", kind="stable").reset_index(drop=True)
