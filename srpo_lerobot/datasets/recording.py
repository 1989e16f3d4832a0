"""The library behind srpo-record (usage and flags: `srpo_lerobot/scripts/record.py`): scripted sim
episodes recorded into a LeRobotDataset v3 by sim workers, committed in segments."""

from __future__ import annotations

import logging
import signal
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from sim_xarm7.env import XArm7Env
from sim_xarm7.recording import (
    PAPER_FAILURE_MIX,
    dataset_features,
    plan_episode,
    resolve_tasks,
    simulate_episodes,
    task_mode_weights,
    validate_mix,
)
from sim_xarm7.tasks import ENV_STATE_DIM
from srpo_lerobot.utils.atomic_files import write_text_atomically

if TYPE_CHECKING:
    from srpo_lerobot.datasets.checkpointed_dataset import CheckpointedDataset

logger = logging.getLogger(__name__)

ROBOT_TYPE = "xarm7_sim"


@dataclass
class RecordDatasetConfig:
    """Where the dataset goes."""

    # Dataset root (the folder that will hold meta/, data/, videos/). Must not exist unless --resume.
    root: Path | None = None
    # Name stored in the dataset metadata; nothing is uploaded.
    repo_id: str = "local/sim_xarm7"
    # Episodes between commits; an interruption loses at most the uncommitted ones.
    commit_every: int = 10


@dataclass
class RecordConfig:
    """What to record. task, mix, seed, image_size and fps define the dataset's content."""

    # A task name (put_apple, put_pear, select_card, wipe_board, fold_towel), several comma-separated
    # (round-robin in that order), or `all` (every task, round-robin).
    task: str = "put_apple"
    # Total episodes in the dataset (with --resume: record until it has this many).
    num_episodes: int = 50
    dataset: RecordDatasetConfig = field(default_factory=RecordDatasetConfig)
    # Expert mode -> probability; modes a task does not support are dropped and the rest renormalised.
    mix: dict[str, float] = field(default_factory=lambda: dict(PAPER_FAILURE_MIX))
    # Square camera image size in pixels (both cameras).
    image_size: int = 96
    # Control and video frame rate.
    fps: int = 10
    seed: int = 0
    # Simulation processes (0 = simulate in the main process).
    num_workers: int = 2
    # Continue an interrupted recording at --dataset.root instead of refusing an existing root.
    resume: bool = False
    # Only roll --dataset.root back to its last commit (drop what a killed run left uncommitted)
    # and exit; --resume=true does the same before it records on.
    repair: bool = False

    def recipe(self) -> dict[str, Any]:
        """The fields a resumed recording must share with the stored one."""
        return {
            "task": self.task,
            "tasks": list(resolve_tasks(self.task)),  # what `all` meant when recording started
            "mix": self.mix,
            "seed": self.seed,
            "image_size": self.image_size,
            "fps": self.fps,
        }


def validate(cfg: RecordConfig) -> tuple[tuple[str, ...], dict[str, float]]:
    """Reject bad input before anything touches the disk; returns (tasks, mix)."""
    tasks = resolve_tasks(cfg.task)
    mix = validate_mix(cfg.mix)
    for task in tasks:  # every task must be able to draw some mode from the mix
        task_mode_weights(task, mix)
    if cfg.dataset.root is None:
        raise ValueError("--dataset.root is required (the folder to write the dataset to)")
    if cfg.num_episodes < 1:
        raise ValueError(f"--num_episodes must be >= 1, got {cfg.num_episodes}")
    if cfg.num_workers < 0:
        raise ValueError(f"--num_workers must be >= 0, got {cfg.num_workers}")
    if cfg.dataset.commit_every < 1:
        raise ValueError(f"--dataset.commit_every must be >= 1, got {cfg.dataset.commit_every}")
    # The env's own checks (image size, fps vs physics step), before any file is written.
    XArm7Env(tasks[0], image_size=cfg.image_size, fps=cfg.fps, render_mode=None).close()
    from srpo_lerobot.datasets.checkpointed_dataset import is_unstarted_recording

    root = cfg.dataset.root
    if root.exists() and not cfg.resume and not is_unstarted_recording(root):
        raise FileExistsError(
            f"{cfg.dataset.root} already exists; pass --resume=true to continue recording it, "
            "or choose a new --dataset.root (an existing dataset is never overwritten)"
        )
    return tasks, mix


def _raise_keyboard_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def open_dataset(cfg: RecordConfig) -> CheckpointedDataset:
    """Create the dataset, or reopen it (rolled back to its last commit) when resuming."""
    # LeRobot is imported here, not at the top: spawned simulation workers re-import this module.
    from srpo_lerobot.datasets.checkpointed_dataset import (
        CheckpointedDataset,
        is_unstarted_recording,
    )

    root = cfg.dataset.root
    if root.exists() and not is_unstarted_recording(root):
        return CheckpointedDataset.resume(root, cfg.dataset.repo_id, cfg.recipe())
    return CheckpointedDataset.create(
        root,
        cfg.dataset.repo_id,
        fps=cfg.fps,
        features=dataset_features(cfg.image_size, ENV_STATE_DIM),
        recipe=cfg.recipe(),
        robot_type=ROBOT_TYPE,
    )


