"""srpo-bench: one entry point for the project's benchmarks, `srpo-bench NAME [--options]`.

python -m srpo_lerobot.scripts.bench progress --dataset.root=DIR --seed=0
"""

import importlib
import logging
import os
import subprocess
import sys

# benchmark name -> module whose `main()` runs it (parsing the remaining command line)
BENCHMARKS: dict[str, str] = {
    "progress": "srpo_lerobot.benchmarks.progress",
    "online": "srpo_lerobot.benchmarks.online",
    "online_layouts": "srpo_lerobot.benchmarks.online_layouts",
    "policy": "srpo_lerobot.benchmarks.policy",
    "regimes": "srpo_lerobot.benchmarks.regimes",
    "retrain": "srpo_lerobot.benchmarks.retrain",
}


def run_cli(module: str, args: list[str]) -> None:
    """A project CLI in a fresh process (LeRobot's parsers read sys.argv)."""
    command = [sys.executable, "-m", module, *args]
    logging.getLogger(__name__).info("running %s", " ".join(command))
    subprocess.run(command, check=True, env={**os.environ, "HF_HUB_OFFLINE": "1"})


def run_module(argv: list[str]) -> None:
    """A stage's command `[module, *args]` (utils.stages work function) through run_cli."""
    run_cli(argv[0], argv[1:])


def main() -> None:
    if len(sys.argv) < 2 or sys.argv[1] not in BENCHMARKS:
        print(f"usage: srpo-bench {{{','.join(BENCHMARKS)}}} [--options]", file=sys.stderr)
        sys.exit(2)
    name = sys.argv.pop(1)
    importlib.import_module(BENCHMARKS[name]).main()


if __name__ == "__main__":
    main()
