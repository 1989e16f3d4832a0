"""srpo-record: record scripted sim episodes into a LeRobotDataset v3.

    srpo-record --task=put_apple --num_episodes=50 --dataset.root=datasets/apple --seed=0
    srpo-record --config_path=datasets/paper_mix.yaml --dataset.root=datasets/paper_mix
    srpo-record --repair=true --dataset.root=DIR   # drop what a killed run left uncommitted

Workers simulate and render; the main process writes episodes in index order, so the dataset
depends only on the seed. Every episode's mode is drawn from the failure mix; its label is the
env's success detector (a planned success that fails is stored as a failure).
"""

import errno
import logging
import os
import sys
from dataclasses import asdict

import av
import draccus

from srpo_lerobot.datasets.recording import RecordConfig, open_dataset, record_into, validate
from srpo_lerobot.utils.cli import configure_logging

logger = logging.getLogger(__name__)


def main() -> None:
    configure_logging()
    logging.getLogger("lerobot.configs.video").setLevel(logging.WARNING)  # codec line per commit
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("SVT_LOG", "1")  # else the AV1 encoder prints its config per video
    av.logging.set_libav_level(av.logging.WARNING)  # and the mp4 muxer a line per video
    # `--resume` alone reads as --resume=true (draccus wants a value for booleans).
    args = ["--resume=true" if arg == "--resume" else arg for arg in sys.argv[1:]]
    cfg = draccus.parse(RecordConfig, args=args)
    if cfg.repair:
        repair(cfg)
        return
    try:
        tasks, mix = validate(cfg)
        writer = open_dataset(cfg)
    except (ValueError, OSError) as error:
        sys.exit(f"srpo-record: error: {error}")
    try:
        summary = record_into(writer, cfg, tasks, mix)
    except KeyboardInterrupt:
        sys.exit(
            f"srpo-record: interrupted; {cfg.dataset.root} keeps its {writer.committed_episodes} saved "
            "episodes. Run the same command with --resume=true to continue."
        )
    except OSError as error:
        if error.errno != errno.ENOSPC:
            raise
        sys.exit(
            f"srpo-record: error: the disk is full ({error}); {cfg.dataset.root} keeps its "
            f"{writer.committed_episodes} committed episodes. Free some space, then run the same "
            "command with --resume=true (it rolls back the uncommitted tail first)."
        )
    logger.info("recorded %s", {k: v for k, v in summary.items() if k != "outcomes"})
    logger.info("config %s", asdict(cfg))


def repair(cfg) -> None:
    """`--repair=true`: roll the dataset back to its last commit, record nothing."""
    from srpo_lerobot.datasets.checkpointed_dataset import CheckpointedDataset

    if cfg.dataset.root is None or not cfg.dataset.root.is_dir():
        sys.exit(
            f"srpo-record: error: --repair=true needs an existing --dataset.root (got {cfg.dataset.root})"
        )
    try:
        removed = CheckpointedDataset.repair(cfg.dataset.root)
    except (OSError, ValueError) as error:
        sys.exit(f"srpo-record: error: {error}")
    if removed:
        print(
            f"repaired {cfg.dataset.root}: removed {len(removed)} uncommitted files ({', '.join(removed)})"
        )
    else:
        print(f"{cfg.dataset.root} is consistent with its last commit; nothing to repair")


if __name__ == "__main__":
    main()
