"""srpo-retrain: offline batch retraining, one round per batch of new episodes.

    python -m srpo_lerobot.scripts.retrain --output_dir=RETRAIN --dataset.root=DATA \
        --policy.path=OUT/checkpoints/last/pretrained_model --new_episodes=[ROLLOUTS_1] \
        --steps=1000 --eval.task=put_apple --seed=0          # first batch
    python -m srpo_lerobot.scripts.retrain --output_dir=RETRAIN --new_episodes=[ROLLOUTS_2] \
        --steps=1000 --eval.task=put_apple --seed=0          # every later batch

A round (RETRAIN/round_XXX/) merges the previous round's training set with the new LeRobotDatasets
(new srpo-record recordings, or srpo-eval --record_root rollouts) into a new dataset (inputs are
never modified), re-scores it with srpo-score (success references recomputed from every success it
now holds), continues the previous srpo-train run on it (`--resume`: same optimizer state and
hyperparameters, `--steps` more steps) and evaluates the new checkpoint with srpo-eval on the same
seeds every round. RETRAIN/retrain_history.json keeps one row per round; round 0 is the starting
checkpoint's eval. Each stage's output is written atomically, so an interrupted round rerun with
the same arguments redoes only what is missing.
"""

import logging
import os
import sys

import draccus
from lerobot.utils.utils import init_logging

from srpo_lerobot.pipelines.retrain import SRPORetrainConfig, retrain
from srpo_lerobot.utils.cli import stop_on_sigterm

logger = logging.getLogger(__name__)


def main() -> None:
    init_logging()
    os.environ.setdefault("MUJOCO_GL", "egl")
    cfg = draccus.parse(SRPORetrainConfig, args=sys.argv[1:])
    stop_on_sigterm()
    try:
        rounds = retrain(cfg)
    except (ValueError, OSError, RuntimeError) as error:
        sys.exit(f"srpo-retrain: error: {error}")
    except KeyboardInterrupt:
        sys.exit(
            "srpo-retrain: interrupted; finished stages are kept, run the same command again to "
            "finish the round"
        )
    for row in rounds:
        low, high = row["eval"]["success_rate_ci95"]
        logger.info(
            "round %d: %d episodes (+%d), step %d, success %.1f%% (95%% CI %.1f-%.1f%%)",
            row["round"],
            row["dataset"]["episodes"],
            row["episodes_added"],
            row["train_step"],
            100 * row["eval"]["success_rate"],
            100 * low,
            100 * high,
        )


if __name__ == "__main__":
    main()
