"""A LeRobotDataset v3 written in committed segments, so an interrupted recording keeps every
committed episode readable and a resumed one continues exactly where the last commit ended.

LeRobot keeps its parquet writers open until `finalize()` and bumps meta/info.json at every
`save_episode()`, so a killed process leaves a dataset that does not load. Here every commit
finalizes the dataset, adds the per-episode labels to meta/episodes and then atomically writes
meta/srpo_record.json (the commit point: the recipe, the committed files and meta contents).
Reopening rolls anything newer than that back. LeRobot starts new data, video and episode files
after every `resume`, so committed files are never rewritten by later segments.
"""

from __future__ import annotations

import fcntl
import json
import logging
import shutil
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from lerobot.datasets import LeRobotDataset
from lerobot.utils.utils import SuppressProgressBars

from srpo_lerobot.utils.atomic_files import write_atomically

logger = logging.getLogger(__name__)
# LeRobot's streaming encoder drops a frame (with only a warning) when its 30-frame queue is full,
# which happens whenever the encoder thread gets less CPU than the sim; the episode's video is
# then shorter than its parquet and training fails on a missing timestamp. 0 = no bound: the
# queue holds the episode's frames until they are encoded, none is dropped.
UNBOUNDED_ENCODER_QUEUE = 0

STATE_PATH = "meta/srpo_record.json"
LOCK_PATH = "meta/.srpo_record.lock"
COMMITTED_DIRS = ("data", "videos", "meta/episodes")
VIDEO_BACKEND = "pyav"  # torchcodec cannot load on these machines
INTERRUPTS = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def interrupts_deferred() -> Iterator[None]:
    """Hold Ctrl-C / SIGTERM until the block ends, then deliver it to the previous handler.

    LeRobot's `save_episode` pops the episode buffer's size first; interrupted after that, the
    buffer can be neither saved nor cleared and the commit that should keep the run's episodes
    fails. Signal handlers can only be set from the main thread; elsewhere nothing is deferred."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []
    previous = {sig: signal.signal(sig, lambda sig, _: received.append(sig)) for sig in INTERRUPTS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if received:
            signal.raise_signal(received[0])


# How every create / resume of the dataset writes videos: streamed, with no frame dropped.
WRITE_OPTIONS = {
    "video_backend": VIDEO_BACKEND,
    "streaming_encoding": True,
    "encoder_queue_maxsize": UNBOUNDED_ENCODER_QUEUE,
}


def repair_command(root: Path) -> str:
    return f"srpo-record --repair=true --dataset.root={root}"


class UncommittedRecordingError(ValueError):
    """A dataset with files newer than its last srpo-record commit (a recording killed mid-way)."""


def uncommitted_files(root: Path) -> list[str] | None:
    """Files of `root` written after its last srpo-record commit ([] when consistent), or None
    when srpo-record did not write it. Frame images / encoder temp dirs count as uncommitted."""
    state_path = Path(root) / STATE_PATH
    if not state_path.is_file():
        return None
    state = json.loads(state_path.read_text())
    committed = set(state["files"])
    extra = [
        path.relative_to(root).as_posix()
        for directory in COMMITTED_DIRS
        for path in sorted((root / directory).rglob("*"))
        if path.is_file() and path.relative_to(root).as_posix() not in committed
    ]
    extra += [p.name + "/" for p in [root / "images", *root.glob("tmp*")] if p.is_dir()]
    if (root / "meta/info.json").read_text() != state["info_json"]:
        extra.append("meta/info.json (changed)")
    return extra


def check_committed(root: Path) -> None:
    """Refuse a dataset whose last srpo-record run died before committing, naming the repair."""
    extra = uncommitted_files(Path(root))
    if not extra:
        return
    if _locked_by_writer(Path(root)):
        raise UncommittedRecordingError(
            f"{root} is being written by a running srpo-record; wait for it to finish"
        )
    raise UncommittedRecordingError(
        f"{root} has an uncommitted tail from an interrupted srpo-record ({len(extra)} files, e.g. "
        f"{extra[0]}): roll it back to its last commit with `{repair_command(root)}` (or continue "
        "recording with the same command plus --resume=true)"
    )


def _locked_by_writer(root: Path) -> bool:
    lock = root / LOCK_PATH
    if not lock.is_file():
        return False
    with lock.open("r") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
    return False


# What LeRobotDataset.create writes before srpo-record's first commit record.
UNSTARTED_FILES = {"meta/info.json", LOCK_PATH}


def is_unstarted_recording(root: Path) -> bool:
    """A folder left by a recording killed before its first commit (or an empty folder): it
    holds no episode, so a rerun or a resume may start it afresh."""
    if (root / STATE_PATH).exists():
        return False
    files = {p.relative_to(root).as_posix() for p in root.rglob("*") if not p.is_dir()}
    return files <= UNSTARTED_FILES


def lock_for_writing(root: Path) -> IO:
    """Hold an exclusive lock on `root` (released when the returned file closes or the process
    dies), so a second writer, or a rollback under a live writer, cannot happen."""
    handle = (root / LOCK_PATH).open("a")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.close()
        raise BlockingIOError(
            f"another srpo-record process is writing {root}; wait for it or stop it first"
        ) from None
    return handle


class CheckpointedDataset:
    """Append-only episode writer over `LeRobotDataset` with crash-safe commits."""

    def __init__(
        self, dataset: LeRobotDataset, root: Path, repo_id: str, state: dict[str, Any], lock: IO
    ):
        self._dataset = dataset
        self.root = root
        self.repo_id = repo_id
        self._state = state
        self._lock = lock
        self._pending_labels: dict[int, dict[str, Any]] = {}

    @classmethod
    def create(
        cls,
        root: Path,
        repo_id: str,
        fps: int,
        features: dict,
        recipe: dict[str, Any],
        robot_type: str,
    ) -> CheckpointedDataset:
        """A new, empty dataset at `root` (which must not exist) recorded from `recipe`."""
        if root.exists() and is_unstarted_recording(root):
            if (root / LOCK_PATH).is_file():
                lock_for_writing(root).close()  # refuses while its writer is still alive
            logger.warning(
                "%s holds no committed episode (a recording stopped before its first commit): "
                "starting it afresh",
                root,
            )
            shutil.rmtree(root)
        if root.exists():
            raise FileExistsError(f"{root} already exists; it is never overwritten")
        dataset = LeRobotDataset.create(
            repo_id,
            fps=fps,
            features=features,
            root=root,
            robot_type=robot_type,
            use_videos=True,
            **WRITE_OPTIONS,
        )
        lock = lock_for_writing(root)
        state = {"recipe": recipe, "episodes": 0, "frames": 0, "files": []}
        writer = cls(dataset, root, repo_id, state, lock)
        writer._write_state()
        return writer

    @classmethod
    def resume(cls, root: Path, repo_id: str, recipe: dict[str, Any]) -> CheckpointedDataset:
        """Reopen a dataset this class wrote, rolling back anything after its last commit.

        `recipe` must equal the stored one (same seed, mix, sizes...), otherwise the resumed
        episodes would not continue the same dataset.
        """
        state_path = root / STATE_PATH
        if not state_path.is_file():
            raise FileNotFoundError(
                f"{root} has no {STATE_PATH}, so it was not written by srpo-record (or never "
                "committed); refusing to append to it. Choose a new --dataset.root."
            )
        state = json.loads(state_path.read_text())
        mismatched = {
            key: (state["recipe"].get(key), value)
            for key, value in recipe.items()
            if state["recipe"].get(key) != value
        }
        if mismatched:
            details = "; ".join(
                f"{k}: stored {old!r}, asked {new!r}" for k, (old, new) in mismatched.items()
            )
            raise ValueError(
                f"cannot resume {root} with a different recipe ({details}). Resume with the stored "
                "values or record into a new --dataset.root."
            )
        lock = lock_for_writing(root)
        removed = cls._roll_back(root, state)
        if removed:
            logger.warning(
                "rolled %s back to its last commit (%d episodes): removed %s",
                root,
                state["episodes"],
                removed,
            )
        dataset = LeRobotDataset.resume(repo_id, root=root, **WRITE_OPTIONS)
        return cls(dataset, root, repo_id, state, lock)

    @classmethod
    def repair(cls, root: Path) -> list[str]:
        """Roll `root` back to its last commit (what a resume does first) without recording;
        returns the removed files."""
        if not (root / STATE_PATH).is_file():
            raise FileNotFoundError(
                f"{root} has no {STATE_PATH}: nothing srpo-record can repair (it was not written "
                "by srpo-record, or never committed: record it again)"
            )
        lock = lock_for_writing(root)
        try:
            return cls._roll_back(root, json.loads((root / STATE_PATH).read_text()))
        finally:
            lock.close()

    @property
    def committed_episodes(self) -> int:
        return self._state["episodes"]

    @property
    def num_episodes(self) -> int:
        """Episodes saved so far, committed or not."""
        return self._state["episodes"] + len(self._pending_labels)

    def add_episode(self, frames: dict[str, np.ndarray], task: str, labels: dict[str, Any]) -> None:
        """Save one episode (`frames`: feature name -> (T, ...) array) with per-episode `labels`,
        which become meta/episodes columns at the next commit."""
        length = len(frames["action"])
        for t in range(length):
            self._dataset.add_frame(
                {key: values[t] for key, values in frames.items()} | {"task": task}
            )
        with interrupts_deferred():
            with SuppressProgressBars():  # `datasets` prints a progress bar per saved episode
                self._dataset.save_episode()
            self._pending_labels[self.num_episodes] = labels

    def commit(self, reopen: bool = True) -> None:
        """Make every saved episode durable and readable; `reopen=False` ends the recording.

        Safe to call again after an interruption inside a commit: every step is idempotent.
        """
        if self._dataset.has_pending_frames():  # an episode cut short by an interruption
            self._dataset.clear_episode_buffer()
        self._dataset.finalize()
        previous_files = set(self._state["files"])
        new_episode_files = [
            path
            for path in sorted((self.root / "meta/episodes").glob("*/*.parquet"))
            if path.relative_to(self.root).as_posix() not in previous_files
        ]
        for path in new_episode_files:
            self._add_labels(path)
        self._state["episodes"] = self._dataset.meta.total_episodes
        self._state["frames"] = self._dataset.meta.total_frames
        self._state["files"] = sorted(
            path.relative_to(self.root).as_posix()
            for directory in COMMITTED_DIRS
            for path in (self.root / directory).rglob("*")
            if path.is_file()
        )
        self._write_state()
        self._pending_labels.clear()
        if reopen:
            self._dataset = LeRobotDataset.resume(self.repo_id, root=self.root, **WRITE_OPTIONS)
        else:
            # the recording is over: release the lock and leave no lock file behind
            (self.root / LOCK_PATH).unlink(missing_ok=True)
            self._lock.close()

    def release(self) -> None:
        """Give up the write lock without committing (the dataset stays at its last commit)."""
        self._lock.close()

    def _add_labels(self, path: Path) -> None:
        table = pq.read_table(path)
        episode_indices = table.column("episode_index").to_pylist()
        missing = [i for i in episode_indices if i not in self._pending_labels]
        if missing:
            raise RuntimeError(f"{path} holds episodes {missing} that have no labels to commit")
        for name in self._pending_labels[episode_indices[0]]:
            values = [self._pending_labels[i][name] for i in episode_indices]
            if name in table.column_names:  # labelled by a commit that was interrupted
                table = table.drop_columns([name])
            table = table.append_column(name, pa.array(values))
        sink = pa.BufferOutputStream()
        pq.write_table(table, sink, compression="snappy")
        write_atomically(path, sink.getvalue().to_pybytes())

    def _write_state(self) -> None:
        meta = self.root / "meta"
        stats = meta / "stats.json"
        tasks = self._dataset.meta.tasks
        self._state["info_json"] = (meta / "info.json").read_text()
        self._state["stats_json"] = stats.read_text() if stats.is_file() else None
        self._state["tasks"] = [] if tasks is None else tasks.index.tolist()
        write_atomically(self.root / STATE_PATH, json.dumps(self._state, indent=1).encode())

    @staticmethod
    def _roll_back(root: Path, state: dict[str, Any]) -> list[str]:
        """Delete files written after the last commit and restore its meta files."""
        committed = set(state["files"])
        removed = []
        for directory in COMMITTED_DIRS:
            for path in sorted((root / directory).rglob("*")):
                if path.is_file() and path.relative_to(root).as_posix() not in committed:
                    path.unlink()
                    removed.append(path.relative_to(root).as_posix())
        # Frame images and encoder temp dirs of an episode that was being saved.
        for path in [root / "images", *root.glob("tmp*")]:
            if path.is_dir():
                shutil.rmtree(path)
                removed.append(path.relative_to(root).as_posix() + "/")
        meta = root / "meta"
        write_atomically(meta / "info.json", state["info_json"].encode())
        if state["stats_json"] is not None:
            write_atomically(meta / "stats.json", state["stats_json"].encode())
        else:
            (meta / "stats.json").unlink(missing_ok=True)
        if state["tasks"]:
            tasks = pd.DataFrame(
                {"task_index": range(len(state["tasks"]))},
                index=pd.Index(state["tasks"], name="task"),
            )
            write_atomically(meta / "tasks.parquet", tasks.to_parquet())
        else:
            (meta / "tasks.parquet").unlink(missing_ok=True)
        return removed
