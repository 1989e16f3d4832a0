"""srpo-eval: roll a LeRobot policy checkpoint out in a sim task and measure its success rate.

    python -m srpo_lerobot.scripts.eval --policy.path=OUT/checkpoints/last/pretrained_model \
        --task=put_apple --num_episodes=50 --seed=0 --output_dir=EVAL

Episode i starts from env seed `seed + i`, lerobot-eval's numbering, so both tools roll out the
same episodes; every episode also reseeds torch, so a result depends on (seed, i) alone, never on
which worker ran it. The policy is loaded as lerobot-eval loads it (config, weights, its own
pre/post processors, `preprocess_observation` plus the task string), so any LeRobot policy runs.
Writes EVAL/eval_info.json (per-episode rows and aggregates, in the project's layout and in
lerobot-eval's) and EVAL/videos/<task>_0/eval_episode_<i>.mp4; `--record_root=DIR` also records
every rollout into a new LeRobotDataset with srpo-record's features and labels (expert_mode
"policy"), ready for srpo-score / srpo-retrain.

lerobot-eval's spellings of the same flags are accepted too (LEROBOT_FLAG_ALIASES).
"""

import logging
import os
import sys
from pathlib import Path

import draccus
from lerobot.utils.utils import init_logging

from srpo_lerobot.eval.evaluate import EVAL_INFO_FILENAME, SRPOEvalConfig, evaluate
from srpo_lerobot.utils.cli import stop_on_sigterm

logger = logging.getLogger(__name__)

# lerobot-eval's flag -> srpo-eval's flag of the same meaning. --eval.batch_size is the number of
# envs stepped together through one batched select_action in both tools.
LEROBOT_FLAG_ALIASES = {
    "--env.task": "--task",
    "--eval.n_episodes": "--num_episodes",
    "--eval.batch_size": "--batch_size",
}


def rewrite_aliases(args: list[str]) -> list[str]:
    """LeRobot's spellings (`--env.task=X` or `--env.task X`) -> the project's, before parsing."""
    rewritten = []
    for arg in args:
        name, sep, value = arg.partition("=")
        rewritten.append(LEROBOT_FLAG_ALIASES.get(name, name) + sep + value)
    return rewritten


def main() -> None:
    init_logging()
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("SVT_LOG", "1")  # the AV1 encoder of --record_root is verbose otherwise
    cfg = draccus.parse(SRPOEvalConfig, args=rewrite_aliases(sys.argv[1:]))
    stop_on_sigterm()
    try:
        info = evaluate(cfg)
    except (ValueError, OSError) as error:
        sys.exit(f"srpo-eval: error: {error}")
    except KeyboardInterrupt:
        kept = f"; {cfg.record_root} keeps the rollouts recorded so far" if cfg.record_root else ""
        sys.exit(f"srpo-eval: interrupted, no eval_info.json written{kept}")
    agg = info["aggregated"]
    low, high = agg["success_rate_ci95"]
    logger.info(
        "%s: success %d/%d = %.1f%% (95%% CI %.1f-%.1f%%), mean final progress %.3f, "
        "mean length %.1f; wrote %s",
        cfg.task,
        agg["successes"],
        agg["num_episodes"],
        100 * agg["success_rate"],
        100 * low,
        100 * high,
        agg["mean_final_progress"],
        agg["mean_length"],
        Path(cfg.output_dir) / EVAL_INFO_FILENAME,
    )


if __name__ == "__main__":
    main()
