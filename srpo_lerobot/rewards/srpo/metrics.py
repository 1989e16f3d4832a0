"""Progress Reward Benchmark metrics (SRPO paper, appendix A), per task and averaged over tasks.

Choices the paper leaves open, fixed here:
- SC: Spearman(frame index, progress) per success episode, averaged over the task's successes.
- Mono: share of steps t with progress[t+1] > progress[t], per success episode, averaged.
- MMD: biased squared MMD between the final progress of successes and of failures, RBF kernel
  k(x, y) = exp(-(x - y)^2 / (2 h^2)) with the median heuristic h = median |x_i - x_j| over the
  pooled finals (h = 1 when that median is 0).
- JSD: Jensen-Shannon divergence (natural log, max ln 2) between histograms of all per-step
  progress values of successes and of failures, `JSD_BINS` equal bins on [0, 1].
- SMD: (mean_s - mean_f) / pooled std of final progress (pooled std floored at `SMD_STD_FLOOR`,
  since successes all end at exactly 1). NaN unless each side has two episodes: successes have no
  spread by construction, so one failure leaves the pooled std unestimated (it read as 0 and gave
  SMD ~1e6, which swamped the average over tasks).
- start gap: |mean R_0 of failures - mean R_0 of successes| (first-step progress): on alike start
  scenes both kinds should start alike when successes and failures share one scale.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from scipy.stats import spearmanr

from srpo_lerobot.rewards.srpo.alignment import squared_distances

JSD_BINS = 20
SMD_STD_FLOOR = 1e-6


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's rank correlation; NaN when either side is constant or has < 2 points."""
    if len(x) < 2 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return float("nan")
    return float(spearmanr(x, y).statistic)


def temporal_correlation(curves: Sequence[np.ndarray]) -> float:
    """SC: mean Spearman correlation between frame index and progress (constant curves -> 0)."""
    values = [spearman(np.arange(len(c)), np.asarray(c)) for c in curves if len(c) > 1]
    return float(np.mean([0.0 if np.isnan(v) else v for v in values])) if values else float("nan")


def monotonicity(curves: Sequence[np.ndarray]) -> float:
    """Mono: mean share of steps where progress strictly increases."""
    values = [float(np.mean(np.diff(c) > 0)) for c in curves if len(c) > 1]
    return float(np.mean(values)) if values else float("nan")


def rbf_mmd2(x: np.ndarray, y: np.ndarray) -> float:
    """Biased squared MMD with an RBF kernel, bandwidth by the median heuristic."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if len(x) == 0 or len(y) == 0:
        return float("nan")
    pooled = np.concatenate([x, y])
    gaps = np.abs(pooled[:, None] - pooled[None, :])
    h = float(np.median(gaps[np.triu_indices(len(pooled), k=1)])) if len(pooled) > 1 else 0.0
    h = h if h > 0 else 1.0

    def k(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.exp(-((a[:, None] - b[None, :]) ** 2) / (2 * h * h)).mean())

    return k(x, x) + k(y, y) - 2 * k(x, y)


def jensen_shannon(x: np.ndarray, y: np.ndarray, bins: int = JSD_BINS) -> float:
    """JSD (nats) between histograms of two samples of progress values on [0, 1]."""
    if len(x) == 0 or len(y) == 0:
        return float("nan")
    edges = np.linspace(0.0, 1.0, bins + 1)
    p = np.histogram(np.clip(x, 0, 1), edges)[0].astype(np.float64)
    q = np.histogram(np.clip(y, 0, 1), edges)[0].astype(np.float64)
    p, q = p / p.sum(), q / q.sum()
    m = 0.5 * (p + q)

    def kl(a: np.ndarray) -> float:
        nz = a > 0
        return float((a[nz] * np.log(a[nz] / m[nz])).sum())

    return 0.5 * kl(p) + 0.5 * kl(q)


def standardised_mean_difference(x: np.ndarray, y: np.ndarray) -> float:
    """SMD: (mean_x - mean_y) / pooled std (ddof 1 per group); NaN with fewer than 2 per group."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    n, m = len(x), len(y)
    if n < 2 or m < 2:
        return float("nan")
    var_x, var_y = x.var(ddof=1), y.var(ddof=1)
    pooled = np.sqrt(((n - 1) * var_x + (m - 1) * var_y) / (n + m - 2))
    return float((x.mean() - y.mean()) / max(pooled, SMD_STD_FLOOR))


def start_gap(success_curves: Sequence[np.ndarray], failure_curves: Sequence[np.ndarray]) -> float:
    """|mean first-step progress of failures - that of successes|; NaN when a side is empty."""
    if not success_curves or not failure_curves:
        return float("nan")
    first_s = np.mean([c[0] for c in success_curves])
    first_f = np.mean([c[0] for c in failure_curves])
    return float(abs(first_f - first_s))


def ground_truth_spearman(curves: Sequence[np.ndarray], truths: Sequence[np.ndarray]) -> float:
    """Mean per-episode Spearman between predicted and ground-truth progress (flat truths skipped)."""
    values = [spearman(np.asarray(t), np.asarray(c)) for c, t in zip(curves, truths, strict=True)]
    values = [v for v in values if not np.isnan(v)]
    return float(np.mean(values)) if values else float("nan")


