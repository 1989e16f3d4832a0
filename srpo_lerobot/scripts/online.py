"""srpo-online: online SRPO (or plain GRPO) post-training of a token policy in the sim.

    python -m srpo_lerobot.scripts.online --policy.path=CKPT/pretrained_model --task=put_apple \
        --encoder.type=world_model --encoder.path=WM --output_dir=OUT --seed=0
    python -m srpo_lerobot.scripts.online ... --resume=true       # same flags: continue after the last round
    python -m srpo_lerobot.scripts.online ... --reward=binary     # plain GRPO, same loop
    python -m srpo_lerobot.scripts.online ... --reward=sim_progress   # failures ranked by the sim (oracle)

Each round: (1) G rollouts from each of the round's initial states (the policy decides for all
of them in one batch, simulation workers step the envs), each with its own video; (2) rewards:
successes 1.0, failures alpha * sigmoid(z) from their distance to the batch's success clusters
(the progress model's encoder and clustering; binary for a task with no success that round);
(3) advantages standardised within each group, groups outside the success band skipped; (4)
--epochs passes of the clipped surrogate (asymmetric clip) + kl_coef * KL to the frozen starting
policy over the kept rollouts' executed action tokens, each rollout weighing alike
(--loss_mean); (5) a checkpoint and a log entry
(OUT/rounds/round_NNNN, the newest --keep_rounds of them kept; OUT/rounds/last; OUT/log.json).
Round r samples with the policy of round r - 1 and every seed derives from (--seed, round,
group, sample): a resumed run equals an uninterrupted one.
"""

import sys

from lerobot.configs import parser

from srpo_lerobot.rl.online.configuration import OnlineConfig
from srpo_lerobot.rl.online.loop import run_online
from srpo_lerobot.utils.cli import configure_logging, stop_on_sigterm


@parser.wrap()
def main(cfg: OnlineConfig) -> None:
    configure_logging()
    stop_on_sigterm()
    try:
        log = run_online(cfg)
    except (ValueError, FileExistsError, FileNotFoundError) as err:
        print(f"srpo-online: error: {err}", file=sys.stderr)
        sys.exit(2)
    last = log[-1] if log else {}
    print(f"{len(log)} rounds -> {cfg.output_dir}; last success rate {last.get('success_rate')}")


if __name__ == "__main__":
    main()
