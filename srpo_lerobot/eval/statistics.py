"""srpo-eval's statistics: the success rate with a Wilson interval, and eval_info.json's aggregates
in both layouts, the project's (`aggregated`) and lerobot-eval's (`overall`, `per_task`,
`per_group`), so one reader serves files from either tool."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.stats import binomtest


def wilson_interval(successes: int, trials: int) -> tuple[float, float]:
    """95 percent Wilson score interval of a success rate (sound at 0 and 100 percent, unlike
    Wald)."""
    interval = binomtest(successes, trials).proportion_ci(confidence_level=0.95, method="wilson")
    return float(interval.low), float(interval.high)


def aggregate(episodes: list[Any]) -> dict[str, Any]:
    """The project's `aggregated` block over EpisodeResult rows."""
    successes = sum(e.success for e in episodes)
    return {
        "num_episodes": len(episodes),
        "successes": successes,
        "success_rate": successes / len(episodes),
        "success_rate_ci95": wilson_interval(successes, len(episodes)),
        "mean_final_progress": float(np.mean([e.final_progress for e in episodes])),
        "mean_max_progress": float(np.mean([e.max_progress for e in episodes])),
        "mean_length": float(np.mean([e.length for e in episodes])),
    }


def lerobot_aggregates(
    task: str, episodes: list[Any], video_paths: list[str], eval_s: float
) -> dict[str, Any]:
    """lerobot-eval's `per_task`, `per_group` and `overall` blocks (its eval_policy_all layout),
    for one task evaluated as task group `task`, task id 0."""
    sum_rewards = [e.sum_reward for e in episodes]
    max_rewards = [e.max_reward for e in episodes]
    successes = [e.success for e in episodes]
    summary = {
        "avg_sum_reward": float(np.nanmean(sum_rewards)),
        "avg_max_reward": float(np.nanmean(max_rewards)),
        "pc_success": float(np.nanmean(successes) * 100),
        "n_episodes": len(episodes),
    }
    metrics = {
        "sum_rewards": sum_rewards,
        "max_rewards": max_rewards,
        "successes": successes,
        "video_paths": video_paths,
        "predicted_video_paths": [],
    }
    paths = {"video_paths": list(video_paths), "predicted_video_paths": []}
    return {
        "per_task": [{"task_group": task, "task_id": 0, "metrics": metrics}],
        "per_group": {task: {**summary, **paths}},
        "overall": {
            **summary,
            "eval_s": eval_s,
            "eval_ep_s": eval_s / max(1, len(episodes)),
            **paths,
        },
    }
