"""srpo-label: success labels for a dataset that has none, in a file beside it.

    srpo-label --dataset.root=DIR --success='[0,2,5]' --failure='[1,3]'
    srpo-label --dataset.root=DIR --csv=labels.csv              # header: episode_index,success
    srpo-label --dataset.root=DIR --from_feature=next.reward    # last frame > 0 (or true)
    srpo-label --dataset.root=DIR --review=true                 # y/n/skip per episode, resumable

Writes DIR/srpo_labels.json (or --dataset.labels=PATH), merging with labels already there
(a later source wins); the dataset's own files are never modified. srpo-score, srpo-viz and
srpo-train read that file by default.
"""

import sys
from dataclasses import dataclass, field
from pathlib import Path

import draccus

from srpo_lerobot.datasets.episodes import DatasetConfig, DatasetError, EpisodeReader
from srpo_lerobot.datasets.label_review import review
from srpo_lerobot.datasets.labels import (
    labels_from_csv,
    labels_from_feature,
    labels_from_lists,
    labels_path,
    merge_labels,
    read_labels,
    write_labels,
)
from srpo_lerobot.utils.cli import configure_logging


@dataclass
class LabelConfig:
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    # Episode indices that succeeded / failed.
    success: list[int] | None = None
    failure: list[int] | None = None
    # CSV with a header `episode_index,success` (1/0, true/false, yes/no).
    csv: Path | None = None
    # A frame feature whose last-frame value > 0 (or true) means success, e.g. next.reward.
    from_feature: str | None = None
    # Ask about every unlabelled episode in the terminal (its first/last frames saved as PNGs).
    review: bool = False
    # Where the review PNGs go (default: outputs/label_review/<dataset folder name>).
    review_dir: Path | None = None
    # Unused (labelling draws nothing at random); accepted like every srpo-* command's --seed.
    seed: int = 0


def run(cfg: LabelConfig) -> dict:
    reader = EpisodeReader(cfg.dataset, require_labels=False)
    meta = reader.meta
    path = labels_path(reader.root, cfg.dataset.labels)
    entries = read_labels(path, meta) if path.is_file() else {}
    sources = []
    if cfg.success is not None or cfg.failure is not None:
        sources.append(("list", labels_from_lists(cfg.success, cfg.failure)))
    if cfg.csv is not None:
        sources.append((f"csv:{cfg.csv}", labels_from_csv(cfg.csv)))
    if cfg.from_feature is not None:
        sources.append((f"feature:{cfg.from_feature}", labels_from_feature(meta, cfg.from_feature)))
    if not sources and not cfg.review:
        raise DatasetError(
            "Nothing to label with: pass --success=[...] / --failure=[...], --csv=FILE, "
            "--from_feature=KEY or --review=true."
        )
    changed = 0
    for source, new in sources:
        entries, n = merge_labels(meta, entries, new, source)
        changed += n
    if sources:
        write_labels(path, meta, entries)
    if cfg.review:
        out = cfg.review_dir or Path("outputs/label_review") / reader.root.name
        entries = review(reader, path, entries, out)
    total = int(meta.total_episodes)
    successes = sum(e["success"] for e in entries.values())
    return {
        "path": path,
        "labelled": len(entries),
        "successes": successes,
        "failures": len(entries) - successes,
        "unlabelled": sorted(set(range(total)) - set(entries)),
        "changed": changed,
        "total": total,
    }


def main() -> None:
    configure_logging("%(message)s")
    cfg = draccus.parse(LabelConfig)
    try:
        result = run(cfg)
    except (DatasetError, ValueError) as err:
        print(f"srpo-label: error: {err}", file=sys.stderr)
        sys.exit(2)
    unlabelled = result["unlabelled"]
    print(
        f"{result['path']}: {result['labelled']} of {result['total']} episodes labelled "
        f"({result['successes']} successes, {result['failures']} failures"
        + (f", {result['changed']} changed" if result["changed"] else "")
        + ")"
    )
    if unlabelled:
        shown = unlabelled if len(unlabelled) <= 20 else [*unlabelled[:20], "..."]
        print(
            f"unlabelled: {shown}; srpo-score leaves them out unless --dataset.unlabelled=failure"
        )


if __name__ == "__main__":
    main()
