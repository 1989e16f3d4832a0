"""srpo-train's checks of what it is about to train on, and the one-line answers to faults
(interruption, full disk, a corrupt checkpoint), each naming the way back."""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pandas as pd
from lerobot.configs.policies import PreTrainedConfig
from lerobot.datasets import LeRobotDatasetMetadata
from lerobot.utils.constants import CHECKPOINTS_DIR, LAST_CHECKPOINT_LINK

from srpo_lerobot.datasets.episodes import read_frame_columns
from srpo_lerobot.training.weighting import AWR_WEIGHTINGS
from srpo_lerobot.utils.safetensors_files import check_safetensors


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C / SIGTERM during training; the message names the resume command."""


class DiskFullError(RuntimeError):
    """ENOSPC while writing a checkpoint; the message names the fix and the resume command."""


def resume_hint(output_dir: Path, what: str) -> str:
    """`what` happened to the run at `output_dir`: how to go on from its last checkpoint."""
    last = Path(output_dir) / CHECKPOINTS_DIR / LAST_CHECKPOINT_LINK
    if last.is_dir():
        return (
            f"{what}; its last checkpoint is {last.resolve().name}: resume with "
            f"`srpo-train --resume=true --output_dir={output_dir}`"
        )
    return (
        f"{what}; no checkpoint was saved yet (see --save_freq), so nothing to resume: delete "
        f"{output_dir} and run the same command again"
    )


def check_checkpoint_files(checkpoint_dir: Path) -> None:
    """Every safetensors file of the checkpoint to resume is complete (e.g. not cut by a full disk)."""
    earlier = sorted(p.name for p in checkpoint_dir.resolve().parent.iterdir() if p.name.isdigit())
    fix = (
        f"resume from an earlier checkpoint (of {earlier}: `ln -sfn STEP "
        f"{checkpoint_dir.parent / LAST_CHECKPOINT_LINK}`), or train into a new --output_dir"
    )
    for path in sorted(checkpoint_dir.rglob("*.safetensors")):
        check_safetensors(path, fix)


def _summary(progress_path: Path) -> dict:
    """srpo-score's summary beside the progress file ({} when there is none, e.g. hand-made)."""
    path = progress_path.with_suffix(".json")
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def warn_on_progress_mismatch(
    weighting: str, progress_path: Path, meta: LeRobotDatasetMetadata, policy: PreTrainedConfig
) -> None:
    """Warn (once per run) where the progress file cannot do what the weighting expects."""
    if weighting not in AWR_WEIGHTINGS:
        return
    summary = _summary(progress_path)
    successes = summary.get("counts", {}).get("successes")
    if successes is None and "success" in meta.episodes.column_names:
        successes = sum(bool(s) for s in meta.episodes["success"])
    if successes == 0:
        logging.warning(
            f"The dataset at {meta.root} has no successful episode: SRPO has no success to refer "
            f"to, so every progress is flat and --weighting={weighting} trains as plain BC. Record "
            "or add successful episodes, or train with --weighting=bc to say so."
        )
    horizon = summary.get("advantage", {}).get("horizon")
    steps = getattr(policy, "n_action_steps", None)
    if horizon is None or steps is None:
        return
    if horizon >= 1 and horizon != steps:
        logging.warning(
            f"{progress_path} was scored with --advantage.horizon={horizon}, but the policy acts "
            f"in chunks of --policy.n_action_steps={steps}: the advantages measure progress over "
            f"another span than a chunk. Rescore with --advantage.horizon={steps}, or set "
            f"--policy.n_action_steps={horizon}."
        )
    elif horizon == 0 and steps > 1:
        logging.info(
            f"{progress_path} holds one-step advantages (--advantage.horizon=0, the paper's); the "
            f"policy acts {steps} steps per chunk: --advantage.horizon={steps} scores whole chunks."
        )


# A dimension whose std exceeds this many times the span most episodes cover (the 10th percentile
# of the episodes' minima to the 90th of their maxima) is set by a few extreme episodes.
OUTLIER_STD_RATIO = 10.0


def outlier_dimensions(values: np.ndarray, episodes: np.ndarray) -> list[dict]:
    """Dimensions of per-frame `values` (N, D) whose standard deviation is set by a few episodes
    far outside what the others cover, with those episodes (`episodes`: (N,) episode indices)."""
    frame = pd.DataFrame(values).assign(episode=episodes).groupby("episode")
    low, high = frame.min(), frame.max()
    found = []
    for d in range(values.shape[1]):
        lo = np.percentile(low[d], 10, method="higher")  # no interpolation towards an outlier
        hi = np.percentile(high[d], 90, method="lower")
        span, std = hi - lo, float(values[:, d].std())
        if span <= 0 or std <= OUTLIER_STD_RATIO * span:
            continue
        outside = (low[d] < lo - OUTLIER_STD_RATIO * span) | (
            high[d] > hi + OUTLIER_STD_RATIO * span
        )
        found.append(
            {"dim": d, "std": std, "span": float(span),
             "episodes": [int(e) for e in low.index[outside.to_numpy()]]}
        )  # fmt: skip
    return found


def warn_on_outlier_frames(
    meta: LeRobotDatasetMetadata, wanted: Iterable[str], rename_map: dict[str, str]
) -> None:
    """Warn where a few episodes set the normalisation (LeRobot's mean/std over the whole dataset)
    of a feature the policy reads (`wanted`, policy-side names): every other frame is then
    squeezed to a near-constant in that dimension."""
    root, wanted = meta.root, set(wanted)
    features = [
        k
        for k, spec in meta.features.items()
        if rename_map.get(k, k) in wanted and spec.get("dtype") in ("float32", "float64")
    ]
    if not features:
        return
    frames = read_frame_columns(root, ["episode_index", *features])
    lines, bad = [], set()
    for key in features:
        values = np.stack(frames[key].to_numpy()).astype(np.float64).reshape(len(frames), -1)
        for hit in outlier_dimensions(values, frames["episode_index"].to_numpy()):
            bad.update(hit["episodes"])
            lines.append(
                f"{key}[{hit['dim']}] (std {hit['std']:.3g} against {hit['span']:.3g} across most "
                f"episodes; far outside in episodes {hit['episodes'][:8]})"
            )
    if lines:
        logging.warning(
            f"The normalisation statistics of {root} are set by a few extreme episodes in "
            f"{len(lines)} dimension(s): {'; '.join(lines[:5])}. Such frames (an object that left "
            "the workspace, a sensor glitch) flatten every other frame's normalised value there. "
            f"Leave episodes {sorted(bad)[:20]} out (--dataset.episodes) or fix the recording."
        )
