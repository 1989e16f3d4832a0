"""srpo-retrain: offline batch retraining, one round per batch of new episodes.

    python -m srpo_lerobot.scripts.retrain --output_dir=RETRAIN --dataset.root=DATA \
        --policy.path=OUT/checkpoints/last/pretrained_model --new_episodes=[ROLLOUTS_1] \
        --steps=1000 --eval.task=put_apple --seed=0          # first batch
    python -m srpo_lerobot.scripts.retrain --output_dir=RETRAIN --new_episodes=[ROLLOUTS_2] \
        --steps=1000 --eval.task=put_apple --seed=0          # every later batch

A round (RETRAIN/round_XXX/) merges the previous round's training set with the new LeRobotDatasets
(new srpo-record recordings, or srpo-eval --record_root rollouts) into a new dataset (inputs are
never modified), re-scores it with srpo-score (success references recomputed from every success it
now holds; skipped when the weighting reads no progress), trains on it with srpo-train and
evaluates the new checkpoint with srpo-eval on the same seeds every round. Where training starts
is `--init`: `finetune` (default) loads the previous round's weights into a new run with a fresh
optimizer and learning-rate schedule over `--steps`; `start` does the same from the starting
checkpoint; `resume` continues the previous run (`--resume`: same optimizer state, `--steps` more
steps), which suits a constant learning rate only: LeRobot refits a resumed schedule to the new
total and keeps its position, so a cosine schedule trains at a fraction of its rate (warned).
`--weighting` changes the weighting from this round on (default: the previous run's).
RETRAIN/retrain_history.json keeps one row per round; round 0 is the starting checkpoint's eval.
Each stage's output is written atomically, so an interrupted round rerun with the same arguments
redoes only what is missing (an interrupted training continues from its last checkpoint).
"""

import logging
import os
import sys

import draccus
from lerobot.utils.utils import init_logging

from srpo_lerobot.pipelines.retrain import SRPORetrainConfig, retrain, round_summary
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
        logger.info(round_summary(row))


if __name__ == "__main__":
    main()
