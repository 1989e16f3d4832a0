"""The Progress Reward Benchmark's report: its markdown table, the goals each construction meets,
and the curves figure (successes and failures on one axis, the sim's ground truth dashed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from srpo_lerobot.viz.plots import save_figure

METRIC_NAMES = (
    "SC",
    "Mono",
    "MMD",
    "JSD",
    "SMD",
    "start_gap",
    "GT_spearman_success",
    "GT_spearman_failure",
    "GT_mae_failure",
)

# Cumulative-context aggregations the perfect features are scored with (`last` is not cumulative).
PERFECT_FEATURE_AGGREGATIONS = ("mean", "extremes", "mean_extremes")


def plot_curves(
    results: dict, truths: dict, path: Path, methods: list[str], per_kind: int = 4
) -> None:
    """Sample progress curves, one row per encoder and one column per progress construction:
    successes (blue) and failures (red) on one axis, each with its sim ground truth dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # one row per encoder entry (its name without the construction), also when `paper` is not run
    names = dict.fromkeys(n.partition("@")[0] for n in results)
    base = [n for n in names if all(entry_name(n, m) in results for m in methods)]
    fig, axes = plt.subplots(
        len(base), len(methods), figsize=(5.5 * len(methods), 3.0 * len(base)), squeeze=False
    )
    shades = {True: plt.cm.Blues(np.linspace(0.5, 0.95, per_kind)),
              False: plt.cm.Reds(np.linspace(0.5, 0.95, per_kind))}  # fmt: skip
    for row, name in enumerate(base):
        for col, method in enumerate(methods):
            ax, result = axes[row, col], results[entry_name(name, method)]
            for success in (True, False):
                sample = [e for e in result.episodes if e["success"] == success][:per_kind]
                for k, e in enumerate(sample):
                    colour = shades[success][k]
                    kind = "success" if success else "failure"
                    ax.plot(
                        result.table["progress"][slice(*e["rows"])],
                        color=colour,
                        label=f"{kind} ep {e['episode_index']}",
                    )
                    if truths[e["episode_index"]] is not None:
                        ax.plot(truths[e["episode_index"]], color=colour, ls="--", lw=0.8)
            ax.set_title(f"{name}, {method} progress (dashed: sim ground truth)", fontsize=9)
            ax.set_ylim(-0.05, 1.05)
            ax.set_xlabel("frame")
            ax.legend(fontsize=5, ncol=2)
    fig.tight_layout()
    save_figure(fig, path, dpi=90)


def entry_name(encoder: str, method: str) -> str:
    """Report key of an encoder entry scored with a progress method (paper: the bare name)."""
    return encoder if method == "paper" else f"{encoder}@{method}"


def markdown_table(report: dict) -> str:
    def row(label: str, average: dict, frames_per_s: str) -> str:
        cells = [f"{average.get(m, float('nan')):.3f}" for m in METRIC_NAMES]
        return f"| {label} | " + " | ".join(cells) + f" | {frames_per_s} |"

    lines = [
        "| encoder | " + " | ".join(METRIC_NAMES) + " | frames/s |",
        "|---" * (len(METRIC_NAMES) + 2) + "|",
    ]
    for name, entry in report["encoders"].items():
        lines.append(row(name, entry["metrics"]["average"], f"{entry['frames_per_s']:.0f}"))
    for features, reference in report.get("perfect_features", {}).items():
        for aggregation in PERFECT_FEATURE_AGGREGATIONS:
            label = f"perfect features: {features}:{aggregation}"
            lines.append(row(label, reference[aggregation], "-"))
        for method in report.get("methods", []):
            if method in reference:
                lines.append(row(f"perfect features: {features}@{method}", reference[method], "-"))
    retrieval = {
        **report.get("stage_retrieval", {}),
        **{
            f"perfect features: {features}": reference["stage_retrieval"]
            for features, reference in report.get("perfect_features", {}).items()
            if "stage_retrieval" in reference
        },
    }
    if retrieval:
        lines += [
            "",
            "Stage retrieval: Spearman of the ground truth against the normalised time of each "
            "frame's nearest frame among the task's other successes (what the features alone "
            "tell of where a frame is).",
            "",
            "| features | successes | failures |",
            "|---|---|---|",
            *(f"| {n} | {v['success']:.3f} | {v['failure']:.3f} |" for n, v in retrieval.items()),
        ]
    return "\n".join(lines) + "\n"


def goals(report: dict, method: str) -> dict[str, bool]:
    """The progress issue's goals for the world model scored with `method` (the ground truth as
    the feature with the same construction: the construction itself does not limit failures)."""
    wm = report["encoders"][entry_name("world_model", method)]
    avg = wm["metrics"]["average"]
    nan = float("nan")
    out = {
        "start_gap<=0.05": avg.get("start_gap", nan) <= 0.05,
        "GT_spearman_failure>=0.8": avg.get("GT_spearman_failure", nan) >= 0.8,
        "SC>=0.99": avg["SC"] >= 0.99,
        "Mono>=0.95": avg["Mono"] >= 0.95,
        "frames_per_s>=1000": wm["frames_per_s"] >= 1000,
    }
    truth = report.get("perfect_features", {}).get("ground_truth", {})
    truth = truth.get("mean" if method == "paper" else method)
    if truth is not None:
        out["ground_truth_feature_GT_spearman_failure>=0.95"] = (
            truth.get("GT_spearman_failure", nan) >= 0.95
        )
    if "memory" in wm:
        out["memory_flat"] = (
            wm["memory"]["all"]["peak_rss_mb"] <= 1.1 * wm["memory"]["half"]["peak_rss_mb"]
        )
    return out
