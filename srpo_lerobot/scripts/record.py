"""srpo-record: record scripted sim episodes into a LeRobotDataset v3.

    srpo-record --task=put_apple --num_episodes=50 --dataset.root=datasets/apple --seed=0
    srpo-record --config_path=datasets/paper_mix.yaml --dataset.root=datasets/paper_mix
    srpo-record --repair=true --dataset.root=DIR   # drop what a killed run left uncommitted

lerobot-record's spellings are accepted where the meaning is the same (LEROBOT_SPELLINGS):
`--dataset.num_episodes`, `--dataset.fps`, and `--dataset.single_task` given a task name.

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

from sim_xarm7.recording import resolve_tasks
from srpo_lerobot.datasets.recording import RecordConfig, open_dataset, record_into, validate
from srpo_lerobot.utils.cli import configure_logging

logger = logging.getLogger(__name__)

# lerobot-record's flag -> srpo-record's flag of the same meaning. lerobot-record's single_task is
# the operator's instruction; here each sim task writes its episodes' instructions itself, so only a
# task name (or list, or `all`) maps onto --task.
LEROBOT_SPELLINGS = {
    "--dataset.num_episodes": "--num_episodes",
    "--dataset.fps": "--fps",
    "--dataset.single_task": "--task",
}


def from_lerobot_spellings(args: list[str]) -> list[str]:
    """Rewrite lerobot-record's spellings (`--flag=value` or `--flag value`) into srpo-record's."""
    flags = {arg.partition("=")[0] for arg in args}
    for lerobot_flag, flag in LEROBOT_SPELLINGS.items():
        if lerobot_flag in flags and flag in flags:
            raise ValueError(f"{flag} and {lerobot_flag} are the same option: give one of them")
    rewritten = []
    for index, arg in enumerate(args):
        flag, equals, value = arg.partition("=")
        if flag not in LEROBOT_SPELLINGS:
            rewritten.append(arg)
            continue
        if not equals and index + 1 < len(args) and not args[index + 1].startswith("--"):
            value = args[index + 1]
        if flag == "--dataset.single_task":
            try:
                resolve_tasks(value)
            except ValueError as error:
                raise ValueError(
                    f"--dataset.single_task={value!r}: lerobot-record's single_task is a language "
                    "instruction, but the sim tasks write their episodes' instructions themselves; "
                    f"give a task name instead ({error})"
                ) from None
        rewritten.append(LEROBOT_SPELLINGS[flag] + arg.removeprefix(flag))
    return rewritten


def main() -> None:
    configure_logging()
    logging.getLogger("lerobot.configs.video").setLevel(logging.WARNING)  # codec line per commit
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("SVT_LOG", "1")  # else the AV1 encoder prints its config per video
    av.logging.set_libav_level(av.logging.WARNING)  # and the mp4 muxer a line per video
    # `--resume` alone reads as --resume=true (draccus wants a value for booleans).
    args = ["--resume=true" if arg == "--resume" else arg for arg in sys.argv[1:]]
    try:
        args = from_lerobot_spellings(args)
    except ValueError as error:
        sys.exit(f"srpo-record: error: {error}")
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
