"""Static PNG plots of SRPO progress for reports: a picture shows at once whether the reward
separates successes from failures, where a table of metrics only says by how much."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: reports are written on machines with no display
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.ticker import MaxNLocator

from srpo_lerobot.utils.atomic_files import atomic_path

SUCCESS_COLOUR = "#2a9d3f"
FAILURE_COLOUR = "#d1462f"


def save_figure(fig: plt.Figure, path: Path, dpi: int = 110) -> Path:
    """Write a figure as PNG atomically (temp file + rename), so a report never links a torn image."""
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi, bbox_inches="tight")
    finally:
        plt.close(fig)
    return Path(path)


def _task_axes(tasks: Sequence[str], height: float = 3.0) -> tuple[plt.Figure, list[plt.Axes]]:
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.2 * len(tasks), height), squeeze=False)
    return fig, list(axes[0])


def plot_progress_curves(progress: pd.DataFrame, episodes: pd.DataFrame, path: Path) -> Path:
    """Every episode's progress over its normalised time, coloured by outcome, one panel per task.

    `progress` has `episode_index, frame_index, progress`; `episodes` has `episode_index, task,
    success` (one row per episode).
    """
    tasks = sorted(episodes["task"].unique())
    fig, axes = _task_axes(tasks)
    outcome = episodes.set_index("episode_index")
    for ax, task in zip(axes, tasks, strict=True):
        for ep, frames in progress.groupby("episode_index", sort=True):
            if outcome.at[ep, "task"] != task:
                continue
            frames = frames.sort_values("frame_index")
            t = frames["frame_index"].to_numpy() / max(len(frames) - 1, 1)
            colour = SUCCESS_COLOUR if outcome.at[ep, "success"] else FAILURE_COLOUR
            ax.plot(t, frames["progress"].to_numpy(), color=colour, alpha=0.35, lw=1)
        ax.set_title(task, fontsize=9)
        ax.set_xlabel("episode time (normalised)")
        ax.set_ylim(-0.05, 1.05)
    axes[0].set_ylabel("progress R_t")
    _outcome_legend(axes[-1])
    fig.suptitle("SRPO progress per episode (green: success, red: failure)", fontsize=10, y=1.04)
    return save_figure(fig, path)


def plot_final_progress_histogram(
    progress: pd.DataFrame, episodes: pd.DataFrame, path: Path, bins: int = 20
) -> Path:
    """Histogram of each episode's final progress, per task and class: the separation the
    Progress Reward Benchmark's MMD / JSD / SMD measure."""
    final = progress.sort_values("frame_index").groupby("episode_index")["progress"].last()
    table = episodes.set_index("episode_index").join(final.rename("final_progress"), how="inner")
    tasks = sorted(table["task"].unique())
    fig, axes = _task_axes(tasks)
    edges = np.linspace(0.0, 1.0, bins + 1)
    for ax, task in zip(axes, tasks, strict=True):
        rows = table[table["task"] == task]
        for success, colour, label in (
            (True, SUCCESS_COLOUR, "success"),
            (False, FAILURE_COLOUR, "failure"),
        ):
            values = rows.loc[rows["success"] == success, "final_progress"].to_numpy()
            ax.hist(values, bins=edges, color=colour, alpha=0.6, label=f"{label} ({len(values)})")
        ax.set_title(task, fontsize=9)
        ax.set_xlabel("final progress")
        ax.legend(fontsize=7)
    axes[0].set_ylabel("episodes")
    return save_figure(fig, path)


def plot_weight_distribution(
    weights: np.ndarray, success: np.ndarray, path: Path, max_weight: float
) -> Path:
    """Distribution of per-frame AWR weights by episode outcome (log scale): shows how much of the
    batch the clip at `max_weight` and the failures' down-weighting actually move."""
    fig, ax = plt.subplots(figsize=(5.5, 3.2))
    edges = np.geomspace(max(float(weights.min()), 1e-4), max_weight * 1.01, 40)
    for flag, colour, label in (
        (True, SUCCESS_COLOUR, "frames of successes"),
        (False, FAILURE_COLOUR, "frames of failures"),
    ):
        ax.hist(weights[success == flag], bins=edges, color=colour, alpha=0.6, label=label)
    ax.set_xscale("log")
    ax.set_xlabel("AWR weight min(exp(A / beta), w_max)")
    ax.set_ylabel("frames")
    ax.axvline(1.0, color="grey", lw=0.8, ls="--")
    ax.legend(fontsize=7)
    return save_figure(fig, path)


