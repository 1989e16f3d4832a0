"""srpo-score: per-step SRPO progress, increments and advantages for every frame of a dataset.

    python -m srpo_lerobot.scripts.score --dataset.root=DIR --encoder.type=world_model [--encoder.path=CKPT]

Writes DIR/srpo_progress.parquet (index, episode_index, frame_index, progress, delta, advantage,
centre_distance and centre_cluster (each step's nearest success centre of its task),
progress_sparse, progress_dense; the last two carry the same SRPO progress so LeRobot's RA-BC
`--sample_weighting.progress_path=DIR/srpo_progress.parquet` works with either head_mode) and
DIR/srpo_progress.json. The dataset's own files are never modified. Two streaming passes: (1)
encode every episode once (per-frame features and prefix embeddings cached on disk, which also
makes an interrupted run resume), (2) per task, cluster the successes and score every episode by
`--progress.method`: `aligned` (default; successes and failures on one scale along the task's
successes) or `paper` (the SRPO paper's construction). See docs/progress-model.md.
"""

import sys
from pathlib import Path

from lerobot.configs import parser

from srpo_lerobot.datasets.episodes import DatasetError
from srpo_lerobot.rewards.srpo.scoring import ScoreConfig, score_dataset, write_outputs
from srpo_lerobot.utils.cli import configure_logging, stop_on_sigterm


@parser.wrap()
def main(cfg: ScoreConfig) -> None:
    configure_logging()
    stop_on_sigterm()
    try:
        result = score_dataset(cfg)
    except (DatasetError, FileNotFoundError, ValueError, BlockingIOError) as err:
        print(f"srpo-score: error: {err}", file=sys.stderr)
        sys.exit(2)
    result.summary["command"] = " ".join(sys.argv)
    paths = write_outputs(result, Path(cfg.output_dir or cfg.dataset.root))
    counts = result.summary["counts"]
    print(
        f"scored {counts['frames']} frames of {counts['episodes']} episodes -> {paths[0]} and {paths[1]}"
    )


if __name__ == "__main__":
    main()
