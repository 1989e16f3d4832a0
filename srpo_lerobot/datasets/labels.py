"""Success labels kept beside a dataset (`<root>/srpo_labels.json`), never inside its own files.

Real-robot datasets rarely record whether an episode succeeded, and SRPO needs that to pick its
success references. `srpo-label` writes the labels file; srpo-score, srpo-viz and srpo-train read
it by default (it takes precedence over a `success` column). Schema (format "srpo-labels/1"):

    {"format": "srpo-labels/1", "dataset": {"root": ..., "total_episodes": N},
     "episodes": {"<episode_index>": {"success": true, "length": T, "source": "list"}, ...}}

`length` ties each label to its episode: a file whose lengths disagree with the dataset was
written for other data and is refused.
"""

from __future__ import annotations

import csv
import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from srpo_lerobot.utils.atomic_files import write_json_atomically

if TYPE_CHECKING:
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

logger = logging.getLogger(__name__)

LABELS_FILENAME = "srpo_labels.json"
LABELS_FORMAT = "srpo-labels/1"
TRUE_WORDS = {"1", "true", "yes", "y", "success", "t"}
FALSE_WORDS = {"0", "false", "no", "n", "failure", "f"}


class LabelsError(ValueError):
    """A labels file or label source that cannot be used; the message names the fix."""


def labels_path(root: Path, override: Path | None = None) -> Path:
    return Path(override) if override is not None else Path(root) / LABELS_FILENAME


def episode_lengths(meta: LeRobotDatasetMetadata) -> dict[int, int]:
    return {
        int(i): int(n)
        for i, n in zip(meta.episodes["episode_index"], meta.episodes["length"], strict=True)
    }


def read_labels(path: Path, meta: LeRobotDatasetMetadata) -> dict[int, dict]:
    """The labels file's entries by episode index, checked against the dataset."""
    try:
        record = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise LabelsError(
            f"Cannot read the labels file {path} ({err}); rewrite it with srpo-label."
        ) from None
    if record.get("format") != LABELS_FORMAT:
        raise LabelsError(f"{path} is not an srpo-label file (format {LABELS_FORMAT!r}).")
    lengths = episode_lengths(meta)
    entries = {int(k): v for k, v in record.get("episodes", {}).items()}
    unknown = sorted(set(entries) - set(lengths))
    if unknown:
        raise LabelsError(
            f"{path} labels episodes {unknown[:10]} that {meta.root} does not have: it was written "
            "for another dataset; pass --dataset.labels=PATH or relabel with srpo-label."
        )
    wrong = [ep for ep, entry in entries.items() if entry.get("length") != lengths[ep]]
    if wrong:
        raise LabelsError(
            f"{path} gives episodes {wrong[:10]} other lengths than {meta.root} has: it was "
            "written for another dataset; relabel with srpo-label."
        )
    return entries


def write_labels(path: Path, meta: LeRobotDatasetMetadata, entries: dict[int, dict]) -> Path:
    """Write the labels file atomically (a crash leaves the previous file intact)."""
    record = {
        "format": LABELS_FORMAT,
        "dataset": {"root": str(meta.root), "total_episodes": int(meta.total_episodes)},
        "episodes": {str(ep): entries[ep] for ep in sorted(entries)},
    }
    write_json_atomically(Path(path), record)
    return Path(path)


@dataclass
class EpisodeLabels:
    """Per-episode success (bool array over all episodes) and which episodes carry a label."""

    path: Path
    success: np.ndarray
    labelled: np.ndarray
    unlabelled: str  # "exclude" or "failure"

    def keep(self, indices: list[int]) -> list[int]:
        """`indices` less the unlabelled episodes when they are excluded (reported once)."""
        if self.unlabelled == "failure":
            return indices
        kept = [i for i in indices if self.labelled[i]]
        if len(kept) < len(indices) and not getattr(self, "_reported", False):
            left_out = sorted(set(indices) - set(kept))
            logger.warning(
                "%d episodes have no label in %s and are left out (%s); label them with "
                "srpo-label or pass --dataset.unlabelled=failure to score them as failures.",
                len(left_out),
                self.path,
                _short(left_out),
            )
            self._reported = True
        return kept

    def summary(self) -> dict:
        return {
            "labels_file": str(self.path),
            "labelled": int(self.labelled.sum()),
            "unlabelled": int((~self.labelled).sum()),
            "unlabelled_policy": self.unlabelled,
        }


