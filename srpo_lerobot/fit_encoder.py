"""srpo-fit-encoder: fit the embedded world model on a dataset's own frames (no labels used).

    python -m srpo_lerobot.fit_encoder --dataset.root=DIR [--output_dir=DIR/srpo_world_model] --seed=0

Saves model.safetensors + config.json (with the dataset fingerprint); an interrupted fit resumes
from its last training_state.pt in the same folder.
"""

import sys
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs import parser

from srpo_lerobot.cli import configure_logging, stop_on_sigterm
from srpo_lerobot.encoders.world_model import WorldModelConfig, fit_world_model
from srpo_lerobot.episodes import DatasetConfig, DatasetError, EpisodeReader


@dataclass
class FitEncoderConfig:
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    world_model: WorldModelConfig = field(default_factory=WorldModelConfig)
    # Checkpoint folder (default: <dataset.root>/srpo_world_model).
    output_dir: Path | None = None
    seed: int = 0


@parser.wrap()
def main(cfg: FitEncoderConfig) -> None:
    configure_logging()
    stop_on_sigterm()
    try:
        reader = EpisodeReader(cfg.dataset, require_labels=False)
    except DatasetError as err:
        print(f"srpo-fit-encoder: error: {err}", file=sys.stderr)
        sys.exit(2)
    out = cfg.output_dir or Path(reader.root) / "srpo_world_model"
    path = fit_world_model(cfg.world_model, reader, out, seed=cfg.seed)
    print(
        f"world model saved to {path}; score with --encoder.type=world_model --encoder.path={path}"
    )


if __name__ == "__main__":
    main()