def write_dataset_card(root: Path, cfg: RecordConfig) -> Path:
    """README.md in the dataset root: what a reader (or the Hub) needs before using the data."""
    import pandas as pd

    episodes = pd.concat(
        pd.read_parquet(
            p, columns=["episode_index", "length", "success", "expert_mode", "task_name"]
        )
        for p in sorted((Path(root) / "meta/episodes").glob("*/*.parquet"))
    )
    by_task = episodes.groupby("task_name").agg(
        episodes=("episode_index", "size"),
        success_rate=("success", "mean"),
        frames=("length", "sum"),
    )
    modes = episodes.groupby(["expert_mode", "success"]).size().unstack(fill_value=0)
    lines = [
        f"# {cfg.dataset.repo_id}",
        "",
        "Scripted xArm7 episodes recorded in simulation by `srpo-record` (srpo-lerobot), a",
        "LeRobotDataset v3.0. Per-episode labels are columns of `meta/episodes`: `success` (the",
        "env's success detector), `expert_mode` (the scripted behaviour) and `task_name`.",
        "",
        f"- episodes: {len(episodes)}, frames: {int(episodes['length'].sum())}, fps: {cfg.fps}",
        f"- success rate: {episodes['success'].mean():.1%}",
        f"- cameras: {cfg.image_size}x{cfg.image_size}; seed: {cfg.seed}",
        f"- command: `{' '.join(['srpo-record', *sys.argv[1:]])}`",
        "",
        "| task | episodes | frames | success rate |",
        "| --- | --- | --- | --- |",
        *(
            f"| {task} | {row.episodes} | {row.frames} | {row.success_rate:.1%} |"
            for task, row in by_task.iterrows()
        ),
        "",
        "| mode | successes | failures |",
        "| --- | --- | --- |",
        *(
            f"| {mode} | {int(row.get(True, 0))} | {int(row.get(False, 0))} |"
            for mode, row in modes.iterrows()
        ),
        "",
    ]
    path = Path(root) / "README.md"
    write_text_atomically(path, "\n".join(lines))
    return path


def record(cfg: RecordConfig) -> dict[str, Any]:
    """Record until the dataset at cfg.dataset.root has cfg.num_episodes episodes; returns a summary."""
    tasks, mix = validate(cfg)
    return record_into(open_dataset(cfg), cfg, tasks, mix)


def record_into(
    writer: CheckpointedDataset, cfg: RecordConfig, tasks: tuple[str, ...], mix: dict[str, float]
) -> dict[str, Any]:
    """Append planned episodes to `writer` until it holds cfg.num_episodes; commits on every exit."""
    root = writer.root
    start_index = writer.committed_episodes
    if start_index >= cfg.num_episodes:
        logger.info(
            "%s already has %d >= %d episodes; nothing to record",
            root,
            start_index,
            cfg.num_episodes,
        )
        writer.commit(reopen=False)
        return {"root": str(root), "episodes_recorded": 0, "episodes_total": start_index}

    plans = (plan_episode(i, tasks, mix, cfg.seed) for i in range(start_index, cfg.num_episodes))
    outcomes: Counter[tuple[str, str, bool]] = Counter()
    frames = 0
    start = time.perf_counter()
    # Ctrl-C and kill both stop the run cleanly, whatever handler an imported library installed.
    previous = {
        sig: signal.signal(sig, _raise_keyboard_interrupt)
        for sig in (signal.SIGINT, signal.SIGTERM)
    }
    progress = tqdm(
        total=cfg.num_episodes,
        initial=start_index,
        unit="ep",
        desc="srpo-record",
        dynamic_ncols=True,
    )
    try:
        for episode in simulate_episodes(plans, cfg.image_size, cfg.fps, cfg.num_workers):
            plan = episode.plan
            writer.add_episode(
                episode.frames,
                task=episode.task_description,
                labels={
                    "success": episode.success,
                    "expert_mode": plan.mode,
                    "task_name": plan.task,
                },
            )
            outcomes[(plan.task, plan.mode, episode.success)] += 1
            frames += episode.length
            if writer.num_episodes - writer.committed_episodes >= cfg.dataset.commit_every:
                writer.commit()
            done = sum(outcomes.values())
            successes = sum(n for (_, _, ok), n in outcomes.items() if ok)
            rate = done / (time.perf_counter() - start)
            progress.set_postfix_str(f"{rate:.2f} ep/s, success {successes / done:.0%}")
            progress.update()
    finally:
        progress.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        try:
            writer.commit(reopen=False)  # an interrupted run still keeps every saved episode
        except BaseException:
            writer.release()  # e.g. a full disk: a repair or resume may follow in this process
            raise
    wall = time.perf_counter() - start
    episodes = sum(outcomes.values())
    write_dataset_card(root, cfg)
    return {
        "root": str(root),
        "episodes_recorded": episodes,
        "episodes_total": writer.committed_episodes,
        "frames_recorded": frames,
        "wall_s": wall,
        "episodes_per_s": episodes / wall,
        "realtime_factor": frames / cfg.fps / wall,
        "success_rate": sum(n for (_, _, ok), n in outcomes.items() if ok) / episodes,
        "outcomes": [
            {"task": task, "mode": mode, "success": ok, "episodes": n}
            for (task, mode, ok), n in sorted(outcomes.items())
        ],
    }
