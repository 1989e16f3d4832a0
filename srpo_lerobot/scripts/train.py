"""srpo-train: offline SRPO (one-step advantage-weighted regression) for LeRobot policies.

Flags, checkpoint layout, optimizer presets, processors, sampler and `accelerate` scaling are
LeRobot's own (`lerobot-train`); what differs is the loss: each sample's loss is weighted by a
registered weighting (`srpo_lerobot.weighting`) looked up by the dataset `index`, and the loss is
sum(w * l) / sum(w) over the global batch.

    python -m srpo_lerobot.scripts.train --dataset.root=DIR --policy.type=act --weighting=awr \
        --steps=N --output_dir=OUT --seed=S
    python -m srpo_lerobot.scripts.train --resume=true --output_dir=OUT        # continue a run
    accelerate launch --num_processes=2 -m srpo_lerobot.scripts.train ...      # several GPUs / machines
"""

import sys
from pathlib import Path

from draccus.utils import ParsingError
from huggingface_hub.constants import SAFETENSORS_SINGLE_FILE
from lerobot.configs import parser
from lerobot.configs.train import TRAIN_CONFIG_NAME
from lerobot.utils.constants import CHECKPOINTS_DIR, LAST_CHECKPOINT_LINK, PRETRAINED_MODEL_DIR

from srpo_lerobot.training.checks import DiskFullError, TrainingInterrupted
from srpo_lerobot.training.trainer import NonFiniteLossError, train
from srpo_lerobot.utils.cli import fail, stop_on_sigterm


def resume_argv(argv: list[str]) -> list[str]:
    """`--resume=true --output_dir=OUT` resumes OUT's last checkpoint (LeRobot's --config_path).

    The run's own command with `--resume=true` added (a recipe's --config_path kept, as
    srpo-bench's stages and a user re-running it do) resumes the same way: the checkpoint's saved
    config, which holds the recipe, replaces the recipe. A --config_path that is a checkpoint's
    own config (beside its weights, LeRobot's convention) is used as given."""
    if parser.parse_arg("resume", argv) not in ("true", "True", "1"):
        return argv
    given = parser.parse_arg("config_path", argv)
    if given and (Path(given).parent / SAFETENSORS_SINGLE_FILE).is_file():
        return argv
    output_dir = parser.parse_arg("output_dir", argv)
    if output_dir is None:
        raise ValueError("--resume=true needs --output_dir=OUT (the run to continue)")
    config = Path(output_dir) / CHECKPOINTS_DIR / LAST_CHECKPOINT_LINK / PRETRAINED_MODEL_DIR
    config = config / TRAIN_CONFIG_NAME
    if not config.is_file():
        raise FileNotFoundError(f"No checkpoint to resume: {config} does not exist")
    return [*(a for a in argv if not a.startswith("--config_path=")), f"--config_path={config}"]


def main() -> None:
    # The project's own policies (srpo_lerobot.policies.*) register their configs and losses.
    parser.load_plugin("srpo_lerobot.policies")
    stop_on_sigterm()
    try:
        # LeRobot's config parser reads sys.argv, so the resume shorthand is expanded in place.
        sys.argv[1:] = resume_argv(sys.argv[1:])
        train()
    except TrainingInterrupted as interrupted:
        fail(f"srpo-train: {interrupted}", 130)
    except (DiskFullError, NonFiniteLossError) as error:
        fail(f"srpo-train: error: {error}", 1)
    except (ValueError, FileNotFoundError, FileExistsError, ParsingError) as error:
        # user errors (flags, config __post_init__, dataset, progress file): one line, no frames
        fail(f"srpo-train: error: {root_cause(error)}")


def root_cause(error: BaseException) -> BaseException:
    """draccus wraps a config's __post_init__ error in "Couldn't instantiate class ...": the
    innermost error is the one that names the flag."""
    while isinstance(error, ParsingError) and error.__cause__ is not None:
        error = error.__cause__
    return error


if __name__ == "__main__":
    main()
