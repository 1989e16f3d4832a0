"""srpo-weights: write the per-frame training weights of a weighting without training.

    srpo-weights --dataset.root=DIR --weighting=awr_state --output=weights.parquet
    srpo-weights --dataset.root=DIR --weighting=rabc --chunk_size=10 --output=rabc.parquet

The file holds `index, episode_index, frame_index, weight` (the weights srpo-train would use with
the same --weighting, --awr.*, --rabc.*, --recap.* and --layout_balance.* flags; 0 where a
weighting leaves a frame out); for --weighting=recap also `advantage_indicator`, the +1 / -1
input each frame trains with.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

import draccus
import torch
from lerobot.datasets import LeRobotDatasetMetadata

from srpo_lerobot.datasets.progress_file import PROGRESS_FILENAME, ProgressFileError
from srpo_lerobot.training.advantage_conditioning import RECAPConfig
from srpo_lerobot.training.weighting import (
    DEFAULT_WEIGHTING,
    AWRConfig,
    LayoutBalanceConfig,
    RABCConfig,
    WeightingContext,
)
from srpo_lerobot.training.weights_file import frame_weights, summarise, write_weights
from srpo_lerobot.utils.cli import configure_logging


@dataclass
class WeightsDatasetConfig:
    # Local dataset root (the folder holding meta/, data/, videos/).
    root: Path | None = None


@dataclass
class WeightsConfig:
    dataset: WeightsDatasetConfig = field(default_factory=WeightsDatasetConfig)
    # A registered weighting (srpo-train --weighting): awr, awr_state, awr_prefix, bc, ...
    weighting: str = DEFAULT_WEIGHTING
    # As srpo-train --successes_only: the weighting's weights on successful episodes only.
    successes_only: bool = False
    awr: AWRConfig = field(default_factory=AWRConfig)
    rabc: RABCConfig = field(default_factory=RABCConfig)
    recap: RECAPConfig = field(default_factory=RECAPConfig)
    # As srpo-train --layout_balance.*: repeated tries from one start scene count as one episode.
    layout_balance: LayoutBalanceConfig = field(default_factory=LayoutBalanceConfig)
    # The policy's action chunk (rabc compares progress this many frames ahead).
    chunk_size: int = 10
    # The progress file (default: DIR/srpo_progress.parquet, as srpo-score writes it).
    progress_path: Path | None = None
    # Where the weights go (a parquet file); never inside the dataset's own files.
    output: Path = Path("weights.parquet")
    # Accepted like every command's; the weights themselves are deterministic.
    seed: int = 0


def main() -> None:
    configure_logging()
    cfg = draccus.parse(WeightsConfig, args=sys.argv[1:])
    if cfg.dataset.root is None:
        sys.exit("srpo-weights: error: --dataset.root=DIR is required (a LeRobotDataset folder)")
    root = Path(cfg.dataset.root)
    try:
        meta = LeRobotDatasetMetadata(f"local/{root.name}", root=root)
        ctx = WeightingContext(
            meta=meta,
            progress_path=Path(cfg.progress_path or root / PROGRESS_FILENAME),
            chunk_size=cfg.chunk_size,
            device=torch.device("cpu"),
            awr=cfg.awr,
            rabc=cfg.rabc,
        )
        frames = frame_weights(
            cfg.weighting, ctx, cfg.recap, cfg.successes_only, cfg.layout_balance
        )
    except (ProgressFileError, ValueError, FileNotFoundError) as error:
        sys.exit(f"srpo-weights: error: {error}")
    path = write_weights(frames, cfg.output)
    stats = ", ".join(
        f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}"
        for k, v in summarise(frames, meta).items()
    )
    print(f"{cfg.weighting}: {stats} -> {path}")


if __name__ == "__main__":
    main()
