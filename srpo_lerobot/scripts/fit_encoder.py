"""srpo-fit-encoder: fit the embedded world model on a dataset's own frames (no labels used).

    python -m srpo_lerobot.scripts.fit_encoder --dataset.root=DIR [--output_dir=DIR/srpo_world_model] --seed=0

--world_model.save_to (srpo-score's flag for the same folder) is taken as --output_dir.

Saves model.safetensors + config.json (with the dataset fingerprint); an interrupted fit resumes
from its last training_state.pt in the same folder.
"""

import sys
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs import parser

from srpo_lerobot.datasets.episodes import DatasetConfig, DatasetError, EpisodeReader
from srpo_lerobot.rewards.srpo.encoders.world_model import WorldModelConfig, fit_world_model
from srpo_lerobot.utils.cli import configure_logging, stop_on_sigterm


@dataclass
class FitEncoderConfig:
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    world_model: WorldModelConfig = field(default_factory=WorldModelConfig)
    # Checkpoint folder (default: <dataset.root>/srpo_world_model).
    output_dir: Path | None = None
    seed: int = 0


def output_folder(cfg: FitEncoderConfig) -> Path | None:
    """--output_dir, or --world_model.save_to (srpo-score's name for it); None: the default."""
    if cfg.world_model.path is not None:
        raise ValueError(
            f"--world_model.path={cfg.world_model.path} loads a fitted model, and srpo-fit-encoder"
            " fits a new one: drop it (srpo-score takes a fitted model as --encoder.path)"
        )
    save_to = Path(cfg.world_model.save_to) if cfg.world_model.save_to else None
    if save_to and cfg.output_dir and save_to != cfg.output_dir:
        raise ValueError(
            f"--output_dir={cfg.output_dir} and --world_model.save_to={save_to} name two"
            " checkpoint folders: pass one of them"
        )
    return cfg.output_dir or save_to


@parser.wrap()
def main(cfg: FitEncoderConfig) -> None:
    configure_logging()
    stop_on_sigterm()
    try:
        out = output_folder(cfg)
        reader = EpisodeReader(
            cfg.dataset, require_labels=False, image_size=cfg.world_model.image_size
        )
    except (DatasetError, ValueError) as err:
        print(f"srpo-fit-encoder: error: {err}", file=sys.stderr)
        sys.exit(2)
    out = out or Path(reader.root) / "srpo_world_model"
    path = fit_world_model(cfg.world_model, reader, out, seed=cfg.seed)
    print(
        f"world model saved to {path}; score with --encoder.type=world_model --encoder.path={path}"
    )


if __name__ == "__main__":
    main()
