"""A small LeRobotDataset v3 written with LeRobot's own writer, for the progress-model tests.

A coloured blob travels from a start corner to a goal marker. Successes reach the goal by one of
two routes (over or under the centre: two success strategies); failures stall near the start or
wander half-way and come back. `sim.progress` is the covered fraction of the straight-line route.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

TASKS = ("move the red blob to the goal", "move the blue blob to the goal")
COLOURS = ((220, 40, 40), (40, 60, 220))


def _path(kind: str, length: int, rng: np.random.Generator) -> np.ndarray:
    """Blob centre per frame in [0, 1]^2, and the fraction of the way to the goal."""
    s = np.linspace(0.0, 1.0, length)
    if kind == "stall":
        s = np.minimum(s, rng.uniform(0.05, 0.15))
    elif kind == "wander":
        turn = rng.uniform(0.4, 0.6)
        s = np.where(s < turn, s, 2 * turn - s).clip(0, 1) * rng.uniform(0.7, 1.0)
    start, goal = np.array([0.2, 0.2]), np.array([0.8, 0.8])
    centre = start + s[:, None] * (goal - start)
    bend = 0.25 * np.sin(np.pi * s)[:, None] * np.array([1.0, -1.0])
    centre = centre + (bend if kind == "success_over" else -bend)
    centre += rng.normal(0, 0.005, size=centre.shape)
    return centre, s


def _render(centre: np.ndarray, colour: tuple[int, int, int], size: int) -> np.ndarray:
    yy, xx = np.mgrid[0:size, 0:size] / size
    frame = np.full((size, size, 3), 235, dtype=np.uint8)
    goal = (np.abs(yy - 0.8) < 0.08) & (np.abs(xx - 0.8) < 0.08)
    frame[goal] = (40, 160, 60)
    blob = (yy - centre[1]) ** 2 + (xx - centre[0]) ** 2 < 0.09**2
    frame[blob] = colour
    return frame


def write_synthetic_dataset(
    root: Path,
    successes_per_task: int = 6,
    failures_per_task: int = 3,
    length: int = 24,
    size: int = 48,
    seed: int = 0,
    success_in_episode_meta: bool = True,
    with_labels: bool = True,
) -> Path:
    """Write the dataset at `root` (must not exist) and return it."""
    rng = np.random.default_rng(seed)
    features = {
        "observation.images.front": {
            "dtype": "video",
            "shape": (size, size, 3),
            "names": ["height", "width", "channels"],
        },
        "observation.state": {"dtype": "float32", "shape": (2,), "names": None},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
        "sim.progress": {"dtype": "float32", "shape": (1,), "names": None},
    }
    if with_labels:
        features["next.success"] = {"dtype": "bool", "shape": (1,), "names": None}
    ds = LeRobotDataset.create(
        "test/synthetic_blob",
        fps=10,
        features=features,
        root=root,
        use_videos=True,
        video_backend="pyav",
    )
    outcomes = []
    for task, colour in zip(TASKS, COLOURS, strict=True):
        kinds = [("success_over", "success_under")[i % 2] for i in range(successes_per_task)]
        kinds += [("stall", "wander")[i % 2] for i in range(failures_per_task)]
        for kind in kinds:
            centre, covered = _path(kind, length + int(rng.integers(0, 6)), rng)
            success = kind.startswith("success")
            for t in range(len(centre)):
                frame = {
                    "observation.images.front": _render(centre[t], colour, size),
                    "observation.state": centre[t].astype(np.float32),
                    "action": centre[min(t + 1, len(centre) - 1)].astype(np.float32),
                    "sim.progress": np.array([covered[t]], dtype=np.float32),
                    "task": task,
                }
                if with_labels:
                    frame["next.success"] = np.array([success and t == len(centre) - 1])
                ds.add_frame(frame)
            ds.save_episode()
            outcomes.append(success)
    ds.finalize()
    if success_in_episode_meta:
        _add_episode_column(root, "success", outcomes)
    return root


def _add_episode_column(root: Path, name: str, values: list[bool]) -> None:
    """Add a per-episode column to meta/episodes, as a recorder storing outcomes there would."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    for path in sorted((root / "meta" / "episodes").rglob("*.parquet")):
        table = pq.read_table(path)
        rows = table.column("episode_index").to_numpy()
        table = table.append_column(name, pa.array([values[i] for i in rows]))
        pq.write_table(table, path)


def session_dataset(tmp_path_factory, name: str = "blob", **kwargs) -> Path:
    """The synthetic dataset `name`, written once per test session and shared by test modules."""
    root = tmp_path_factory.getbasetemp() / "progress_datasets" / name
    if not (root / "meta" / "info.json").is_file():
        root.parent.mkdir(parents=True, exist_ok=True)
        write_synthetic_dataset(root, **kwargs)
    return root