def _outcome_legend(ax: plt.Axes) -> None:
    ax.plot([], [], color=SUCCESS_COLOUR, label="success")
    ax.plot([], [], color=FAILURE_COLOUR, label="failure")
    ax.legend(fontsize=7, loc="lower right")


def plot_success_by_round(results: dict, path: Path, levels: Sequence[float]) -> Path:
    """Online benchmark: each method's success rate per round (dots) and its trailing mean
    (line), one panel per task, so a lucky round is told apart from a trend; `levels` dashed."""
    tasks = sorted(results)
    fig, axes = _task_axes(tasks)
    for ax, task in zip(axes, tasks, strict=True):
        for i, (method, run) in enumerate(sorted(results[task].items())):
            colour = f"C{i}"
            rounds = np.arange(len(run["success_by_round"]))
            ax.plot(rounds, run["success_by_round"], ".", color=colour, alpha=0.35)
            label = f"{method} ({run['window_rounds']}-round mean)"
            ax.plot(rounds, run["success_trailing_mean"], color=colour, label=label)
        for level in levels:
            ax.axhline(level, color="grey", lw=0.8, ls="--")
        ax.set_title(task)
        ax.set_xlabel("round")
        ax.set_ylabel("success rate of the round's rollouts")
        ax.set_ylim(-0.02, 1.02)
        ax.legend(fontsize=7, loc="lower right")
    return save_figure(fig, path)


def plot_retrain_rounds(results: dict, path: Path) -> Path:
    """Retrain benchmark: each arm's held-out success per round (round 0 = the starting policy)
    with its 95 % interval as a band, one panel per task: whether the policy's own rollouts lift
    it round after round, and which weighting makes the most of them."""
    tasks = list(results)
    fig, axes = _task_axes(tasks)
    for ax, task in zip(axes, tasks, strict=True):
        for i, (arm, run) in enumerate(results[task].items()):
            rounds = np.arange(len(run["success_by_round"]))
            low, high = np.asarray(run["ci95_by_round"], dtype=float).T
            ax.plot(rounds, run["success_by_round"], "o-", color=f"C{i}", label=arm)
            ax.fill_between(rounds, low, high, color=f"C{i}", alpha=0.15)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_title(task)
        ax.set_xlabel("round (0 = the starting policy)")
        ax.set_ylabel("held-out success rate")
        ax.set_ylim(-0.02, 1.02)
        ax.legend(fontsize=7, loc="lower right")
    return save_figure(fig, path)


def plot_regimes(results: dict, path: Path) -> Path:
    """Regimes benchmark: per regime and task, each arm's success rate with its 95 % interval
    (top) and mean steps to success (bottom), so a faster policy is seen beside a surer one."""
    panels = [(regime, task) for regime, tasks in results.items() for task in tasks]
    fig, axes = plt.subplots(2, len(panels), figsize=(3.6 * len(panels), 6), squeeze=False)
    for col, (regime, task) in enumerate(panels):
        arms = results[regime][task]
        names = list(arms)
        x = np.arange(len(names))
        rates = np.array([arms[a]["success_rate"] for a in names])
        low = rates - np.array([arms[a]["ci95"][0] for a in names])
        high = np.array([arms[a]["ci95"][1] for a in names]) - rates
        top, bottom = axes[0, col], axes[1, col]
        top.bar(x, rates, yerr=[low, high], color=[f"C{i}" for i in x], capsize=3)
        top.set_ylim(0, 1.05)
        top.set_title(f"{regime}: {task}", fontsize=9)
        top.set_ylabel("success rate")
        steps = [arms[a]["mean_steps_to_success"] or 0.0 for a in names]
        bottom.bar(x, steps, color=[f"C{i}" for i in x])
        bottom.set_ylabel("mean steps to success")
        for ax in (top, bottom):
            ax.set_xticks(x, names, rotation=45, ha="right", fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)