def ground_truth_mae(curves: Sequence[np.ndarray], truths: Sequence[np.ndarray]) -> float:
    """Mean per-episode mean |predicted - ground-truth progress|: how far a curve sits from the
    truth on the truth's own [0, 1] scale. Unlike the Spearman it scores flat stretches too (a
    stall's truth wobbles by ~0.001, and its ranks are noise)."""
    values = [
        np.mean(np.abs(np.asarray(c) - np.asarray(t))) for c, t in zip(curves, truths, strict=True)
    ]
    return float(np.mean(values)) if values else float("nan")


def task_metrics(
    success_curves: Sequence[np.ndarray],
    failure_curves: Sequence[np.ndarray],
    success_truths: Sequence[np.ndarray] | None = None,
    failure_truths: Sequence[np.ndarray] | None = None,
) -> dict[str, float]:
    """All benchmark metrics for one task's episodes."""
    finals_s = np.array([c[-1] for c in success_curves])
    finals_f = np.array([c[-1] for c in failure_curves])
    steps_s = np.concatenate(success_curves) if success_curves else np.zeros(0)
    steps_f = np.concatenate(failure_curves) if failure_curves else np.zeros(0)
    out = {
        "SC": temporal_correlation(success_curves),
        "Mono": monotonicity(success_curves),
        "MMD": rbf_mmd2(finals_s, finals_f),
        "JSD": jensen_shannon(steps_s, steps_f),
        "SMD": standardised_mean_difference(finals_s, finals_f),
        "start_gap": start_gap(success_curves, failure_curves),
        "n_success": len(success_curves),
        "n_failure": len(failure_curves),
    }
    if success_truths is not None:
        out["GT_spearman_success"] = ground_truth_spearman(success_curves, success_truths)
        out["GT_mae_success"] = ground_truth_mae(success_curves, success_truths)
    if failure_truths is not None:
        out["GT_spearman_failure"] = ground_truth_spearman(failure_curves, failure_truths)
        out["GT_mae_failure"] = ground_truth_mae(failure_curves, failure_truths)
    return out


def average_metrics(per_task: dict[str, dict[str, float]]) -> dict[str, float]:
    """Mean over tasks of every metric (NaN tasks ignored)."""
    keys = sorted({k for m in per_task.values() for k in m})
    out = {}
    for key in keys:
        values = [m[key] for m in per_task.values() if key in m and not np.isnan(m[key])]
        out[key] = float(np.mean(values)) if values else float("nan")
    return out


def metrics_by_task(
    episodes: Iterable[tuple[str, bool, np.ndarray, np.ndarray | None]],
) -> dict[str, dict]:
    """Benchmark metrics of (task, success, progress curve, ground truth or None) episodes, per
    task and averaged; ground-truth Spearman only for tasks where every episode has a truth."""
    by_task: dict[str, list[tuple[bool, np.ndarray, np.ndarray | None]]] = {}
    for task, success, curve, truth in episodes:
        by_task.setdefault(task, []).append((success, np.asarray(curve, dtype=np.float64), truth))
    per_task = {}
    for task, eps in sorted(by_task.items()):
        has_truth = all(truth is not None for _, _, truth in eps)

        def pick(success: bool, field: int, eps=eps) -> list:
            return [ep[field] for ep in eps if ep[0] == success]

        per_task[task] = task_metrics(
            pick(True, 1),
            pick(False, 1),
            pick(True, 2) if has_truth else None,
            pick(False, 2) if has_truth else None,
        )
    return {"per_task": per_task, "average": average_metrics(per_task)}


def stage_retrieval_spearman(
    episodes: Iterable[tuple[str, bool, np.ndarray, np.ndarray]],
) -> dict[str, float]:
    """How well per-frame features alone tell where along its task a frame is, whatever the
    construction: for (task, success, features (T, D), ground truth (T,)) episodes, each frame's
    nearest frame (L2) among the task's *other* successes gives a normalised time; the mean
    per-episode Spearman of those times against the ground truth, for successes and failures.
    A construction that reads only these features can hardly follow failures better."""
    by_task: dict[str, list[tuple[int, bool, np.ndarray, np.ndarray]]] = {}
    for i, (task, success, features, truth) in enumerate(episodes):
        by_task.setdefault(task, []).append(
            (i, success, np.asarray(features, np.float64), np.asarray(truth))
        )
    values: dict[bool, list[float]] = {True: [], False: []}
    for eps in by_task.values():
        refs = [(i, f) for i, success, f, _ in eps if success]
        if len(refs) < 2:
            continue
        frames = np.concatenate([f for _, f in refs])
        owner = np.concatenate([np.full(len(f), i) for i, f in refs])
        tau = np.concatenate([np.linspace(0.0, 1.0, len(f)) for _, f in refs])
        for i, success, features, truth in eps:
            d2 = squared_distances(features, frames)
            d2[:, owner == i] = np.inf  # a success is never its own reference
            value = spearman(np.asarray(truth, np.float64), tau[d2.argmin(axis=1)])
            if not np.isnan(value):
                values[success].append(value)
    return {
        "success": float(np.mean(values[True])) if values[True] else float("nan"),
        "failure": float(np.mean(values[False])) if values[False] else float("nan"),
    }