def _short(indices: list[int]) -> str:
    return str(indices) if len(indices) <= 10 else f"{indices[:10]} ... ({len(indices)} in all)"


def resolve_labels(meta: LeRobotDatasetMetadata, cfg) -> EpisodeLabels | None:
    """The labels file of `cfg` (`--dataset.labels`, else `<root>/srpo_labels.json`), or None."""
    path = labels_path(meta.root, cfg.labels)
    if not path.is_file():
        if cfg.labels is not None:
            raise LabelsError(
                f"--dataset.labels={cfg.labels} does not exist; write it with srpo-label."
            )
        return None
    entries = read_labels(path, meta)
    success = np.zeros(meta.total_episodes, dtype=bool)
    labelled = np.zeros(meta.total_episodes, dtype=bool)
    for ep, entry in entries.items():
        success[ep], labelled[ep] = bool(entry["success"]), True
    logger.info("Success labels from %s (%d of %d episodes)", path, labelled.sum(), len(labelled))
    return EpisodeLabels(path, success, labelled, cfg.unlabelled)


def parse_bool(text: str, where: str) -> bool:
    word = str(text).strip().lower()
    if word in TRUE_WORDS:
        return True
    if word in FALSE_WORDS:
        return False
    raise LabelsError(f"{where}: {text!r} is not a success value (use 1/0, true/false, yes/no).")


def labels_from_lists(success: list[int] | None, failure: list[int] | None) -> dict[int, bool]:
    both = sorted(set(success or []) & set(failure or []))
    if both:
        raise LabelsError(f"Episodes {both} are in both --success and --failure; pick one.")
    return {**{int(e): True for e in success or []}, **{int(e): False for e in failure or []}}


def labels_from_csv(path: Path) -> dict[int, bool]:
    """A CSV with a header `episode_index,success`, one row per episode."""
    if not Path(path).is_file():
        raise LabelsError(f"--csv={path} does not exist.")
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    if not rows or not {"episode_index", "success"} <= set(rows[0]):
        raise LabelsError(f"{path} needs a header `episode_index,success` and one row per episode.")
    labels = {}
    for n, row in enumerate(rows, start=2):
        try:
            ep = int(row["episode_index"])
        except ValueError:
            raise LabelsError(
                f"{path} line {n}: episode_index {row['episode_index']!r} is not an integer."
            ) from None
        labels[ep] = parse_bool(row["success"], f"{path} line {n}")
    return labels


def labels_from_feature(meta: LeRobotDatasetMetadata, key: str) -> dict[int, bool]:
    """Success = the episode's last frame has `key` > 0 (e.g. next.reward) or true (next.success)."""
    from srpo_lerobot.datasets.episodes import read_frame_columns

    if key not in meta.features:
        numeric = [
            k
            for k, f in meta.features.items()
            if f["dtype"] in ("float32", "float64", "bool", "int64")
        ]
        raise LabelsError(
            f"--from_feature={key!r} is not a feature of {meta.root}; it has {numeric}."
        )
    table = read_frame_columns(Path(meta.root), ["episode_index", "frame_index", key])
    last = table.sort_values(["episode_index", "frame_index"]).groupby("episode_index").tail(1)
    values = np.stack(last[key].to_numpy()).reshape(len(last), -1)[:, 0].astype(np.float64)
    return {int(ep): bool(v > 0) for ep, v in zip(last["episode_index"], values, strict=True)}


def merge_labels(
    meta: LeRobotDatasetMetadata, entries: dict[int, dict], new: dict[int, bool], source: str
) -> tuple[dict[int, dict], int]:
    """`entries` with `new` labels added (later sources win); returns them and how many changed."""
    lengths = episode_lengths(meta)
    unknown = sorted(set(new) - set(lengths))
    if unknown:
        raise LabelsError(
            f"Episodes {_short(unknown)} are not in {meta.root} (it has {len(lengths)} episodes)."
        )
    changed = 0
    merged = dict(entries)
    for ep, ok in new.items():
        if ep in merged and merged[ep]["success"] != ok:
            changed += 1
        merged[ep] = {"success": bool(ok), "length": lengths[ep], "source": source}
    return merged, changed
