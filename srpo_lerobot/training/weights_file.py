"""The per-frame training weights a weighting gives, without training (srpo-weights): what a user
looks at before spending hours of GPU time on a run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import torch
from lerobot.datasets import LeRobotDatasetMetadata

from srpo_lerobot.datasets.progress_file import dataset_frames
from srpo_lerobot.training.advantage_conditioning import RECAPConfig, make_indicator
from srpo_lerobot.training.weighting import (
    LayoutBalanceConfig,
    WeightingContext,
    effective_sample_size,
    get_weighting,
    layout_balanced,
    success_episodes,
)
from srpo_lerobot.utils.atomic_files import atomic_path

WEIGHT_COLUMNS = ("index", "episode_index", "frame_index", "weight")
# recap's column: the good (+1) / not good (-1) input each frame trains with (before dropout)
INDICATOR_COLUMN = "advantage_indicator"


def frame_weights(
    name: str,
    ctx: WeightingContext,
    recap: RECAPConfig | None = None,
    successes_only: bool = False,
    layout_balance: LayoutBalanceConfig | None = None,
) -> pd.DataFrame:
    """`index, episode_index, frame_index, weight` for every frame of the dataset, as srpo-train
    would weigh them with `--weighting=name` (and `--successes_only`: 0 on failed episodes;
    `layout_balance`: as --layout_balance.*; 0 for
    the frames a weighting leaves out; rabc's
    batch-normalised weights computed over the whole dataset as one batch); for recap also each
    frame's advantage indicator."""
    weighting = get_weighting(name)
    index, episode_index = dataset_frames(ctx.meta)
    starts = dict(
        zip(
            ctx.meta.episodes["episode_index"], ctx.meta.episodes["dataset_from_index"], strict=True
        )
    )
    frame_index = index - np.array([starts[e] for e in episode_index], dtype=np.int64)
    weighter = weighting.make(ctx)
    trains_on_successes = weighting.successes_only or successes_only
    if layout_balance is not None and layout_balance.enable:
        trained = success_episodes(ctx.meta) if trains_on_successes else np.unique(episode_index)
        weighter = layout_balanced(weighter, ctx.meta, list(trained), layout_balance, ctx.device)
    if weighting.fixed_per_frame:
        weights = np.asarray(weighter.weights_of(index), dtype=np.float64)
    else:
        batch_weights, _ = weighter.compute_batch_weights({"index": torch.as_tensor(index)})
        weights = batch_weights.detach().cpu().numpy().astype(np.float64)
    if trains_on_successes:
        weights = np.where(np.isin(episode_index, success_episodes(ctx.meta)), weights, 0.0)
    frames = pd.DataFrame(
        {
            "index": index,
            "episode_index": episode_index,
            "frame_index": frame_index,
            "weight": weights,
        }
    )
    if weighting.conditions_on_advantage:
        indicator = make_indicator(ctx, recap or RECAPConfig(), seed=0)
        frames[INDICATOR_COLUMN] = indicator.table[torch.as_tensor(index)].numpy()
    return frames


def success_pace(frames: pd.DataFrame, success: np.ndarray) -> dict:
    """The mean duration (steps) of the successful episodes, each frame counted by its weight and,
    as filtered BC counts them, by 1: below filtered BC's, the weighting prefers the faster ways
    to succeed (an imperfect operator's pauses and slow passes weigh less). `frames` holds every
    frame of the dataset (frame_weights); `success` per frame."""
    steps = frames.groupby("episode_index")["index"].transform("size").to_numpy()
    duration = steps[success].astype(np.float64)
    weights = frames["weight"].to_numpy()[success]
    if not len(duration) or not weights.sum() > 0:
        return {}
    return {
        "weighted_success_steps": float((weights * duration).sum() / weights.sum()),
        "filtered_bc_success_steps": float(duration.mean()),
    }


def summarise(frames: pd.DataFrame, meta: LeRobotDatasetMetadata) -> dict:
    """Effective sample size, the share of weight on failed episodes and the successes' weighted
    duration (when labelled)."""
    weights = frames["weight"].to_numpy()
    summary = {
        "frames": len(frames),
        "ess_fraction": effective_sample_size(weights) / len(weights),
        "zero_weight_frames": int((weights == 0).sum()),
    }
    if "success" in meta.episodes.column_names:
        ok = dict(zip(meta.episodes["episode_index"], meta.episodes["success"], strict=True))
        failed = ~frames["episode_index"].map(ok).astype(bool).to_numpy()
        summary["weight_share_of_failed_episodes"] = float(weights[failed].sum() / weights.sum())
        summary.update(success_pace(frames, ~failed))
        if INDICATOR_COLUMN in frames:
            good = frames[INDICATOR_COLUMN].to_numpy() > 0
            summary["good_share_of_failed_frames"] = (
                float(good[failed].mean()) if failed.any() else 0.0
            )
            summary["good_share_of_successful_frames"] = (
                float(good[~failed].mean()) if (~failed).any() else 0.0
            )
    return summary


def write_weights(frames: pd.DataFrame, path: Path) -> Path:
    with atomic_path(path) as tmp:
        pq.write_table(
            pa.Table.from_pandas(
                frames[[c for c in (*WEIGHT_COLUMNS, INDICATOR_COLUMN) if c in frames]],
                preserve_index=False,
            ),
            tmp,
        )
    return Path(path)
